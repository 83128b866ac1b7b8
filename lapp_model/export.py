"""Exported LACO models: ``safetensors`` weights + a JSON config; loading without Lightning.

An exported model is a directory:

- ``config.json``: format version, the encoder specs and their fingerprints, the network
  config, the sha256 of the dataset manifest it was trained on, the weights' sha256, and
  evaluation metrics (added by ``lapp_model.evaluate``);
- ``model.safetensors``: the network and any trainable encoder's weights. Frozen
  pretrained encoders are referenced by spec and checked by fingerprint on load, not
  copied (CLIP ViT-B/16 alone is 600 MB).

Nothing here unpickles: ``safetensors`` holds tensors only and the config is JSON, so a
model from someone else can be loaded safely. ``load`` takes no weight on trust either:
every tensor the config's model has must be in the file, with its shape and dtype, finite,
and nothing else may be there; a part left out would otherwise keep its random init.

Exporting reads a Lightning checkpoint, which is a pickle: it is opened with
``torch.load(weights_only=True)``, allowing only tensors, plain containers and this
project's config dataclasses, so a crafted ``.ckpt`` is refused before it can run code.
"""

from __future__ import annotations

import hashlib
import json
import pickle
import re
from dataclasses import asdict
from pathlib import Path

import torch

from lapp_data.cli import UserInputError
from lapp_data.files import sha256_file, write_bytes_atomic, write_json_atomic
from lapp_model.backbones import ImageEncoderSpec, TextEncoderSpec, spec_from_dict, spec_to_dict
from lapp_model.kinematic_features import KinematicChain
from lapp_model.laco import LacoConfig, LacoModel
from lapp_model.link_pixels import LinkPixelConfig
from lapp_model.network import LacoNetworkConfig
from lapp_model.rgbd_laco import RgbdLacoConfig, RgbdLacoModel
from lapp_model.rgbd_network import RgbdNetworkConfig
from lapp_model.scene_points import ScenePointsConfig

EXPORT_FORMAT = "lapp-laco"
EXPORT_VERSION = 1
WEIGHTS_FILE = "model.safetensors"
CONFIG_FILE = "config.json"
ENCODER_PARTS = ("image_encoder", "text_encoder")
REQUIRED_CONFIG_FIELDS = {"format": str, "version": int, "text_encoder": dict, "network": dict,
                          "weights_sha256": str}
"""config.json fields ``load`` cannot do without, and the JSON type each must have (an RGB
model's ``image_encoder`` too; ``network_kind`` says which, ``"rgb"`` when absent)."""
NETWORK_KINDS = ("rgb", "rgbd")
NAMES_SHOWN = 3
"""How many tensor names an error lists before it gives only the count of the rest."""
CHECKPOINT_TYPES = (ImageEncoderSpec, TextEncoderSpec, LacoNetworkConfig, KinematicChain, LinkPixelConfig,
                    RgbdNetworkConfig, ScenePointsConfig)
"""The only classes a checkpoint may ask to build: LacoTrainingModule's hyper-parameters when it was
made in Python (LightningCLI saves plain dicts). Everything else in our checkpoints is
tensors, numbers, strings and containers, which ``weights_only`` allows anyway."""


class ModelLoadError(UserInputError, ValueError):
    """An exported model directory is incomplete, corrupt or does not match this code."""


class CheckpointError(UserInputError, ValueError):
    """A checkpoint given to ``export`` is unreadable, not ours, or asks to run code."""


def _few(names: list[str]) -> str:
    """``a, b, c and 12 more``: enough names to find the problem, not a wall of them."""
    shown = ", ".join(names[:NAMES_SHOWN])
    rest = len(names) - NAMES_SHOWN
    return f"{shown} and {rest} more" if rest > 0 else shown


AnyLacoModel = LacoModel | RgbdLacoModel


def _encoder_parts(model: AnyLacoModel) -> tuple[str, ...]:
    """The encoders a model has: an RGB-D model reads colour through its points, with no image tower."""
    return ("text_encoder",) if isinstance(model, RgbdLacoModel) else ENCODER_PARTS


# -- which tensors an export holds ---------------------------------------------------------
def _exported_parts(model: AnyLacoModel) -> dict[str, torch.nn.Module]:
    """Key prefix -> module for every part whose weights the file carries.

    The network always; an encoder when it is trained (or from scratch, whose seeded init
    is cheap to store and must not depend on this machine's RNG code). A frozen pretrained
    encoder is rebuilt from its spec and checked by fingerprint instead.
    """
    parts: dict[str, torch.nn.Module] = {"network": model.network}
    for name in _encoder_parts(model):
        encoder = getattr(model, name)
        if encoder.trainable or getattr(model.config, name).kind == "scratch":
            parts[name] = encoder
    return parts


def _exported_tensors(model: LacoModel) -> dict[str, torch.Tensor]:
    """Every parameter and persistent buffer of the exported parts, by file key (no copies)."""
    return {f"{prefix}.{key}": value for prefix, module in _exported_parts(model).items()
            for key, value in module.state_dict().items()}


def _state_to_save(model: LacoModel) -> dict[str, torch.Tensor]:
    return {k: v.detach().cpu().contiguous() for k, v in _exported_tensors(model).items()}


def _non_finite(state: dict[str, torch.Tensor]) -> list[str]:
    return sorted(k for k, v in state.items() if v.is_floating_point() and not torch.isfinite(v).all())


class ExportError(UserInputError, ValueError):
    """A model cannot be exported as it is (for example, training diverged to NaN)."""


# -- writing -------------------------------------------------------------------------------
def export_model(model: LacoModel, out: Path, dataset_manifest_sha256: str | None = None,
                 metrics: dict | None = None, extra: dict | None = None) -> Path:
    """Write ``out/model.safetensors`` then ``out/config.json``, each in one atomic replace
    and readable by all (0644), like every other output of the pipeline."""
    from safetensors.torch import save

    out = Path(out)
    state = _state_to_save(model)
    non_finite = _non_finite(state)
    if non_finite:  # a diverged run: refuse here rather than ship a model that every load refuses
        raise ExportError(f"{out}: not exported: NaN or infinite values in {len(non_finite)} tensor(s): "
                          f"{_few(non_finite)}")
    weights = save(state)
    write_bytes_atomic(out / WEIGHTS_FILE, weights)
    cfg = model.config
    config = {"format": EXPORT_FORMAT, "version": EXPORT_VERSION,
              "network_kind": "rgbd" if isinstance(model, RgbdLacoModel) else "rgb"}
    if not isinstance(model, RgbdLacoModel):
        config |= {"image_encoder": spec_to_dict(cfg.image_encoder),
                   "image_encoder_fingerprint": model.image_encoder.fingerprint}
    config |= {"text_encoder": spec_to_dict(cfg.text_encoder), "text_encoder_fingerprint": model.text_encoder.fingerprint,
               "network": asdict(cfg.network), "weights_sha256": hashlib.sha256(weights).hexdigest(),
               "dataset_manifest_sha256": dataset_manifest_sha256, "metrics": metrics or {}, **(extra or {})}
    write_config(out, config)
    return out


def write_config(out: Path, config: dict) -> None:
    write_json_atomic(Path(out) / CONFIG_FILE, config)


# -- reading -------------------------------------------------------------------------------
def read_config(path: Path) -> dict:
    """``path/config.json``, checked to be an export of this format with the fields ``load`` needs."""
    path = Path(path)
    where = path / CONFIG_FILE
    try:
        config = json.loads(where.read_text())
    except FileNotFoundError:
        raise ModelLoadError(f"{path}: no config.json (is this an exported model? see `python -m lapp_model export`)")
    except (OSError, UnicodeDecodeError) as exc:
        raise ModelLoadError(f"{where}: unreadable ({exc})") from exc
    except json.JSONDecodeError as exc:
        raise ModelLoadError(f"{where}: not valid JSON ({exc})") from exc
    if not isinstance(config, dict):
        raise ModelLoadError(f"{where}: expected a JSON object, got {type(config).__name__}")
    if config.get("format") != EXPORT_FORMAT or config.get("version") != EXPORT_VERSION:
        raise ModelLoadError(f"{where}: format {config.get('format')!r} v{config.get('version')!r}, "
                             f"this code reads {EXPORT_FORMAT!r} v{EXPORT_VERSION}")
    network_kind = config.get("network_kind", "rgb")
    if network_kind not in NETWORK_KINDS:
        raise ModelLoadError(f"{where}: network_kind {network_kind!r} is not one of {', '.join(NETWORK_KINDS)}")
    required = dict(REQUIRED_CONFIG_FIELDS, **({"image_encoder": dict} if network_kind == "rgb" else {}))
    for field, kind in required.items():
        if field not in config:
            raise ModelLoadError(f"{where}: missing field {field!r}")
        if not isinstance(config[field], kind):
            raise ModelLoadError(f"{where}: field {field!r} must be a JSON {_json_type(kind)}, "
                                 f"got {type(config[field]).__name__}")
    return config


def _json_type(kind: type) -> str:
    return {dict: "object", str: "string", int: "integer"}[kind]


def config_from_export(path: Path, config: dict) -> LacoConfig | RgbdLacoConfig:
    """The model config that ``path``'s ``config.json`` (as :func:`read_config` returned it) describes."""
    from lapp_data.specs import SpecError, from_dict

    where = path / CONFIG_FILE
    rgbd = config.get("network_kind", "rgb") == "rgbd"
    try:
        network = from_dict(RgbdNetworkConfig if rgbd else LacoNetworkConfig, config["network"], f"{where}:network")
    except (SpecError, ValueError) as exc:
        raise ModelLoadError(f"{where}: network: {exc}") from exc
    specs = {}
    encoders = (("text_encoder", TextEncoderSpec),) if rgbd else (("image_encoder", ImageEncoderSpec),
                                                                  ("text_encoder", TextEncoderSpec))
    for name, cls in encoders:
        try:
            specs[name] = spec_from_dict(config[name], cls)
        except (SpecError, ValueError) as exc:
            raise ModelLoadError(f"{where}: {name}: {exc}") from exc
    return RgbdLacoConfig(network=network, **specs) if rgbd else LacoConfig(network=network, **specs)


def _read_weights(weights: Path, config: dict) -> dict[str, torch.Tensor]:
    from safetensors import SafetensorError
    from safetensors.torch import load_file

    if not weights.exists():
        raise ModelLoadError(f"{weights}: missing")
    if sha256_file(weights) != config["weights_sha256"]:
        raise ModelLoadError(f"{weights}: sha256 differs from config.json (corrupt or from another export)")
    try:
        return load_file(str(weights))
    except (SafetensorError, OSError) as exc:
        raise ModelLoadError(f"{weights}: unreadable ({exc})") from exc


def _check_weights(weights: Path, state: dict[str, torch.Tensor], expected: dict[str, torch.Tensor]) -> None:
    """Refuse a file that is not exactly the model config.json describes, or holds NaN/inf.

    ``load_state_dict`` alone is not enough: a part with no keys in the file would keep its
    random init, and it casts a wrong dtype silently.
    """
    missing = sorted(expected.keys() - state.keys())
    unexpected = sorted(state.keys() - expected.keys())
    misfit = sorted(k for k in expected.keys() & state.keys()
                    if state[k].shape != expected[k].shape or state[k].dtype != expected[k].dtype)
    problems = []
    if missing:
        problems.append(f"missing {len(missing)} tensor(s): {_few(missing)}")
    if unexpected:
        problems.append(f"{len(unexpected)} unexpected tensor(s): {_few(unexpected)}")
    if misfit:
        details = [f"{k} is {tuple(state[k].shape)} {state[k].dtype}, needs {tuple(expected[k].shape)} "
                   f"{expected[k].dtype}" for k in misfit]
        problems.append(f"{len(misfit)} tensor(s) of the wrong shape or dtype: {_few(details)}")
    if problems:
        parts = sorted({key.split(".", 1)[0] for key in missing + unexpected + misfit})
        raise ModelLoadError(f"{weights}: weights do not fit the {' and '.join(parts)} in config.json: "
                             + "; ".join(problems))
    non_finite = _non_finite(state)
    if non_finite:
        raise ModelLoadError(f"{weights}: NaN or infinite values in {len(non_finite)} tensor(s): {_few(non_finite)}")


def load(path: Path | str, device: str | torch.device = "cpu") -> AnyLacoModel:
    """Rebuild an exported LACO model (no Lightning, no unpickling)."""
    path = Path(path)
    config = read_config(path)
    model_config = config_from_export(path, config)
    model = RgbdLacoModel(model_config) if isinstance(model_config, RgbdLacoConfig) else LacoModel(model_config)
    load_weights(model, path, config)
    return model.to(device).eval()


def load_weights(model: AnyLacoModel, path: Path, config: dict) -> None:
    """Fill ``model`` with the weights of the export at ``path`` (``config``: its :func:`read_config`).

    All of them or none: the file must hold exactly the tensors ``model`` exports, with their shapes
    and dtypes, finite, and the encoders ``model`` rebuilt must have the export's fingerprints.
    ``load`` builds the model from the export's own config; fine-tuning
    (``LacoTrainingModule.init_from``) passes the one its config built, checked to match first."""
    weights = path / WEIGHTS_FILE
    state = _read_weights(weights, config)
    _check_weights(weights, state, _exported_tensors(model))
    for prefix, module in _exported_parts(model).items():
        part = {k[len(prefix) + 1:]: v for k, v in state.items() if k.startswith(f"{prefix}.")}
        module.load_state_dict(part, strict=True)
        if hasattr(module, "refresh_fingerprint"):
            module.refresh_fingerprint()
    for name in _encoder_parts(model):
        expected = config.get(f"{name}_fingerprint")
        if expected and getattr(model, name).fingerprint != expected:
            raise ModelLoadError(f"{path}: the {name} built from config.json has fingerprint "
                                 f"{getattr(model, name).fingerprint[:12]}, the model was trained with {expected[:12]} "
                                 "(different backbone weights on this machine)")


def fold_logit_offset(model: AnyLacoModel, offset: float) -> None:
    """Add a constant to the y_l logit by shifting the head's last bias (see LacoTrainingModule).

    The RGB-D head's ``y_l`` is a log-sum-exp over link points of its first output, so adding
    the constant to that output's bias adds it to the logit."""
    if isinstance(model, RgbdLacoModel):
        last = [m for m in model.network.head.modules() if isinstance(m, torch.nn.Linear)][-1]
        with torch.no_grad():
            last.bias[0] += offset
        return
    last = [m for m in model.network.head_l.modules() if isinstance(m, torch.nn.Linear)][-1]
    with torch.no_grad():
        last.bias += offset


# -- checkpoints ---------------------------------------------------------------------------
UNREADABLE_CHECKPOINT = (RuntimeError, EOFError, ValueError, KeyError, IndexError, TypeError, pickle.UnpicklingError)
"""What ``torch.load`` raises for a truncated, empty or non-torch file (a zip without its
directory, a pickle cut short, a text file read as opcodes)."""


def _first_sentence(exc: BaseException) -> str:
    """The gist of a library's message, which is often a paragraph of advice."""
    text = str(exc).strip()
    if " " not in text:  # EOFError(), KeyError(101): the type is the message
        text = f"{type(exc).__name__} {text}".strip()
    return re.split(r"\.\s|\n", text, maxsplit=1)[0]


def _refused_global(exc: pickle.UnpicklingError) -> str | None:
    """What the safe unpickler refused to build: the class or function named, or None when
    the file was not refused but unreadable. torch words it as ``Unsupported global: GLOBAL
    x.Y ...`` or ``unsupported GLOBAL x.Y whose module x is blocked``."""
    text = str(exc)
    if not text.startswith("Weights only load failed"):
        return None
    match = re.search(r"GLOBAL (\S+)", text)
    return match.group(1) if match else "an operation outside tensors and containers"


def read_checkpoint(ckpt: Path) -> dict:
    """A Lightning checkpoint's dict, unpickled with only tensors and our config types allowed.

    A crafted checkpoint (a ``__reduce__`` that runs code) is refused by the restricted
    unpickler before anything runs; a truncated or foreign file is reported in one line.
    """
    ckpt = Path(ckpt)
    try:
        with torch.serialization.safe_globals(list(CHECKPOINT_TYPES)):
            checkpoint = torch.load(str(ckpt), map_location="cpu", weights_only=True)
    except UNREADABLE_CHECKPOINT as exc:
        asked = _refused_global(exc) if isinstance(exc, pickle.UnpicklingError) else None
        if asked is not None:
            raise CheckpointError(f"{ckpt}: refused: unpickling it would run {asked}, which no LAPP checkpoint "
                                  "holds (only checkpoints written by `python -m lapp_model fit` are exported; "
                                  "nothing in it was run)") from exc
        raise CheckpointError(f"{ckpt}: not a readable checkpoint, truncated or not a torch file "
                              f"({_first_sentence(exc)})") from exc
    if not isinstance(checkpoint, dict) or not isinstance(checkpoint.get("state_dict"), dict):
        raise CheckpointError(f"{ckpt}: not a Lightning checkpoint (no 'state_dict')")
    return checkpoint


def _module_from_checkpoint(ckpt: Path):
    from lapp_model.module import LacoTrainingModule

    try:
        with torch.serialization.safe_globals(list(CHECKPOINT_TYPES)):
            # init_from=None: the checkpoint holds the weights; the export a run started from is not read again
            return LacoTrainingModule.load_from_checkpoint(str(ckpt), map_location="cpu", weights_only=True,
                                                           init_from=None)
    except (RuntimeError, ValueError, TypeError, KeyError) as exc:  # weights or hyper-parameters unlike ours
        raise CheckpointError(f"{ckpt}: not a LACO checkpoint of this code ({_first_sentence(exc)})") from exc


def export_checkpoint(ckpt: Path, out: Path, shards: Path | None = None) -> Path:
    """Lightning checkpoint -> exported model directory, without ever unpickling code."""
    checkpoint = read_checkpoint(ckpt)
    module = _module_from_checkpoint(ckpt)
    fold_logit_offset(module.model, float(module.y_l_logit_offset))
    dm = checkpoint.get("datamodule_hyper_parameters") or {}
    shards = Path(shards or dm.get("shards", "datasets/shards"))
    manifest = shards / "manifest.json"
    manifest_sha = sha256_file(manifest) if manifest.exists() else None
    metrics = {key: float(value) for key, value in (checkpoint.get("lapp_val_metrics") or {}).items()}
    return export_model(module.model, out, manifest_sha, {"validation": metrics},
                        extra={"checkpoint": str(ckpt), "trained_steps": int(checkpoint.get("global_step", 0))})
