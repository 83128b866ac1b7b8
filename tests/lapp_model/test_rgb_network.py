"""LACO network: the cached predictor is the masked full forward, modes, learning, input checks."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from lapp_model.core.losses import bce_loss
from lapp_model.core.predictor import LacoPredictor
from lapp_model.rgb.network import LacoNetwork
from tests.support.networks import (
    DI,
    DT,
    TI,
    TT,
    assert_grouped_equals_per_sample,
    forward_prob_and_grad,
    make_net,
    small_config,
    states,
    tokens,
    xarm7_chain,
)


@pytest.fixture(autouse=True)
def _one_thread():
    """The tensors here are tiny: one thread is as fast and does not stall when other jobs share the cores."""
    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(previous)


@pytest.mark.parametrize("n_valid", [TT, 5, 1])  # no padding, padding, the empty prompt (one valid token)
@pytest.mark.parametrize("dtype,tol", [(torch.float32, 1e-5), (torch.float64, 1e-10)])
@pytest.mark.parametrize("readout", ["mean", "state"])
def test_cached_predictor_matches_masked_full_forward(n_valid, dtype, tol, readout):
    net = make_net(dtype, readout=readout)
    image, text, mask = tokens(n_valid, dtype)
    q = states(16, dtype)
    ref_logits, ref_p, ref_g = forward_prob_and_grad(net, image, text, mask, q)
    pred = net.condition(image, text, mask)
    logits = pred.logits(q)
    torch.testing.assert_close(logits.y_l, ref_logits.y_l.detach(), atol=tol, rtol=tol)
    torch.testing.assert_close(logits.y, ref_logits.y.detach(), atol=tol, rtol=tol)
    torch.testing.assert_close(pred.prob(q), ref_p, atol=tol, rtol=tol)
    p, g = pred.prob_and_grad(q)
    torch.testing.assert_close(p, ref_p, atol=tol, rtol=tol)
    torch.testing.assert_close(g, ref_g, atol=tol, rtol=tol)
    assert g.abs().max() > 0  # the gradient is not trivially zero


def test_padding_is_a_no_op_and_batches_mix_prompt_lengths():
    """Rows with different prompt lengths in one training batch equal their own predictors,
    and the contents of padding positions do not matter."""
    net = make_net()
    g = torch.Generator().manual_seed(5)
    image = torch.randn(3, TI, DI, generator=g)
    text = torch.randn(3, TT, DT, generator=g)
    lengths = [1, 4, 9]
    mask = torch.arange(TT)[None, :] < torch.tensor(lengths)[:, None]
    q = states(3)
    batched = net(image, text, mask, q).y_l
    noisy = torch.where(mask[..., None], text, torch.randn_like(text) * 100)
    torch.testing.assert_close(net(image, noisy, mask, q).y_l, batched, atol=1e-5, rtol=1e-5)
    for i in range(3):
        single = net.condition(image[i], noisy[i], mask[i]).logits(q[i:i + 1]).y_l
        torch.testing.assert_close(single, batched[i:i + 1], atol=1e-5, rtol=1e-5)


def test_context_does_not_see_the_state_only_in_cached_mode():
    """In context_cached mode the state changes only its own token; the modes really differ."""
    cached, full = make_net(attention="context_cached"), make_net(attention="full")
    full.load_state_dict(cached.state_dict())  # same weights, different attention masks
    image, text, mask = tokens(6)
    q = states(4)
    a = cached(image.expand(4, -1, -1), text.expand(4, -1, -1), mask.expand(4, -1), q).y_l
    b = full(image.expand(4, -1, -1), text.expand(4, -1, -1), mask.expand(4, -1), q).y_l
    assert not torch.allclose(a, b, atol=1e-4)


@pytest.mark.parametrize("chunk_size", [None, 1, 3])
def test_full_mode_predictor_equals_forward_for_each_state(chunk_size):
    net = make_net(attention="full")
    image, text, mask = tokens(7)
    q = states(5)
    ref_logits, ref_p, ref_g = forward_prob_and_grad(net, image, text, mask, q)
    pred = net.condition(image, text, mask, chunk_size=chunk_size)
    torch.testing.assert_close(pred.prob(q), ref_p, atol=1e-5, rtol=1e-5)
    for i in range(len(q)):  # one state per call, as the public planner does
        torch.testing.assert_close(pred.prob(q[i:i + 1]), ref_p[i:i + 1], atol=1e-5, rtol=1e-5)
    p, g = pred.prob_and_grad(q)
    torch.testing.assert_close(p, ref_p, atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(g, ref_g, atol=1e-5, rtol=1e-5)


@pytest.mark.parametrize("attention", ["full", "context_cached"])
def test_without_language_text_is_ignored(attention):
    net = make_net(use_language=False, attention=attention)
    assert net.text_proj is None
    image, text, mask = tokens(6)
    q = states(4)
    other_text = torch.randn_like(text) * 10
    base = net(image.expand(4, -1, -1), None, None, q).y_l
    torch.testing.assert_close(net(image.expand(4, -1, -1), text.expand(4, -1, -1), mask.expand(4, -1), q).y_l,
                               base, atol=0, rtol=0)
    torch.testing.assert_close(net(image.expand(4, -1, -1), other_text.expand(4, -1, -1), ~mask.expand(4, -1),
                                   q).y_l, base, atol=0, rtol=0)
    torch.testing.assert_close(net.condition(image, text, mask).prob(q), torch.sigmoid(base), atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(net.condition(image).prob(q), net.condition(image, other_text, mask).prob(q),
                               atol=0, rtol=0)


@pytest.mark.parametrize("attention", ["full", "context_cached"])
def test_training_reduces_bce_on_a_synthetic_problem(attention):
    """Labels that are a function of q and of the prompt: the network must read both."""
    torch.manual_seed(0)
    net = LacoNetwork(small_config(attention=attention)).train()
    image, text, mask = tokens(5)
    n = 128
    q = states(n, seed=3)
    prompt_on = torch.arange(n) % 2 == 0  # half the rows see a second prompt
    texts = torch.where(prompt_on[:, None, None], text, -text)
    y = (q[:, 0] + 0.5 * q[:, 1] > 0)  # "collides" depends on the configuration
    y_l = y & ~prompt_on  # the first prompt allows these collisions
    opt = torch.optim.AdamW(net.parameters(), lr=3e-3)

    def loss():
        return bce_loss(net(image.expand(n, -1, -1), texts, mask.expand(n, -1), q), y_l, y, aux_weight=1.0)

    with torch.no_grad():
        start = loss().item()
    for _ in range(40):
        opt.zero_grad()
        value = loss()
        value.backward()
        opt.step()
    with torch.no_grad():
        end = loss().item()
    assert end < 0.5 * start, (start, end)
    net.eval()
    # the conditioned predictors see the learned function: the second prompt allows nothing ...
    assert ((net.condition(image, -text, mask).prob(q) > 0.5) == y).float().mean() > 0.8
    # ... and under the first prompt these collisions are allowed
    assert (net.condition(image, text, mask).prob(q) < 0.5).float().mean() > 0.8


def test_bce_loss_weights_the_auxiliary_term():
    from lapp_model.core.predictor import LacoLogits

    logits = LacoLogits(y_l=torch.tensor([0.0, 2.0]), y=torch.tensor([1.0, -1.0]))
    y_l, y = torch.tensor([True, False]), torch.tensor([1.0, 0.0])
    bce = torch.nn.functional.binary_cross_entropy_with_logits
    expected = bce(logits.y_l, y_l.float()) + 0.3 * bce(logits.y, y)
    torch.testing.assert_close(bce_loss(logits, y_l, y, aux_weight=0.3), expected)
    with pytest.raises(ValueError, match="shape"):
        bce_loss(logits, y_l[:1], y, aux_weight=1.0)


def test_predictor_accepts_numpy_and_float64_and_keeps_weights_gradient_free():
    net = make_net()
    image, text, mask = tokens(4)
    pred = net.condition(image[None], text[None], mask[None])
    assert isinstance(pred, LacoPredictor)
    q = states(6).double().numpy()
    p32 = pred.prob(q.astype(np.float32))
    p, g = pred.prob_and_grad(q)
    assert p.shape == (6,) and g.shape == (6, 7) and p.dtype == torch.float32
    torch.testing.assert_close(pred.prob(q), p32)
    torch.testing.assert_close(p, p32, atol=1e-6, rtol=1e-6)
    assert all(param.grad is None for param in net.parameters())
    assert pred.prob(np.zeros((0, 7))).shape == (0,)


def test_predictor_gradient_matches_finite_differences():
    net = make_net(torch.float64)
    image, text, mask = tokens(3, torch.float64)
    pred = net.condition(image, text, mask)
    q = states(3, torch.float64)
    _, g = pred.prob_and_grad(q)
    eps = 1e-6
    for j in range(7):
        dq = torch.zeros_like(q)
        dq[:, j] = eps
        fd = (pred.prob(q + dq) - pred.prob(q - dq)) / (2 * eps)
        torch.testing.assert_close(g[:, j], fd, atol=1e-7, rtol=1e-5)


@pytest.mark.parametrize("bad,match", [
    (np.zeros(7), r"shape \(B, 7\).*q\[None\]"),
    (np.zeros((3, 6)), r"shape \(B, 7\); got \(3, 6\)"),
    (np.zeros((2, 3, 7)), r"shape \(B, 7\)"),
    (np.array([[0.0] * 7, [np.nan] + [0.0] * 6]), r"non-finite.*first rows \[1\]"),
    (torch.full((2, 7), float("inf")), r"non-finite"),
    (np.zeros((2, 7), dtype=np.int64), r"floating point"),
])


@pytest.mark.parametrize("method", ["prob", "prob_and_grad", "logits"])
def test_bad_states_raise_value_errors(bad, match, method):
    net = make_net()
    pred = net.condition(*tokens(4))
    with pytest.raises(ValueError, match=match):
        getattr(pred, method)(bad)


def test_bad_tokens_and_configs_raise_value_errors():
    net = make_net()
    image, text, mask = tokens(4)
    with pytest.raises(ValueError, match="image_tokens"):
        net.condition(image[:, :5], text, mask)
    with pytest.raises(ValueError, match="one example"):
        net.condition(image.expand(2, -1, -1), text, mask)
    with pytest.raises(ValueError, match="text_mask"):
        net.condition(image, text, mask[:3])
    with pytest.raises(ValueError, match="use_language"):
        net.condition(image)
    with pytest.raises(ValueError, match="q must have shape"):
        net(image[None], text[None], mask[None], torch.zeros(2, 7))
    with pytest.raises(ValueError, match="divisible"):
        small_config(d_model=30, n_heads=4)
    with pytest.raises(ValueError, match="attention"):
        small_config(attention="sparse")


@pytest.mark.parametrize("readout", ["mean", "state"])
def test_grouped_forward_equals_the_per_sample_forward(readout):
    q = assert_grouped_equals_per_sample(make_net(torch.float64, readout=readout))
    image, text, mask = tokens(TT)
    with pytest.raises(ValueError, match="context_cached"):
        make_net(attention="full").forward_grouped(image[None], text[None], mask[None], q[:1].float())


def test_weighted_bce_loss_is_the_weighted_mean():
    from lapp_model.core.predictor import LacoLogits

    logits = LacoLogits(y_l=torch.tensor([[0.5, -1.0], [2.0, 0.0]]), y=torch.tensor([[1.0, 0.0], [-1.0, 3.0]]))
    y_l, y = torch.tensor([[1.0, 0.0], [0.0, 1.0]]), torch.tensor([[1.0, 1.0], [0.0, 1.0]])
    w = torch.tensor([[3.0, 1.0], [1.0, 0.0]])  # a weighted positive and a padding entry
    bce = torch.nn.functional.binary_cross_entropy_with_logits
    per = bce(logits.y_l, y_l, reduction="none") + 0.5 * bce(logits.y, y, reduction="none")
    torch.testing.assert_close(bce_loss(logits, y_l, y, 0.5, weight=w), (per * w).sum() / w.sum())


def test_link_points_are_the_dh_forward_kinematics_of_lapp_sim():
    from lapp_model.core.kinematics import LinkPoints
    from lapp_sim.kinematics import dh_transforms

    q = np.random.default_rng(0).uniform(-np.pi, np.pi, (64, 7))
    points = LinkPoints(xarm7_chain())(torch.from_numpy(q)).numpy().reshape(64, 8, 3)
    frames = dh_transforms(q)
    np.testing.assert_allclose(points[:, :7], frames[:, :, :3, 3], atol=1e-12)
    tool_tip = frames[:, 6, :3, 3] + 0.12 * frames[:, 6, :3, 2]
    np.testing.assert_allclose(points[:, 7], tool_tip, atol=1e-12)
    from dataclasses import replace

    dense = LinkPoints(replace(xarm7_chain(), subdivisions=3))(torch.from_numpy(q)).numpy().reshape(64, -1, 3)
    assert dense.shape[1] == 8 + 7 * 2
    np.testing.assert_allclose(dense[:, :8], points, atol=1e-12)
    np.testing.assert_allclose(dense[:, 8], points[:, 0] + (points[:, 1] - points[:, 0]) / 3, atol=1e-12)
    np.testing.assert_allclose(dense[:, -1], points[:, 6] + 2 * (points[:, 7] - points[:, 6]) / 3, atol=1e-12)


def test_quick_profile_kinematics_are_the_xarm7s():
    """The CPU profile's DH numbers are typed in YAML (lapp_model knows no simulator): they
    must be the robot's own."""
    from pathlib import Path

    import yaml

    network = yaml.safe_load(Path("configs/laco_rgb_quick.yaml").read_text())["model"]["network"]
    assert network["state_features"] == "kinematic"
    cfg = small_config(state_features="kinematic", kinematics=network["kinematics"])
    from dataclasses import replace

    assert replace(cfg.kinematics, subdivisions=1) == xarm7_chain()


def test_kinematic_state_features_keep_the_cached_predictor_exact():
    net = make_net(torch.float64, state_features="kinematic", kinematics=xarm7_chain())
    image, text, mask = tokens(5, torch.float64)
    q = states(8, torch.float64)
    _, ref_p, ref_g = forward_prob_and_grad(net, image, text, mask, q)
    p, g = net.condition(image, text, mask).prob_and_grad(q)
    torch.testing.assert_close(p, ref_p, atol=1e-10, rtol=1e-10)
    torch.testing.assert_close(g, ref_g, atol=1e-10, rtol=1e-10)
    with pytest.raises(ValueError, match="kinematics"):
        small_config(state_features="kinematic")
