"""The RGB-D LACO: its front end on rendered frames, its predictor's contract, export and bad input."""

from __future__ import annotations

import io

import numpy as np
import pytest
import torch
from PIL import Image

from lapp_data.episode import SEGMENTATION_ROBOT, read_episode
from lapp_model.backbones import TextEncoderSpec
from lapp_model.core.frame import RgbdFrame
from lapp_model.rgbd.model import RgbdLacoConfig, RgbdLacoModel
from lapp_model.rgbd.network import XARM7_CHAIN, RgbdNetworkConfig
from lapp_model.rgbd.scene_points import ScenePointsConfig, ScenePointsError, scene_points
from pipelines import sim_render
from tests.support.scenes import random_configs

PHRASES = TextEncoderSpec(kind="sentence_transformers", granularity="phrases")
"""The default text path: MiniLM (pip-installed) sentence embeddings, one per phrase."""


@pytest.fixture(scope="module")
def rendered(tmp_path_factory):
    """Three rendered scenes with D435 depth: (episode, colour) each."""
    out = tmp_path_factory.mktemp("rgbd")
    assert sim_render.main(["--scenes", "3", "--seed", "5", "--states-per-scene", "4", "--out", str(out)]) == 0
    episodes = [read_episode(p) for p in sorted(out.glob("*.mcap"))]
    return [(ep, np.asarray(Image.open(io.BytesIO(ep.images[0].data)).convert("RGB"))) for ep in episodes]


def _frame(episode, colour) -> RgbdFrame:
    image = episode.images[0]
    return RgbdFrame(colour=colour, depth_mm=image.depth_mm, camera=image.camera, capture_joints=image.capture_joints)


@pytest.fixture(scope="module")
def model():
    torch.manual_seed(0)
    return RgbdLacoModel(RgbdLacoConfig(text_encoder=PHRASES, network=RgbdNetworkConfig(d_point=16, n_heads=2,
                                                                                          head_hidden=(16,))))


def test_xarm7_chain_is_lapp_sims_dh_table():
    from lapp_sim.xarm7 import DH_A, DH_ALPHA, DH_D, TOOL_LENGTH

    assert XARM7_CHAIN.d == pytest.approx(DH_D) and XARM7_CHAIN.a == pytest.approx(DH_A)
    assert XARM7_CHAIN.alpha == pytest.approx(DH_ALPHA) and XARM7_CHAIN.tool_length == pytest.approx(TOOL_LENGTH)


@pytest.mark.slow
def test_scene_points_drop_the_arm_and_the_table_and_keep_every_object(rendered):
    for episode, colour in rendered:
        image = episode.images[0]
        points = scene_points(colour, image.depth_mm, image.camera, image.capture_joints, XARM7_CHAIN)
        seg = points.segment_ids(image.segmentation)[points.valid]
        assert not (seg == SEGMENTATION_ROBOT).any(), "the arm's own points must be removed by the DH chain"
        on_objects = (seg >= 1) & (seg < SEGMENTATION_ROBOT)
        # the rest are mostly object silhouettes whose cell's pixel the mask calls background
        assert on_objects.mean() > 0.5, "most kept points lie on objects (the table plane is removed)"
        visible = [k for k in range(len(episode.scene.objects)) if (image.segmentation == k + 1).sum() > 150]
        for k in visible:
            assert (seg == k + 1).sum() >= 3, f"object {k} is visible but has no points"
        table_top = episode.scene.table.pose.position[2]
        assert abs(points.table_height - table_top) < 0.005
        assert np.all(points.xyz[points.valid, 2] > table_top + 0.01)


@pytest.mark.slow
def test_scene_points_refuse_frames_an_rgbd_model_cannot_use(rendered):
    episode, colour = rendered[0]
    image = episode.images[0]
    args = {"colour": colour, "depth_mm": image.depth_mm, "camera": image.camera, "capture_joints": image.capture_joints,
                "chain": XARM7_CHAIN}
    with pytest.raises(ScenePointsError, match="depth"):
        scene_points(**{**args, "depth_mm": None})
    with pytest.raises(ScenePointsError, match="pose"):
        scene_points(**{**args, "camera": None})
    with pytest.raises(ScenePointsError, match="aligned"):
        scene_points(**{**args, "depth_mm": image.depth_mm[:-8]})
    with pytest.raises(ScenePointsError, match="finite"):
        scene_points(**{**args, "capture_joints": np.full(7, np.nan)})
    with pytest.raises(ScenePointsError, match="arm_radii"):
        scene_points(**args, config=ScenePointsConfig(arm_radii=(0.1,)))


@pytest.mark.slow
def test_condition_refuses_a_bare_colour_image(model, rendered):
    with pytest.raises(ScenePointsError, match="no depth"):
        model.condition(rendered[0][1], "the mug")


@pytest.mark.slow
def test_prob_and_grad_is_the_gradient_of_prob_and_rows_are_independent(model, rendered):
    predictor = model.condition(_frame(*rendered[0]), "you may touch the mug")
    q = random_configs(6, seed=1)
    p, g = predictor.prob_and_grad(q)
    assert torch.allclose(p, predictor.prob(q), atol=1e-6)
    eps = 1e-3
    for j in range(7):
        step = np.zeros(7)
        step[j] = eps
        numeric = (predictor.prob(q + step) - predictor.prob(q - step)) / (2 * eps)
        assert torch.allclose(g[:, j], numeric.to(g.dtype), atol=2e-3, rtol=2e-2)
    alone = predictor.prob(q[2:3])
    assert torch.allclose(alone, p[2:3], atol=1e-6)
    with pytest.raises(ValueError, match="non-finite"):
        predictor.prob(np.full((1, 7), np.nan))


@pytest.mark.slow
def test_a_prompt_naming_nothing_in_the_scene_is_a_valid_prompt(model, rendered):
    p = model.condition(_frame(*rendered[0]), "you may touch the blue airplane").prob(random_configs(4))
    assert p.shape == (4,) and torch.isfinite(p).all()


@pytest.mark.slow
def test_export_and_load_give_the_same_predictions(model, rendered, tmp_path):
    from lapp_model import load
    from lapp_model.export import export_model, read_config

    export_model(model, tmp_path / "m")
    assert read_config(tmp_path / "m")["kind"] == "rgbd"
    loaded = load(tmp_path / "m")
    assert isinstance(loaded, RgbdLacoModel)
    frame, q = _frame(*rendered[1]), random_configs(5, seed=2)
    assert torch.allclose(model.condition(frame, "the cup").prob(q), loaded.condition(frame, "the cup").prob(q))


def test_phrase_similarity_grounds_by_meaning_in_the_text_models_space():
    """``allowed`` is an affine map of a point's best cosine similarity to a phrase: a point whose
    sentence-space vector is the name "airplane" is allowed by the unseen synonym "aircraft" more
    than by "laptop"; a masked (padding) phrase never counts, and no phrase allows nothing."""
    from lapp_model.backbones import build_text_encoder
    from lapp_model.rgbd.network import RgbdLacoNetwork

    encoder = build_text_encoder(PHRASES)
    net = RgbdLacoNetwork(RgbdNetworkConfig(d_point=16, n_heads=2, head_hidden=(16,)))
    names, _ = encoder(["airplane"])
    z = names[:, :1]  # (1, 1 point, D): the point's vector is the name's embedding
    tokens, mask = encoder(["aircraft", "laptop", "airplane, laptop", ""])
    with torch.no_grad():
        allowed = torch.cat([net.phrase_match(z, tokens[i:i + 1], mask[i:i + 1]) for i in range(4)])[:, 0]
    assert allowed[0] > allowed[1], "a synonym of the point's name allows it more than another name"
    scale, bias = net.match_scale.item(), net.match_bias.item()
    assert float(allowed[2]) == pytest.approx(scale + bias, abs=1e-4), "the best phrase decides: cos 1"
    assert float(allowed[3]) == pytest.approx(-scale + bias, abs=1e-4), "no phrase: similarity -1"
    padded = tokens[2:3].clone()
    padded[0, 1] = z[0, 0]
    hidden = mask[1:2].clone()  # "laptop" alone: its padding slot now holds the point's own vector
    padded[0, 0] = tokens[1, 0]
    assert torch.allclose(net.phrase_match(z, padded, hidden), net.phrase_match(z, tokens[1:2], mask[1:2]))


def test_phrase_thresholds_start_at_the_global_one_and_follow_the_phrase():
    """``phrase_thresholds``: each phrase's threshold is a learned linear function of its embedding,
    zero at the start (the network grounds as without it); raised along one name's embedding, it
    rises for that name by the full amount and for another name by their similarity's share."""
    from lapp_model.backbones import build_text_encoder
    from lapp_model.rgbd.network import RgbdLacoNetwork

    encoder = build_text_encoder(PHRASES)
    torch.manual_seed(0)
    plain = RgbdLacoNetwork(RgbdNetworkConfig(d_point=16, n_heads=2, head_hidden=(16,)))
    torch.manual_seed(0)
    net = RgbdLacoNetwork(RgbdNetworkConfig(d_point=16, n_heads=2, head_hidden=(16,), phrase_thresholds=True))
    tokens, mask = encoder(["airplane, laptop"])
    z = tokens[:, :2]  # two points: each on one phrase's own embedding
    with torch.no_grad():
        torch.testing.assert_close(net.phrase_match(z, tokens, mask), plain.phrase_match(z, tokens, mask))
        airplane, laptop = tokens[0, 0], tokens[0, 1]
        net.phrase_offset.weight.copy_(0.5 * airplane[None])
        moved = (net.phrase_match(z, tokens, mask) - plain.phrase_match(z, tokens, mask))[0]
    scale, cos = float(net.match_scale), float(airplane @ laptop)
    assert 0.0 < cos < 0.9
    # the airplane point: max(1 - 0.5, cos - 0.5 cos) = 0.5; the laptop point: max(cos - 0.5, 1 - 0.5 cos)
    assert float(moved[0]) == pytest.approx(-0.5 * scale, abs=1e-4)
    assert float(moved[1]) == pytest.approx(-0.5 * cos * scale, abs=1e-4)


def test_phrase_similarity_needs_phrase_tokens():
    with pytest.raises(ValueError, match="granularity: phrases"):
        RgbdLacoConfig(text_encoder=TextEncoderSpec(kind="sentence_transformers"), network=RgbdNetworkConfig())
    cross = RgbdLacoConfig(text_encoder=TextEncoderSpec(kind="sentence_transformers"),
                           network=RgbdNetworkConfig(grounding="cross_attention"))
    assert cross.network.grounding == "cross_attention"


def test_snap_carries_an_unseen_phrase_to_the_anchor_it_means():
    """With anchors, a phrase is a softmax mixture of anchor embeddings: an anchor maps (almost) onto
    itself, the unseen synonym "aircraft" onto "airplane", and without anchors a phrase is unchanged."""
    model = RgbdLacoModel(RgbdLacoConfig(text_encoder=PHRASES, network=RgbdNetworkConfig(d_point=16, n_heads=2,
                                                                                         head_hidden=(16,))))
    tokens, _ = model.text_encoder(["aircraft", "airplane", "laptop"])
    e = tokens[:, 0]
    assert torch.equal(model.network.snap(e), e), "no anchors: unchanged"
    model.set_anchor_phrases(("airplane", "laptop", "red laptop"))
    assert model.config.network.anchor_phrases == ("airplane", "laptop", "red laptop")
    snapped = model.network.snap(e)
    assert torch.allclose(snapped.norm(dim=-1), torch.ones(3), atol=1e-5)
    assert float(snapped[0] @ e[1]) > 0.99 > float(e[0] @ e[1]), "the synonym lands on its name"
    assert float(snapped[1] @ e[1]) > 0.99 and float(snapped[2] @ e[2]) > 0.9
    with pytest.raises(ValueError, match="phrase_similarity"):
        RgbdLacoModel(RgbdLacoConfig(text_encoder=TextEncoderSpec(kind="sentence_transformers"),
                                     network=RgbdNetworkConfig(d_point=16, n_heads=2, head_hidden=(16,),
                                                               grounding="cross_attention"))).set_anchor_phrases(("x",))


def test_phrase_template_words_each_phrase_and_names_itself_in_the_fingerprint():
    """``phrase_template``: each phrase of a prompt is embedded as the template filled with it (the
    bare encoder's embedding of that sentence); the template is part of the encoder's identity (a
    bare encoder's fingerprint is unchanged), and a template that could not word a phrase is refused."""
    from dataclasses import replace

    from lapp_model.backbones import BackboneConfigError, build_text_encoder

    bare = build_text_encoder(PHRASES)
    photo = build_text_encoder(replace(PHRASES, phrase_template="a photo of a {}."))
    tokens, mask = photo(["travel-sized water container, red chair"])
    filled, _ = bare(["a photo of a travel-sized water container.", "a photo of a red chair."])
    assert mask[0].tolist()[:3] == [True, True, False]
    torch.testing.assert_close(tokens[0, :2], filled[:, 0], atol=1e-5, rtol=0)
    torch.testing.assert_close(photo.embed_phrases(["red chair"]), bare(["red chair"])[0][:, 0], atol=1e-5, rtol=0)
    assert photo.fingerprint != bare.fingerprint and "phrase_template" not in bare.identity
    for template, why in (("a photo", "one '{}'"), ("{} and {}", "one '{}'"), ("{0}", "one '{}'"),
                          ("a {}, on a table", "comma")):
        with pytest.raises(BackboneConfigError, match=why):
            replace(PHRASES, phrase_template=template)
    with pytest.raises(BackboneConfigError, match="granularity='phrases'"):
        TextEncoderSpec(kind="sentence_transformers", phrase_template="a photo of a {}.")


@pytest.mark.slow
def test_templated_snap_compares_worded_phrases_and_mixes_the_bare_anchors(rendered):
    """With a template, a prompt's phrase is compared with the anchors worded alike and becomes a
    mixture of the bare anchors (the points' space): MiniLM puts the bare words "travel-sized water
    container" nearest "boat", the worded ones nearest "bottle", and the snapped phrase is the bare
    "bottle" however the anchors are worded. A worded model without anchors cannot be conditioned."""
    from dataclasses import replace

    def snapped(template):
        torch.manual_seed(0)
        spec = replace(PHRASES, phrase_template=template)
        m = RgbdLacoModel(RgbdLacoConfig(text_encoder=spec, network=RgbdNetworkConfig(d_point=16, n_heads=2,
                                                                                       head_hidden=(16,))))
        if template != "{}":
            with pytest.raises(ValueError, match="anchor phrases"):
                m.condition(_frame(*rendered[0]), "bottle")
        m.set_anchor_phrases(("boat", "bottle"))
        tokens, _ = m.prompt_tokens("travel-sized water container")
        return m.network.snap(tokens[None, :1])[0, 0], m
    bare_snap, bare_model = snapped("{}")
    worded_snap, worded_model = snapped("a photo of a {}.")
    boat, bottle = bare_model.point_space_embeddings(["boat", "bottle"])
    torch.testing.assert_close(worded_model.network.anchors, bare_model.network.anchors)
    assert float(bare_snap @ boat) > 0.95 > float(bare_snap @ bottle)
    assert float(worded_snap @ bottle) > 0.95 > float(worded_snap @ boat)
    with pytest.raises(ValueError, match="2 keys for 3 anchors"):
        worded_model.network.set_anchors(torch.zeros(3, 384), torch.zeros(2, 384))


def test_near_points_keep_the_counts_of_the_points_that_matter():
    """Counting each link point's nearest points gives the all-points logits and gradients when the rest
    are far, and padding (weight 0) never displaces a real point however near it lies."""
    import torch

    from lapp_model.rgbd.network import RgbdLacoNetwork, RgbdNetworkConfig, SceneContext

    torch.manual_seed(0)
    b, n, near = 2, 200, 48
    xyz = torch.rand(b, n, 3) * torch.tensor([0.6, 0.8, 0.3]) + torch.tensor([0.2, -0.4, 0.0])
    xyz[:, near // 2:] += 5.0  # all but a few points far from the arm
    w = torch.rand(b, n)
    pad = torch.zeros(b, 30, 3)  # padding at the base, nearer than anything: weight 0
    ctx = SceneContext(xyz=torch.cat([xyz, pad], 1), w_y_l=torch.cat([w, torch.zeros(b, 30)], 1),
                       w_y=torch.cat([w, torch.zeros(b, 30)], 1), table_height=torch.zeros(b))
    q = ((torch.rand(b, 5, 7) - 0.5) * 2)
    outs = []
    for k in (None, near):
        torch.manual_seed(1)
        net = RgbdLacoNetwork(RgbdNetworkConfig(near_points=k))
        qq = q.clone().requires_grad_(True)
        logits = net.state_logits(ctx, qq)
        (logits.y_l.sum() + logits.y.sum()).backward()
        outs.append((logits.y_l.detach(), logits.y.detach(), qq.grad))
    for full, truncated in zip(outs[0], outs[1], strict=True):
        torch.testing.assert_close(truncated, full, atol=1e-5, rtol=1e-4)


def test_a_step_that_needs_no_state_gradient_gives_the_same_logits_and_weight_gradients():
    """Training asks for no gradient w.r.t. the states or the points, so the state head computes its
    proximities without autograd; the logits and every gradient of the weights (the point weights from
    grounding, the head's parameters) must be those of the full graph, with near points or all."""
    import torch

    from lapp_model.rgbd.network import RgbdLacoNetwork, RgbdNetworkConfig, SceneContext

    torch.manual_seed(0)
    b, n = 2, 150
    xyz = torch.rand(b, n, 3) * torch.tensor([0.6, 0.8, 0.3]) + torch.tensor([0.2, -0.4, 0.0])
    q = (torch.rand(b, 6, 7) - 0.5) * 2
    for near in (None, 40):
        torch.manual_seed(1)
        net = RgbdLacoNetwork(RgbdNetworkConfig(near_points=near))
        results = []
        for states_need_grad in (True, False):
            w = torch.rand(b, n, generator=torch.Generator().manual_seed(2)).requires_grad_(True)
            ctx = SceneContext(xyz=xyz, w_y_l=w * 0.5, w_y=w, table_height=torch.zeros(b))
            qq = q.clone().requires_grad_(states_need_grad)
            net.zero_grad(set_to_none=True)
            logits = net.state_logits(ctx, qq)
            (logits.y_l.sum() + 2 * logits.y.sum()).backward()
            results.append((logits.y_l.detach(), logits.y.detach(), w.grad,
                            *(p.grad for p in net.head.parameters()), net.link_embed.grad))
            assert (qq.grad is not None) == states_need_grad
        for full, cheap in zip(*results, strict=True):
            torch.testing.assert_close(cheap, full, atol=1e-6, rtol=1e-5)
        assert results[1][2].abs().sum() > 0  # the point weights do learn through the counts
