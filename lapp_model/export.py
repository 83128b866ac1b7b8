"""Exported LACO models: ``safetensors`` weights + a JSON config; loading without Lightning.

An exported model is a directory:

- ``config.json``: format version, the model ``kind``, the encoder specs and their
  fingerprints, the network config under the key a training YAML gives it (``network`` for an
  RGB model, ``rgbd_network`` for an RGB-D one), the sha256 of the dataset manifest it was trained on, the weights' sha256, and
  evaluation metrics (added by ``lapp_model.evaluation.cli``);
- ``model.safetensors``: the network and any trainable encoder's weights. Frozen
  pretrained encoders are referenced by spec and checked by fingerprint on load, not
  copied (CLIP ViT-B/16 alone is 600 MB).

Nothing here unpickles: ``safetensors`` holds tensors only and the config is JSON, so a
model from someone else can be loaded safely. ``load`` takes no weight on trust either:
every tensor the config's model has must be in the file, with its shape and dtype, finite,
and nothing else may be there; a part left out would otherwise keep its random init.

Writing an export from a Lightning checkpoint is training's job
(:mod:`lapp_model.training.checkpoint`); this module knows only the format.
"""

from __future__ import annotations

import hashlib
import json
import typing
from dataclasses import asdict
from pathlib import Path

import torch

from lapp_data.cli import UserInputError
from lapp_data.files import sha256_file, write_bytes_atomic, write_json_atomic
from lapp_data.specs import SpecError, from_dict
from lapp_model.backbones import ImageEncoderSpec, TextEncoderSpec, spec_from_dict, spec_to_dict
from lapp_model.core.predictor import MODEL_KINDS
from lapp_model.rgb.model import LacoConfig, LacoModel
from lapp_model.rgbd.model import RgbdLacoConfig, RgbdLacoModel

EXPORT_FORMAT = "lapp-laco"
EXPORT_VERSION = 2
"""2: ``kind`` and the network under its training key. 1 (exports written before lapp_model was
split by model): ``network_kind`` (absent: ``"rgb"``) and ``network`` for both; still read."""
READABLE_VERSIONS = (1, 2)
WEIGHTS_FILE = "model.safetensors"
CONFIG_FILE = "config.json"
MODEL_CLASSES = {"rgb": (LacoModel, LacoConfig), "rgbd": (RgbdLacoModel, RgbdLacoConfig)}
"""Model kind -> (the model, its config); one entry per ``MODEL_KINDS``."""
REQUIRED_CONFIG_FIELDS = {"format": str, "version": int, "kind": str, "weights_sha256": str}
"""config.json fields ``load`` cannot do without, and the JSON type each must have; the kind's
encoders and network (``MODEL_CLASSES``) are objects too."""
NAMES_SHOWN = 3
"""How many tensor names an error lists before it gives only the count of the rest."""


class ModelLoadError(UserInputError, ValueError):
    """An exported model directory is incomplete, corrupt or does not match this code."""


def _few(names: list[str]) -> str:
    """``a, b, c and 12 more``: enough names to find the problem, not a wall of them."""
    shown = ", ".join(names[:NAMES_SHOWN])
    rest = len(names) - NAMES_SHOWN
    return f"{shown} and {rest} more" if rest > 0 else shown


AnyLacoModel = LacoModel | RgbdLacoModel


# -- which tensors an export holds ---------------------------------------------------------
def _exported_parts(model: AnyLacoModel) -> dict[str, torch.nn.Module]:
    """Key prefix -> module for every part whose weights the file carries.

    The network always; an encoder when it is trained (or from scratch, whose seeded init
    is cheap to store and must not depend on this machine's RNG code). A frozen pretrained
    encoder is rebuilt from its spec and checked by fingerprint instead.
    """
    parts: dict[str, torch.nn.Module] = {"network": model.network}
    for name in model.encoder_names:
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
    from safetensors.torch import save  # heavy: safetensors, only when a model is written

    out = Path(out)
    state = _state_to_save(model)
    non_finite = _non_finite(state)
    if non_finite:  # a diverged run: refuse here rather than ship a model that every load refuses
        raise ExportError(f"{out}: not exported: NaN or infinite values in {len(non_finite)} tensor(s): "
                          f"{_few(non_finite)}")
    weights = save(state)
    write_bytes_atomic(out / WEIGHTS_FILE, weights)
    cfg = model.config
    config = {"format": EXPORT_FORMAT, "version": EXPORT_VERSION, "kind": model.kind}
    for name in model.encoder_names:
        config |= {name: spec_to_dict(getattr(cfg, name)), f"{name}_fingerprint": getattr(model, name).fingerprint}
    config |= {cfg.network_key: asdict(cfg.network), "weights_sha256": hashlib.sha256(weights).hexdigest(),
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
    if config.get("format") != EXPORT_FORMAT or config.get("version") not in READABLE_VERSIONS:
        raise ModelLoadError(f"{where}: format {config.get('format')!r} v{config.get('version')!r}, "
                             f"this code reads {EXPORT_FORMAT!r} v{' and v'.join(map(str, READABLE_VERSIONS))}")
    if config["version"] == 1:
        config = _from_version_1(config, where)
    kind = config.get("kind")
    if kind not in MODEL_KINDS:
        raise ModelLoadError(f"{where}: kind {kind!r} is not one of {', '.join(MODEL_KINDS)}")
    model_class, config_class = MODEL_CLASSES[kind]
    required = dict(REQUIRED_CONFIG_FIELDS, **{name: dict for name in (*model_class.encoder_names,
                                                                      config_class.network_key)})
    for field, kind in required.items():
        if field not in config:
            raise ModelLoadError(f"{where}: missing field {field!r}")
        if not isinstance(config[field], kind):
            raise ModelLoadError(f"{where}: field {field!r} must be a JSON {_json_type(kind)}, "
                                 f"got {type(config[field]).__name__}")
    return config


def _from_version_1(config: dict, where: Path) -> dict:
    """A v1 config.json in today's keys: ``network_kind`` becomes ``kind``, and an RGB-D model's
    ``network`` its ``rgbd_network`` (the weights are the same)."""
    config = dict(config)
    kind = config.pop("network_kind", "rgb")
    if kind not in MODEL_CLASSES:
        raise ModelLoadError(f"{where}: network_kind {kind!r} is not one of {', '.join(MODEL_KINDS)}")
    key = MODEL_CLASSES[kind][1].network_key
    if key != "network" and "network" in config:
        config[key] = config.pop("network")
    return {**config, "kind": kind}


def _json_type(kind: type) -> str:
    return {dict: "object", str: "string", int: "integer"}[kind]


def config_from_export(path: Path, config: dict) -> LacoConfig | RgbdLacoConfig:
    """The model config that ``path``'s ``config.json`` (as :func:`read_config` returned it) describes."""
    where = path / CONFIG_FILE
    config_class = MODEL_CLASSES[config["kind"]][1]
    key = config_class.network_key
    network_class = typing.get_type_hints(config_class)["network"]
    try:
        network = from_dict(network_class, config[key], f"{where}:{key}")
    except (SpecError, ValueError) as exc:
        raise ModelLoadError(f"{where}: {key}: {exc}") from exc
    specs = {}
    for name in MODEL_CLASSES[config["kind"]][0].encoder_names:
        try:
            specs[name] = spec_from_dict(config[name], ImageEncoderSpec if name == "image_encoder" else TextEncoderSpec)
        except (SpecError, ValueError) as exc:
            raise ModelLoadError(f"{where}: {name}: {exc}") from exc
    return config_class(network=network, **specs)


def _read_weights(weights: Path, config: dict) -> dict[str, torch.Tensor]:
    # heavy: safetensors, only when a model is read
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
    model = MODEL_CLASSES[config["kind"]][0](config_from_export(path, config))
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
    for name in model.encoder_names:
        expected = config.get(f"{name}_fingerprint")
        if expected and getattr(model, name).fingerprint != expected:
            raise ModelLoadError(f"{path}: the {name} built from config.json has fingerprint "
                                 f"{getattr(model, name).fingerprint[:12]}, the model was trained with {expected[:12]} "
                                 "(different backbone weights on this machine)")


