"""The conditioned RGB-D LACO's fast query (:mod:`lapp_model.rgbd.fast_query`) against the exact head it
replaces at inference: probabilities within 1e-4, gradients close, on a rendered frame, for states far from
the scene and touching it, at batch 1, 7 and 256; the cutoff's bound checked where it is made tight."""

from __future__ import annotations

import io

import numpy as np
import pytest
import torch
from PIL import Image

from lapp_data.episode import read_episode
from lapp_model.backbones import TextEncoderSpec
from lapp_model.core.frame import RgbdFrame
from lapp_model.rgbd.fast_query import FastQuery, head_lipschitz
from lapp_model.rgbd.model import RgbdLacoConfig, RgbdLacoModel
from lapp_model.rgbd.network import RgbdNetworkConfig
from pipelines import sim_render

PROMPT = "you may touch the duck"


@pytest.fixture(scope="module")
def frame(tmp_path_factory) -> RgbdFrame:
    """One rendered scene (seed 11: a laptop, a yellow bottle, a duck) as an RGB-D frame."""
    out = tmp_path_factory.mktemp("fast_query_episode")
    assert sim_render.main(["--scenes", "1", "--seed", "11", "--states-per-scene", "1", "--out", str(out)]) == 0
    (path,) = out.glob("*.mcap")
    image = read_episode(path).images[0]
    colour = np.asarray(Image.open(io.BytesIO(image.data)).convert("RGB"))
    return RgbdFrame(colour=colour, depth_mm=image.depth_mm, camera=image.camera, capture_joints=image.capture_joints)


@pytest.fixture(scope="module", params=[(1.0, None), (2.5, None), (1.0, 32)],
                ids=["as_initialised", "sharper_head", "nearest_32"])
def predictor(request, frame):
    """A random-weight RGB-D LACO with the default collision head (radii, softness, 128-64 MLP), its head's
    weights scaled (a sharper head, like a trained one: a larger Lipschitz bound, a larger cutoff) and
    ``near_points`` as the parameter says, conditioned on the frame."""
    scale, near = request.param
    torch.manual_seed(0)
    spec = TextEncoderSpec(kind="sentence_transformers", granularity="phrases")
    model = RgbdLacoModel(RgbdLacoConfig(text_encoder=spec, network=RgbdNetworkConfig(
        d_point=16, neighbours=4, point_layers=1, n_heads=2, near_points=near)))
    with torch.no_grad():
        for layer in model.network.head:
            if isinstance(layer, torch.nn.Linear):
                layer.weight.mul_(scale)
        model.network.link_embed.normal_()
    pred = model.condition(frame, PROMPT)
    assert pred.fast is not None and pred.ctx.xyz.shape[1] > 20, "the frame keeps points to count"
    assert (pred.fast.near is not None) == (near is not None), "near_points applies (2 x 32 < the kept points)"
    return pred


def _min_distance(pred, q: np.ndarray) -> np.ndarray:
    links = pred.network.link_points(torch.as_tensor(q, dtype=torch.float32)).reshape(len(q), -1, 3)
    return torch.cdist(links, pred.ctx.xyz[0]).amin(dim=(1, 2)).numpy()


@pytest.fixture(scope="module")
def states(predictor) -> dict[str, np.ndarray]:
    """Random states split by how near the arm's link points come to the kept points."""
    q = np.random.default_rng(3).uniform(-2.5, 2.5, (16000, 7))
    near = _min_distance(predictor, q)
    # "far": every link point past the largest radius (the first frame, fixed above the base, is always
    # within the cutoff of some point, so no state drops every pair)
    touching, far = q[near < 0.02], q[near > max(predictor.network.cfg.radii)]
    assert len(touching) >= 256 and len(far) >= 256, (len(touching), len(far))
    return {"touching": touching, "far": far, "mixed": q[:256]}


def _compare(pred, q: np.ndarray) -> None:
    exact = pred.exact()
    p_fast, g_fast = pred.prob_and_grad(q)
    p_exact, g_exact = exact.prob_and_grad(q)
    assert p_fast.shape == (len(q),) and g_fast.shape == (len(q), 7)
    assert float((p_fast - p_exact).abs().max()) <= 1e-4
    torch.testing.assert_close(g_fast, g_exact, rtol=1e-3, atol=1e-4)
    assert float((pred.prob(q) - exact.prob(q)).abs().max()) <= 1e-4
    torch.testing.assert_close(pred.prob(q), p_fast, rtol=0, atol=1e-6)


@pytest.mark.parametrize("batch", [1, 7, 256])
@pytest.mark.parametrize("where", ["touching", "far", "mixed"])
def test_fast_query_matches_the_exact_head(predictor, states, where, batch):
    q = states[where][:batch]
    assert len(q) == batch
    _compare(predictor, q)
    if predictor.fast.near is not None and where == "touching" and batch == 256:  # the crowded branch ran
        links = predictor.network.link_points(torch.as_tensor(q, dtype=torch.float32)).reshape(-1, 3)
        within = (torch.cdist(links, predictor.fast.xyz) < predictor.fast.cutoff).sum(1)
        assert int((within > predictor.fast.near).sum()) > 0


def test_touching_states_are_not_trivially_equal(predictor, states):
    """The comparison is not of two constants: touching states' probabilities vary, and the counts (zero
    for a far state's every link point but the base's) move them away from far states'."""
    p_touch, g_touch = predictor.exact().prob_and_grad(states["touching"][:64])
    p_far, _ = predictor.exact().prob_and_grad(states["far"][:64])
    assert float(p_touch.std()) > 1e-3 and float(g_touch.abs().max()) > 1e-2
    assert abs(float(p_touch.mean()) - float(p_far.mean())) > 1e-3


def test_chunked_queries_give_the_same_answers(predictor, states):
    q = states["mixed"]
    p, g = predictor.prob_and_grad(q)
    predictor.chunk_size = 50
    try:
        p_chunked, g_chunked = predictor.prob_and_grad(q)
    finally:
        predictor.chunk_size = None
    torch.testing.assert_close(p_chunked, p, rtol=0, atol=1e-6)
    torch.testing.assert_close(g_chunked, g, rtol=1e-5, atol=1e-6)


def test_the_neglect_bound_holds_where_the_cutoff_is_made_tight(predictor, states):
    """With a tolerance far above 1e-4 the cutoff shrinks to radii[-1] + 6 softness and dropped pairs
    visibly move the probability: the docstring's bound must still cover every state."""
    loose = FastQuery(predictor.network, predictor.ctx, tolerance=1e6)
    assert loose.cutoff == pytest.approx(max(predictor.network.cfg.radii) + 6 * predictor.network.cfg.softness)
    q = np.concatenate([states["touching"][:256], states["mixed"]])
    qt = torch.as_tensor(q, dtype=torch.float32)
    diff = (loose.prob(qt) - predictor.exact().prob(q)).abs().max()
    assert 0 < float(diff) <= loose.neglect_bound() + 1e-6
    assert predictor.fast.neglect_bound() <= 0.5e-4 + 1e-12 and predictor.fast.cutoff > loose.cutoff


def test_head_lipschitz_bounds_the_heads_slope(predictor):
    """The bound is an upper bound: no pair of random inputs moves the head more than L times as far."""
    head = predictor.network.head
    torch.manual_seed(1)
    x = torch.randn(2000, head[0].in_features)
    dx = 1e-2 * torch.randn_like(x)
    with torch.no_grad():
        ratio = (head(x + dx) - head(x)).norm(dim=1) / dx.norm(dim=1)
    assert float(ratio.max()) <= head_lipschitz(head)


def test_logits_and_training_keep_the_exact_head(predictor, states):
    """``logits`` (and so training's and evaluation's path, ``state_logits``) is the exact head."""
    q = states["touching"][:16]
    out = predictor.logits(q)
    with torch.no_grad():
        ref = predictor.network.state_logits(predictor.ctx, torch.as_tensor(q, dtype=torch.float32)[None])
    torch.testing.assert_close(out.y_l, ref.y_l[0], rtol=0, atol=0)


def test_the_fixed_link_points_are_the_ones_above_the_base(predictor, states):
    """The xArm7's first two frames (and the 3 points between them) never move: 24 of 29 link points do,
    and the fixed ones' logits, computed once, are the exact head's at any state."""
    fast = predictor.fast
    assert len(fast.moving) == 24 and len(fast.fixed_logits) == 5
    q = torch.as_tensor(states["mixed"][:3], dtype=torch.float32)
    links = predictor.network.link_points(q).reshape(3, -1, 3)
    fixed = torch.ones(links.shape[1], dtype=torch.bool)
    fixed[fast.moving] = False
    assert torch.equal(links[0, fixed], links[2, fixed]) and not torch.equal(links[0, ~fixed], links[2, ~fixed])


def test_a_frame_without_kept_points_answers_as_the_exact_head(predictor):
    from lapp_model.rgbd.network import RgbdPredictor, SceneContext

    empty = SceneContext(torch.zeros(1, 0, 3), torch.zeros(1, 0), torch.zeros(1, 0), torch.zeros(1))
    pred = RgbdPredictor(predictor.network, empty, None)
    q = np.random.default_rng(5).uniform(-2, 2, (7, 7))
    p, g = pred.prob_and_grad(q)
    p_exact, g_exact = pred.exact().prob_and_grad(q)
    assert float((p - p_exact).abs().max()) <= 1e-6
    torch.testing.assert_close(g, g_exact, rtol=1e-4, atol=1e-6)
    torch.testing.assert_close(pred.prob(q), p, rtol=0, atol=1e-6)


def test_the_link_jacobian_is_the_kinematics_gradient(predictor, states):
    """The revolute-joint Jacobian's points are LinkPoints' and its gradient autograd's, for any point weights."""
    from lapp_model.rgbd.link_jacobian import LinkJacobian

    chain = predictor.network.cfg.kinematics
    jac = LinkJacobian(chain, torch.float64)
    q = torch.as_tensor(states["mixed"][:32], dtype=torch.float64).requires_grad_(True)
    points, origins, axes = jac.points_and_frames(q.detach())
    reference = predictor.network.link_points(q).reshape(32, -1, 3)
    torch.testing.assert_close(points, reference.detach(), rtol=0, atol=1e-12)
    g_points = torch.randn(points.shape, generator=torch.Generator().manual_seed(2), dtype=torch.float64)
    (g_q,) = torch.autograd.grad((reference * g_points).sum(), q)
    torch.testing.assert_close(jac.grad(points, origins, axes, g_points), g_q, rtol=1e-9, atol=1e-10)
