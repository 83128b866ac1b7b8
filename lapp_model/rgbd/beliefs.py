"""What an RGB-D LACO believes about each point of one frame for one prompt: p(obstacle), p(allowed).

Conditioning (:meth:`lapp_model.rgbd.network.RgbdLacoNetwork.condition_encoded`) turns each of the
frame's obstacle points (``scene_points``) into two weights: ``p(obstacle)`` (the point is on an object,
not table noise or a leftover) and ``p(obstacle) * (1 - p(allowed))`` (an object the prompt does not
allow). The predictor keeps only those weights, and only of the points that count (it drops the rest to
save time), so a person cannot see from it which points the prompt allowed. :func:`point_beliefs` runs the
same layers, the same way, and returns both probabilities for every valid point with its position, colour
and pixel: what ``plan.rrd`` and ``plan.mcap`` draw. Read beside the model, never fed back.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

__all__ = ["PointBeliefs", "point_beliefs"]


@dataclass(frozen=True)
class PointBeliefs:
    """The valid obstacle points of one frame (K of them) and the model's beliefs about each."""

    prompt: str
    """The prompt as the model was conditioned on it."""
    xyz: np.ndarray
    """K x 3 float32, the robot base frame (m)."""
    rgb: np.ndarray
    """K x 3 float32 in [0, 1], the cell's mean colour."""
    pixel: np.ndarray
    """K int64: a flat pixel index (row * width + column) of each point's cell."""
    p_obstacle: np.ndarray
    """K float32: the point is on an object."""
    p_allowed: np.ndarray
    """K float32: the prompt allows the point's object (0 everywhere for a model that reads no prompt)."""
    table_height: float
    """The supporting plane's height the model measured (m, base frame)."""

    def __len__(self) -> int:
        return len(self.xyz)


@torch.no_grad()
def point_beliefs(model, frame, prompt: str, points=None) -> PointBeliefs:
    """Each valid point's p(obstacle) and p(allowed) for a loaded RGB-D ``model`` conditioned on ``frame``
    and ``prompt`` (the paper's form, as ``condition`` takes it); ``points``: the frame's ``ScenePoints``,
    when already computed. An RGB model has no points: ``ValueError``."""
    if getattr(model, "kind", None) != "rgbd":
        raise ValueError(f"point_beliefs: an RGB-D model has per-point beliefs; this is a "
                         f"{getattr(model, 'kind', type(model).__name__)!r} model, which has no points")
    model.eval()
    model.check_wording()
    net = model.network
    points = model.frame_points(frame) if points is None else points
    encoded = net.encode_frame(torch.from_numpy(points.xyz), torch.from_numpy(points.rgb),
                               torch.from_numpy(points.valid), float(points.table_height))
    language = model.config.network.use_language
    tokens, mask = model.prompt_tokens(prompt) if language else (None, None)
    tokens, mask = (None, None) if tokens is None else (tokens[None], mask[None])
    if net.refines_without_prompt:
        logits = net.ground_refined(encoded.features, tokens, mask)
    else:
        logits = net.ground(encoded.features, encoded.valid, tokens, mask)
    valid = np.asarray(points.valid, dtype=bool)
    keep = torch.from_numpy(valid)
    p_obstacle = torch.sigmoid(logits.obstacle[0][keep]).float().numpy()
    p_allowed = (torch.sigmoid(logits.allowed[0][keep]).float().numpy() if language
                 else np.zeros_like(p_obstacle))
    return PointBeliefs(prompt=prompt, xyz=np.asarray(points.xyz)[valid], rgb=np.asarray(points.rgb)[valid],
                        pixel=np.asarray(points.pixel)[valid], p_obstacle=p_obstacle, p_allowed=p_allowed,
                        table_height=float(points.table_height))
