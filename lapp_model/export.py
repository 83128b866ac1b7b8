"""Exported LACO models: ``safetensors`` weights + a JSON config; loading without Lightning.

An exported model is a directory:

- ``config.json``: format version, the encoder specs and their fingerprints, the network
  config, the sha256 of the dataset manifest it was trained on, the weights' sha256, and
  evaluation metrics (added by ``lapp_model.evaluate``);
- ``model.safetensors``: the network and any trainable encoder's weights. Frozen
  pretrained encoders are referenced by spec and checked by fingerprint on load, not
  copied (CLIP ViT-B/16 alone is 600 MB).

Nothing here unpickles: ``safetensors`` holds tensors only and the config is JSON, so a
model from someone else can be loaded safely.
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import asdict
from pathlib import Path

import torch

from lapp_data.cli import UserInputError
from lapp_model.backbones import spec_from_dict, spec_to_dict
from lapp_model.laco import LacoConfig, LacoModel
from lapp_model.network import LacoNetworkConfig

EXPORT_FORMAT = "lapp-laco"
EXPORT_VERSION = 1


class ModelLoadError(UserInputError, ValueError):
    """An exported model directory is incomplete, corrupt or does not match this code."""


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _state_to_save(model: LacoModel) -> dict[str, torch.Tensor]:
    state = {f"network.{k}": v for k, v in model.network.state_dict().items()}
    for name in ("image_encoder", "text_encoder"):
        encoder = getattr(model, name)
        if encoder.trainable or getattr(model.config, name).kind == "scratch":
            state.update({f"{name}.{k}": v for k, v in encoder.state_dict().items()})
    return {k: v.detach().cpu().contiguous() for k, v in state.items()}


def export_model(model: LacoModel, out: Path, dataset_manifest_sha256: str | None = None,
                 metrics: dict | None = None, extra: dict | None = None) -> Path:
    from safetensors.torch import save_file

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    weights = out / "model.safetensors"
    tmp = out / f".model.safetensors.{os.getpid()}.tmp"
    save_file(_state_to_save(model), str(tmp))
    os.replace(tmp, weights)
    cfg = model.config
    config = {"format": EXPORT_FORMAT, "version": EXPORT_VERSION,
              "image_encoder": spec_to_dict(cfg.image_encoder), "image_encoder_fingerprint": model.image_encoder.fingerprint,
              "text_encoder": spec_to_dict(cfg.text_encoder), "text_encoder_fingerprint": model.text_encoder.fingerprint,
              "network": asdict(cfg.network), "weights_sha256": _sha256(weights),
              "dataset_manifest_sha256": dataset_manifest_sha256, "metrics": metrics or {}, **(extra or {})}
    write_config(out, config)
    return out


def write_config(out: Path, config: dict) -> None:
    tmp = Path(out) / f".config.json.{os.getpid()}.tmp"
    tmp.write_text(json.dumps(config, indent=2) + "\n")
    os.replace(tmp, Path(out) / "config.json")


def read_config(path: Path) -> dict:
    path = Path(path)
    try:
        config = json.loads((path / "config.json").read_text())
    except FileNotFoundError:
        raise ModelLoadError(f"{path}: no config.json (is this an exported model? see `python -m lapp_model export`)")
    except json.JSONDecodeError as exc:
        raise ModelLoadError(f"{path}/config.json: not valid JSON ({exc})") from exc
    if config.get("format") != EXPORT_FORMAT or config.get("version") != EXPORT_VERSION:
        raise ModelLoadError(f"{path}/config.json: format {config.get('format')!r} v{config.get('version')!r}, "
                             f"this code reads {EXPORT_FORMAT!r} v{EXPORT_VERSION}")
    return config


def load(path: Path | str, device: str | torch.device = "cpu") -> LacoModel:
    """Rebuild an exported LACO model (no Lightning, no unpickling)."""
    from safetensors import SafetensorError
    from safetensors.torch import load_file

    from lapp_data.specs import SpecError, from_dict

    path = Path(path)
    config = read_config(path)
    weights = path / "model.safetensors"
    if not weights.exists():
        raise ModelLoadError(f"{weights}: missing")
    if _sha256(weights) != config.get("weights_sha256"):
        raise ModelLoadError(f"{weights}: sha256 differs from config.json (corrupt or from another export)")
    try:
        network = from_dict(LacoNetworkConfig, config["network"], f"{path}/config.json:network")
        laco = LacoConfig(image_encoder=spec_from_dict(config["image_encoder"]),
                          text_encoder=spec_from_dict(config["text_encoder"]), network=network)
    except (KeyError, SpecError, ValueError) as exc:
        raise ModelLoadError(f"{path}/config.json: {exc}") from exc
    model = LacoModel(laco)
    try:
        state = load_file(str(weights))
    except (SafetensorError, OSError) as exc:
        raise ModelLoadError(f"{weights}: unreadable ({exc})") from exc
    for prefix, module in (("network.", model.network), ("image_encoder.", model.image_encoder),
                           ("text_encoder.", model.text_encoder)):
        part = {k[len(prefix):]: v for k, v in state.items() if k.startswith(prefix)}
        if not part:
            continue
        try:
            module.load_state_dict(part, strict=True)
        except RuntimeError as exc:
            raise ModelLoadError(f"{weights}: weights do not fit the {prefix[:-1]} in config.json ({exc})") from exc
        if hasattr(module, "refresh_fingerprint"):
            module.refresh_fingerprint()
    for name in ("image_encoder", "text_encoder"):
        expected = config.get(f"{name}_fingerprint")
        if expected and getattr(model, name).fingerprint != expected:
            raise ModelLoadError(f"{path}: the {name} built from config.json has fingerprint "
                                 f"{getattr(model, name).fingerprint[:12]}, the model was trained with {expected[:12]} "
                                 "(different backbone weights on this machine)")
    return model.to(device).eval()


def fold_logit_offset(model: LacoModel, offset: float) -> None:
    """Add a constant to the y_l logit by shifting the head's last bias (see LacoModule)."""
    last = [m for m in model.network.head_l.modules() if isinstance(m, torch.nn.Linear)][-1]
    with torch.no_grad():
        last.bias += offset


def export_checkpoint(ckpt: Path, out: Path, shards: Path | None = None) -> Path:
    """Lightning checkpoint (our own, trusted) -> exported model directory."""
    from lapp_model.module import LacoModule

    module = LacoModule.load_from_checkpoint(str(ckpt), map_location="cpu", weights_only=False)
    fold_logit_offset(module.model, float(module.y_l_logit_offset))
    checkpoint = torch.load(str(ckpt), map_location="cpu", weights_only=False)
    dm = checkpoint.get("datamodule_hyper_parameters", {})
    shards = Path(shards or dm.get("shards", "datasets/shards"))
    manifest = shards / "manifest.json"
    manifest_sha = _sha256(manifest) if manifest.exists() else None
    metrics = {key: float(value) for key, value in (checkpoint.get("lapp_val_metrics") or {}).items()}
    return export_model(module.model, out, manifest_sha, {"validation": metrics},
                        extra={"checkpoint": str(ckpt), "trained_steps": int(checkpoint.get("global_step", 0))})
