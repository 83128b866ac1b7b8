"""LACO: the language-conditioned collision function, its two models, training and evaluation.

This module is the package's public face: what users and ``planning`` need, and nothing else
of ``lapp_model`` is imported from outside it.

- ``load(dir)`` rebuilds an exported model (either kind) without Lightning;
- ``RgbdFrame`` / ``frame_from_arrays`` / ``frame_from_encoded``: one camera frame (colour, depth, intrinsics, the
  camera's pose, the arm's joints at capture), what a model is conditioned on;
- ``LacoPredictor``: what ``model.condition(frame, prompt)`` returns, ``prob`` and
  ``prob_and_grad`` over joint configurations; ``LacoLogits`` its raw outputs;
- ``LacoModel`` (kind ``"rgb"``) and ``RgbdLacoModel`` (kind ``"rgbd"``), and ``MODEL_KINDS``;
- ``grounding_report(model, frame, prompt)``: per phrase, the trained names it snaps to, the share of the
  frame's points it allows and its warnings (``GroundingReport``, ``PhraseGrounding``,
  ``UNKNOWN_NAME_THRESHOLD``);
- ``point_beliefs(model, frame, prompt)``: an RGB-D model's p(obstacle) and p(allowed) for each of the frame's
  points (``PointBeliefs``), what a recording of a plan draws.

Names resolve on first use, so ``import lapp_model`` stays cheap (no torch until needed).
"""

from __future__ import annotations

import importlib

_FACE = {
    "load": "lapp_model.export",
    "ModelLoadError": "lapp_model.export",
    "MODEL_KINDS": "lapp_model.core.predictor",
    "LacoPredictor": "lapp_model.core.predictor",
    "LacoLogits": "lapp_model.core.predictor",
    "RgbdFrame": "lapp_model.core.frame",
    "frame_from_arrays": "lapp_model.core.frame",
    "frame_from_encoded": "lapp_model.core.frame",
    "LacoModel": "lapp_model.rgb.model",
    "RgbdLacoModel": "lapp_model.rgbd.model",
    "ScenePointsError": "lapp_model.rgbd.scene_points",
    "grounding_report": "lapp_model.rgbd.grounding",
    "GroundingReport": "lapp_model.rgbd.grounding",
    "PhraseGrounding": "lapp_model.rgbd.grounding",
    "UNKNOWN_NAME_THRESHOLD": "lapp_model.rgbd.grounding",
    "point_beliefs": "lapp_model.rgbd.beliefs",
    "PointBeliefs": "lapp_model.rgbd.beliefs",
}


def __getattr__(name: str):
    module = _FACE.get(name)
    if module is None:
        raise AttributeError(f"module 'lapp_model' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_FACE))


__all__ = sorted(_FACE)
