"""The predictor protocol both LACO models answer: ``prob(q)`` and ``prob_and_grad(q)``.

A model (``model.kind`` one of :data:`MODEL_KINDS`) is conditioned once on a frame and a
prompt and returns a :class:`LacoPredictor`; planners query it with batches of joint
configurations. The state checks live here once, so both models refuse the same bad input
with the same message.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

__all__ = ["MODEL_KINDS", "LacoLogits", "LacoPredictor"]

MODEL_KINDS = ("rgb", "rgbd")
"""``"rgb"``: the paper's LACO over one colour image's tokens (:mod:`lapp_model.rgb`);
``"rgbd"``: the default, over the depth frame's points (:mod:`lapp_model.rgbd`)."""


@dataclass(frozen=True)
class LacoLogits:
    """Per-row logits: ``y_l`` (collision the prompt does not allow) and auxiliary ``y``
    (any collision), both shape ``(B,)``."""

    y_l: torch.Tensor
    y: torch.Tensor



class LacoPredictor(abc.ABC):
    """LACO conditioned on one (frame, prompt): query it with batches of configurations.

    What ``model.condition(frame, prompt)`` returns for either model kind, and all that a
    planner needs of it. A subclass gives ``_logits`` for validated states; ``network`` is the
    model's network, whose ``cfg.state_dim``, ``_device`` and ``_dtype`` the checks read.

    ``q`` may be a numpy array or a torch tensor (or a nested list) of float32/float64,
    shape ``(B, state_dim)``; it is validated (shape, finiteness) with a ``ValueError``
    that names the problem, and cast to the network's dtype and device. Rows are
    independent: row ``i``'s outputs depend only on ``q[i]``.
    """

    def __init__(self, network: nn.Module, chunk_size: int | None) -> None:
        self.network = network
        self.chunk_size = chunk_size

    @abc.abstractmethod
    def _logits(self, q: torch.Tensor) -> LacoLogits:
        """Logits for validated states (cached or full-sequence, per subclass)."""

    def _chunks(self, q: torch.Tensor) -> list[torch.Tensor]:
        n = self.chunk_size or max(len(q), 1)
        return list(q.split(n)) if len(q) else [q]

    def _as_states(self, q, where: str) -> torch.Tensor:
        net = self.network
        d = net.cfg.state_dim
        if isinstance(q, torch.Tensor):
            if not q.is_floating_point():
                raise ValueError(f"{where}: q must be floating point (float32/float64); got {q.dtype}")
            t = q.detach()
        else:
            a = np.asarray(q)
            if a.dtype.kind != "f":
                raise ValueError(f"{where}: q must be floating point (float32/float64); got {a.dtype}")
            t = torch.from_numpy(np.ascontiguousarray(a))
        if t.ndim != 2 or t.shape[1] != d:
            hint = " (use q[None] for a single configuration)" if t.shape == (d,) else ""
            raise ValueError(f"{where}: q must have shape (B, {d}); got {tuple(t.shape)}{hint}")
        bad = ~torch.isfinite(t).all(dim=1)
        if bool(bad.any()):
            rows = torch.nonzero(bad).flatten()[:5].tolist()
            raise ValueError(f"{where}: q has non-finite values (NaN or inf) in {int(bad.sum())} row(s), "
                             f"first rows {rows}")
        return t.to(device=net._device, dtype=net._dtype)

    def logits(self, q) -> LacoLogits:
        """Both logits for each row of ``q`` (no autograd)."""
        q = self._as_states(q, f"{type(self).__name__}.logits")
        with torch.inference_mode():
            parts = [self._logits(c) for c in self._chunks(q)]
        return LacoLogits(torch.cat([p.y_l for p in parts]), torch.cat([p.y for p in parts]))

    def prob(self, q) -> torch.Tensor:
        """``sigmoid(y_l)``: probability of a collision the prompt does not allow, ``(B,)``.

        Runs under ``torch.inference_mode`` (the result cannot enter an autograd graph; use
        :meth:`prob_and_grad` for gradients)."""
        q = self._as_states(q, f"{type(self).__name__}.prob")
        with torch.inference_mode():
            return torch.cat([torch.sigmoid(self._logits(c).y_l) for c in self._chunks(q)])

    def prob_and_grad(self, q) -> tuple[torch.Tensor, torch.Tensor]:
        """``(prob (B,), d prob / d q (B, state_dim))``, batched.

        Rows are independent, so the gradient of ``prob.sum()`` is each row's own
        gradient. Autograd is asked for ``q`` only (``torch.autograd.grad(..., inputs=q)``),
        so the engine skips every weight-gradient product and ``.grad`` is never touched.
        """
        q = self._as_states(q, f"{type(self).__name__}.prob_and_grad")
        probs, grads = [], []
        with torch.enable_grad():
            for c in self._chunks(q):
                c = c.clone().requires_grad_(True)
                p = torch.sigmoid(self._logits(c).y_l)
                (g,) = torch.autograd.grad(p.sum(), c)
                probs.append(p.detach())
                grads.append(g)
        return torch.cat(probs), torch.cat(grads)
