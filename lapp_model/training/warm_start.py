"""Training that starts from an export: what must match, which weights load, what stays frozen.

Fine-tuning (the twin model from the general one, sim-to-real from the twin) builds a model
from its own config and then loads an export into it; the two configs must describe the same
network, else the weights would mean something else.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import asdict
from pathlib import Path

import torch

from lapp_data.cli import UserInputError
from lapp_model.export import CONFIG_FILE, ModelLoadError, config_from_export, load_weights, read_config
from lapp_model.rgb.model import LacoConfig, LacoModel
from lapp_model.rgbd.model import RgbdLacoConfig, RgbdLacoModel


class FreezeError(UserInputError, ValueError):
    """``model.freeze`` names something that is not a part of the network."""


def freeze_parts(network: torch.nn.Module, names: Sequence[str]) -> None:
    """Keep the named parts of ``network`` at their weights: a part is a sub-module or parameter as the
    network names it (``point_in``, ``edges``, ``edges.0``, ``head``, ``link_embed``; for the RGB-D network's
    point encoder, ``point_in`` and ``edges``). The optimiser takes only trainable parameters, so a frozen
    part gets neither steps nor weight decay. An unknown name is an error, listing the parts there are."""
    parameters = dict(network.named_parameters())
    parts = sorted({key.split(".", 1)[0] for key in parameters})
    for name in names:
        chosen = [p for key, p in parameters.items() if key == name or key.startswith(f"{name}.")]
        if not chosen:
            raise FreezeError(f"model.freeze: {name!r} is not a part of the network; its parts are "
                              f"{', '.join(parts)}")
        for parameter in chosen:
            parameter.requires_grad_(False)


def _comparable(config: LacoConfig | RgbdLacoConfig) -> dict:
    """A model config as nested plain data, without the RGB-D anchor phrases (data-derived, see
    :func:`lapp_model.rgbd.vocabulary.anchor_union`): what a fine-tuning config must share with its export."""
    data = json.loads(json.dumps(asdict(config)))  # tuples -> lists, as the export's JSON holds them
    data["network"].pop("anchor_phrases", None)
    return data


def _first_difference(export: dict, own: dict, where: str = "") -> tuple[str, object, object] | None:
    """The first field (dotted path, in the export's order) whose value differs, or None."""
    for key in {**export, **own}:
        a, b = export.get(key), own.get(key)
        path = f"{where}.{key}" if where else key
        if isinstance(a, dict) and isinstance(b, dict):
            found = _first_difference(a, b, path)
            if found:
                return found
        elif a != b:
            return path, a, b
    return None


def start_from_export(model: LacoModel | RgbdLacoModel, path: Path) -> tuple[str, ...]:
    """Load the exported model at ``path`` into ``model`` (built from the fine-tuning config) and return
    its anchor phrases (() for an RGB model), which ``model`` then holds too.

    The configs must agree in every field but the anchors, else it is refused naming the first field
    that differs: loading weights into another shape of network would fail half-way, and into the same
    shape with other settings (radii, a text encoder) would silently mean something else. The weights
    are then checked as ``lapp_model.load`` checks them (all tensors, shapes, dtypes, finite,
    encoder fingerprints)."""
    path = Path(path)
    where = path / CONFIG_FILE
    config = read_config(path)
    kind, asks = config["kind"], model.kind
    if kind != asks:
        raise ModelLoadError(f"{where}: kind is {json.dumps(kind)}, the config asks {json.dumps(asks)} "
                             f"({'model.rgbd_network is set' if asks == 'rgbd' else 'no model.rgbd_network'})")
    exported = config_from_export(path, config)
    difference = _first_difference(_comparable(exported), _comparable(model.config))
    if difference:
        field, theirs, ours = difference
        raise ModelLoadError(f"{where}: {field} is {json.dumps(theirs)}, the config asks {json.dumps(ours)}")
    load_weights(model, path, config)
    anchors = exported.network.anchor_phrases if isinstance(exported, RgbdLacoConfig) else ()
    if anchors:
        model.set_anchor_phrases(anchors)
    return tuple(anchors)
