"""Small RGB LACO networks and random inputs for them, and the reference the cached predictor and
the grouped forward are checked against (the masked per-sample training forward)."""

from __future__ import annotations

import numpy as np
import torch

from lapp_model.rgb.network import LacoNetwork, LacoNetworkConfig

TI, TT, DI, DT = 9, 12, 24, 16  # small token shapes standing in for CLIP's 197 x 768 and 77 x 512


def small_config(**overrides) -> LacoNetworkConfig:
    base = dict(image_token_dim=DI, text_token_dim=DT, d_model=64, n_layers=2, n_heads=4,
                state_hidden=(128, 128), head_hidden=(32, 16))
    base.update(overrides)
    return LacoNetworkConfig(**base)


def make_net(dtype=torch.float32, seed: int = 0, **overrides) -> LacoNetwork:
    torch.manual_seed(seed)
    return LacoNetwork(small_config(**overrides)).to(dtype).eval()


def tokens(n_valid: int, dtype=torch.float32, seed: int = 1):
    g = torch.Generator().manual_seed(seed)
    image = torch.randn(TI, DI, generator=g, dtype=dtype)
    text = torch.randn(TT, DT, generator=g, dtype=dtype)
    mask = torch.zeros(TT, dtype=torch.bool)
    mask[:n_valid] = True
    return image, text, mask


def states(n: int, dtype=torch.float32, seed: int = 2) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return (torch.rand(n, 7, generator=g, dtype=dtype) * 2 - 1) * np.pi


def forward_prob_and_grad(net: LacoNetwork, image, text, mask, q):
    """The reference: the masked training forward, one row per state, autograd w.r.t. q."""
    b = len(q)
    q = q.clone().requires_grad_(True)
    text_b = None if text is None else text.expand(b, -1, -1)
    mask_b = None if mask is None else mask.expand(b, -1)
    logits = net(image.expand(b, -1, -1), text_b, mask_b, q)
    p = torch.sigmoid(logits.y_l)
    (g,) = torch.autograd.grad(p.sum(), q)
    return logits, p.detach(), g


def assert_grouped_equals_per_sample(net: LacoNetwork, q_scale: float = 1.0) -> torch.Tensor:
    """Grouped forward (K states per context, contexts with different prompt lengths) against
    the per-sample training forward, state by state, values and gradients; returns the states."""
    g, k = 3, 6
    image = torch.stack([tokens(TT, torch.float64, seed=s)[0] for s in range(g)])
    text = torch.stack([tokens(TT, torch.float64, seed=s)[1] for s in range(g)])
    mask = torch.zeros(g, TT, dtype=torch.bool)
    for i, n in enumerate((TT, 4, 1)):
        mask[i, :n] = True
    q = (torch.rand(g, k, 7, dtype=torch.float64, generator=torch.Generator().manual_seed(3)) * 2 - 1) * q_scale
    q.requires_grad_()
    grouped = net.forward_grouped(image, text, mask, q)
    assert grouped.y_l.shape == (g, k)
    flat_q = q.detach().reshape(-1, 7).clone().requires_grad_()
    flat = net(image.repeat_interleave(k, 0), text.repeat_interleave(k, 0), mask.repeat_interleave(k, 0), flat_q)
    torch.testing.assert_close(grouped.y_l.reshape(-1), flat.y_l, atol=1e-10, rtol=1e-10)
    torch.testing.assert_close(grouped.y.reshape(-1), flat.y, atol=1e-10, rtol=1e-10)
    (gq,) = torch.autograd.grad(grouped.y_l.sum(), q)
    (fq,) = torch.autograd.grad(flat.y_l.sum(), flat_q)
    torch.testing.assert_close(gq.reshape(-1, 7), fq, atol=1e-10, rtol=1e-10)
    return q.detach()


def xarm7_chain():
    from lapp_model.core.kinematics import KinematicChain
    from lapp_sim.xarm7 import DH_A, DH_ALPHA, DH_D, TOOL_LENGTH

    return KinematicChain(d=tuple(DH_D), a=tuple(DH_A), alpha=tuple(DH_ALPHA), tool_length=TOOL_LENGTH)
