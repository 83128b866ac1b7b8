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
import math
import re
import typing
from dataclasses import asdict
from pathlib import Path

import torch

from lapp_data.bounds import (
    MAX_ATTENTION_HEADS,
    MAX_DOCUMENT_BYTES,
    MAX_IMAGE_SIDE,
    MAX_MODEL_PARAMETERS,
    MAX_NETWORK_DEPTH,
    MAX_NETWORK_WIDTH,
    MAX_POINTS,
    MAX_STATE_DIM,
    MAX_TOKENS,
    Bound,
)
from lapp_data.cli import UserInputError
from lapp_data.files import sha256_file, write_bytes_atomic, write_json_atomic
from lapp_data.specs import SpecError, from_dict, parse_json, read_json, shown_value
from lapp_model.backbones import ImageEncoderSpec, TextEncoderSpec, spec_from_dict, spec_to_dict
from lapp_model.core.predictor import MODEL_KINDS
from lapp_model.rgb.model import LacoConfig, LacoModel
from lapp_model.rgb.network import LacoNetwork
from lapp_model.rgbd.model import RgbdLacoConfig, RgbdLacoModel
from lapp_model.rgbd.network import RgbdLacoNetwork

EXPORT_FORMAT = "lapp-laco"
EXPORT_VERSION = 2
"""2: ``kind`` and the network under its training key. 1 (exports written before lapp_model was
split by model): ``network_kind`` (absent: ``"rgb"``) and ``network`` for both; still read."""
READABLE_VERSIONS = (1, 2)
WEIGHTS_FILE = "model.safetensors"
CONFIG_FILE = "config.json"
MODEL_CLASSES = {"rgb": (LacoModel, LacoConfig), "rgbd": (RgbdLacoModel, RgbdLacoConfig)}
"""Model kind -> (the model, its config); one entry per ``MODEL_KINDS``."""
NETWORK_CLASSES = {"rgb": LacoNetwork, "rgbd": RgbdLacoNetwork}
"""Model kind -> the network its model builds from the config's network (``load`` builds it on the
meta device first, to know the shapes the weights must have without allocating them)."""
REQUIRED_CONFIG_FIELDS = {"format": str, "version": int, "kind": str, "weights_sha256": str}
"""config.json fields ``load`` cannot do without, and the JSON type each must have; the kind's
encoders and network (``MODEL_CLASSES``) are objects too."""
NAMES_SHOWN = 3
"""How many tensor names an error lists before it gives only the count of the rest."""
SIZE_BOUNDS: dict[str, Bound] = {
    **dict.fromkeys(("image_token_dim", "text_token_dim", "d_model", "d_point", "width", "hidden", "features",
                     "state_hidden", "head_hidden"), MAX_NETWORK_WIDTH),
    **dict.fromkeys(("n_layers", "layers", "point_layers", "subdivisions"), MAX_NETWORK_DEPTH),
    **dict.fromkeys(("n_heads", "heads"), MAX_ATTENTION_HEADS),
    **dict.fromkeys(("image_size", "patch_size", "grid"), MAX_IMAGE_SIDE),
    **dict.fromkeys(("max_points", "near_points", "neighbours", "median_size"), MAX_POINTS),
    "context_length": MAX_TOKENS, "state_dim": MAX_STATE_DIM,
}
"""The bound of each size field of a network or encoder config, at any depth (``points.max_points``);
a list field's entries have its bound (``state_hidden``: widths). Checked on config.json's own
values, before any config object, let alone a network, is built (``lapp_data.bounds``)."""
LIST_BOUNDS: dict[str, Bound] = {"state_hidden": MAX_NETWORK_DEPTH, "head_hidden": MAX_NETWORK_DEPTH}
"""How many entries a list field may hold: an MLP's hidden sizes are its layers; any other list
(``radii``, ``anchor_phrases``, a DH table) holds at most ``MAX_TOKENS``."""
SAFETENSORS_DTYPES = {"F64": torch.float64, "F32": torch.float32, "F16": torch.float16, "BF16": torch.bfloat16,
                      "I64": torch.int64, "I32": torch.int32, "I16": torch.int16, "I8": torch.int8,
                      "U8": torch.uint8, "BOOL": torch.bool}
"""A safetensors header's dtype names, as torch's dtypes (an unknown name stays a string, and fits nothing)."""
Layout = dict[str, tuple[tuple[int, ...], object]]
"""Tensor name -> (shape, dtype): what a weights file holds or a model needs, without the values."""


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
    if not where.exists():
        raise ModelLoadError(f"{path}: no config.json (is this an exported model? see `python -m lapp_model export`)")
    config = read_json(where, "config.json", error=ModelLoadError)  # size and nesting bounded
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
    for key in (*model_class.encoder_names, config_class.network_key):
        check_size_bounds(config[key], f"{where}: {key}", ModelLoadError)
    return config


def check_size_bounds(section: dict, where: str, error: type[Exception] = ModelLoadError) -> None:
    """Refuse a network or encoder config (config.json's, or a training config's ``model`` section)
    with a size over its bound (``SIZE_BOUNDS``, ``LIST_BOUNDS``), or a scratch transformer whose
    layers alone would hold over ``MAX_MODEL_PARAMETERS``; the error names ``where`` and the field."""
    stack = [(section, "")]
    while stack:  # nesting is bounded by read_json already; a stack keeps this free of recursion anyway
        node, prefix = stack.pop()
        for name, value in node.items():
            field = f"{where}.{prefix}{name}"
            if isinstance(value, dict):
                stack.append((value, f"{prefix}{name}."))
            elif isinstance(value, list):
                LIST_BOUNDS.get(name, MAX_TOKENS).check(len(value), f"{field} (entries)", error)
                for index, item in enumerate(value):
                    _check_size(name, item, f"{field}[{index}]", error)
            else:
                _check_size(name, value, field, error)
    _check_transformer_size(section, where, error)


def _check_size(name: str, value, field: str, error: type[Exception]) -> None:
    if name in SIZE_BOUNDS and isinstance(value, int) and not isinstance(value, bool):
        SIZE_BOUNDS[name].check(value, field, error)


def _check_transformer_size(section: dict, where: str, error: type[Exception]) -> None:
    """A scratch encoder is built from ``width``, ``layers`` and ``mlp_ratio`` alone, before its
    weights can be compared: each of its layers holds at least (4 + 2 mlp_ratio) width^2 weights
    (attention and MLP), so a config whose layers exceed ``MAX_MODEL_PARAMETERS`` is refused unbuilt."""
    width, layers, ratio = section.get("width"), section.get("layers"), section.get("mlp_ratio", 4.0)
    if not all(isinstance(v, (int, float)) and not isinstance(v, bool) and v > 0 for v in (width, layers, ratio)):
        return  # absent or mistyped: the spec's own checks name it
    weights = layers * (4 + 2 * ratio) * width ** 2
    if not weights <= MAX_MODEL_PARAMETERS.limit:
        raise error(f"{where}: width {width} x layers {layers} x mlp_ratio {ratio:g}: "
                    + MAX_MODEL_PARAMETERS.describe(f"at least {weights:.3g}"))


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


def read_header(weights: Path) -> Layout:
    """The tensors a safetensors file holds, from its header alone: an 8-byte little-endian length,
    then that much JSON (name -> dtype, shape, offsets). No tensor is read, so a file's claims can be
    checked against the config before anything is allocated; their total is ``MAX_MODEL_PARAMETERS``
    at most."""
    if not weights.exists():
        raise ModelLoadError(f"{weights}: missing")
    try:
        with weights.open("rb") as stream:
            size = int.from_bytes(stream.read(8), "little")
            MAX_DOCUMENT_BYTES.check(size, f"{weights}: header", ModelLoadError)
            text = stream.read(size).decode("utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ModelLoadError(f"{weights}: unreadable ({exc})") from exc
    header = parse_json(text, f"{weights}: header", ModelLoadError)
    if not isinstance(header, dict):
        raise ModelLoadError(f"{weights}: unreadable (the header is not a safetensors header)")
    layout = {name: _entry_layout(weights, name, entry) for name, entry in header.items() if name != "__metadata__"}
    total = sum(math.prod(shape) for shape, _ in layout.values())
    MAX_MODEL_PARAMETERS.check(total, f"{weights}: tensors", ModelLoadError)
    return layout


def _entry_layout(weights: Path, name: str, entry) -> tuple[tuple[int, ...], object]:
    shape = entry.get("shape") if isinstance(entry, dict) else None
    if not (isinstance(shape, list) and all(isinstance(n, int) and not isinstance(n, bool) and n >= 0 for n in shape)
            and isinstance(entry.get("dtype"), str)):
        raise ModelLoadError(f"{weights}: unreadable (header entry {name!r} is not a tensor's dtype and shape)")
    return tuple(shape), SAFETENSORS_DTYPES.get(entry["dtype"], entry["dtype"])


def layout_of(tensors: dict[str, torch.Tensor]) -> Layout:
    return {name: (tuple(t.shape), t.dtype) for name, t in tensors.items()}


def _planned_network(kind: str, model_config: LacoConfig | RgbdLacoConfig) -> Layout:
    """The network tensors (file keys ``network.*``) that ``model_config`` implies, from the network
    built on the meta device: shapes and dtypes, no memory, and no second account of the architecture."""
    with torch.device("meta"):
        network = NETWORK_CLASSES[kind](model_config.network)
    return {f"network.{key}": (tuple(v.shape), v.dtype) for key, v in network.state_dict().items()}


def _read_weights(weights: Path, config: dict) -> dict[str, torch.Tensor]:
    # heavy: safetensors, only when a model is read
    from safetensors import SafetensorError
    from safetensors.torch import load_file

    if sha256_file(weights) != config["weights_sha256"]:
        raise ModelLoadError(f"{weights}: sha256 differs from config.json (corrupt or from another export)")
    try:
        return load_file(str(weights))
    except (SafetensorError, OSError) as exc:
        raise ModelLoadError(f"{weights}: unreadable ({exc})") from exc


def _check_layout(weights: Path, found: Layout, expected: Layout, only: str | None = None,
                  absent_parts: tuple[str, ...] = ()) -> None:
    """Refuse a file that is not exactly the model config.json describes (``only``: compare the tensors
    under that key prefix alone, as before the model is built; ``absent_parts``: parts the file must
    carry and holds no tensor of, named too when the compared ones do not fit).

    ``load_state_dict`` alone is not enough: a part with no keys in the file would keep its
    random init, and it casts a wrong dtype silently.
    """
    if only is not None:
        found = {k: v for k, v in found.items() if k.startswith(f"{only}.")}
        expected = {k: v for k, v in expected.items() if k.startswith(f"{only}.")}
    missing = sorted(expected.keys() - found.keys())
    unexpected = sorted(found.keys() - expected.keys())
    misfit = sorted(k for k in expected.keys() & found.keys() if found[k] != expected[k])
    problems = []
    if missing:
        problems.append(f"missing {len(missing)} tensor(s): {_few(missing)}")
    if unexpected:
        problems.append(f"{len(unexpected)} unexpected tensor(s): {_few(unexpected)}")
    if misfit:
        details = [f"{k} is {found[k][0]} {found[k][1]}, needs {expected[k][0]} {expected[k][1]}" for k in misfit]
        problems.append(f"{len(misfit)} tensor(s) of the wrong shape or dtype: {_few(details)}")
    if problems:
        problems += [f"no {part} tensor at all" for part in absent_parts]
        parts = sorted({key.split(".", 1)[0] for key in missing + unexpected + misfit} | set(absent_parts))
        raise ModelLoadError(f"{weights}: weights do not fit the {' and '.join(parts)} in config.json: "
                             + "; ".join(problems))


def load(path: Path | str, device: str | torch.device = "cpu") -> AnyLacoModel:
    """Rebuild an exported LACO model (no Lightning, no unpickling).

    Nothing is built from an untrusted size: config.json's sizes are checked against their bounds
    (``read_config``), then the weights file's header against the network the config implies (built
    on the meta device), and only then is the model built and filled (``load_weights``)."""
    path = Path(path)
    config = read_config(path)
    model_config = config_from_export(path, config)
    weights = path / WEIGHTS_FILE
    header = read_header(weights)
    stored = [name for name in MODEL_CLASSES[config["kind"]][0].encoder_names  # as _exported_parts decides
              if getattr(model_config, name).trainable or getattr(model_config, name).kind == "scratch"]
    absent = tuple(name for name in stored if not any(key.startswith(f"{name}.") for key in header))
    _check_layout(weights, header, _planned_network(config["kind"], model_config), only="network",
                  absent_parts=absent)
    model = MODEL_CLASSES[config["kind"]][0](model_config)
    load_weights(model, path, config)
    return model.to(device).eval()


def load_weights(model: AnyLacoModel, path: Path, config: dict) -> None:
    """Fill ``model`` with the weights of the export at ``path`` (``config``: its :func:`read_config`).

    All of them or none: the file must hold exactly the tensors ``model`` exports, with their shapes
    and dtypes, finite, and the encoders ``model`` rebuilt must have the export's fingerprints.
    ``load`` builds the model from the export's own config; fine-tuning
    (``LacoTrainingModule.init_from``) passes the one its config built, checked to match first."""
    weights = path / WEIGHTS_FILE
    _check_layout(weights, read_header(weights), layout_of(_exported_tensors(model)))
    state = _read_weights(weights, config)
    non_finite = _non_finite(state)
    if non_finite:
        raise ModelLoadError(f"{weights}: NaN or infinite values in {len(non_finite)} tensor(s): {_few(non_finite)}")
    for prefix, module in _exported_parts(model).items():
        part = {k[len(prefix) + 1:]: v for k, v in state.items() if k.startswith(f"{prefix}.")}
        module.load_state_dict(part, strict=True)
        if hasattr(module, "refresh_fingerprint"):
            module.refresh_fingerprint()
    for name in model.encoder_names:
        expected = config.get(f"{name}_fingerprint")
        if expected and not isinstance(expected, str):
            raise ModelLoadError(f"{path / CONFIG_FILE}: {name}_fingerprint: expected a string of hex digits, "
                                 f"got {shown_value(expected)}")
        if expected and getattr(model, name).fingerprint != expected:
            # config.json's text, quoted unless it is hex digits: a line break in it cannot break the message
            shown = expected[:12] if re.fullmatch(r"[0-9a-f]+", expected) else shown_value(expected, 40)
            raise ModelLoadError(f"{path}: the {name} built from config.json has fingerprint "
                                 f"{getattr(model, name).fingerprint[:12]}, the model was trained with {shown} "
                                 "(different backbone weights on this machine)")


