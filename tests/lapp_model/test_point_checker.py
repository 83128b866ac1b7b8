"""The point-cloud checker (Table 1's oracle row): its arm is lapp_sim's, its verdicts the simulator's."""

from __future__ import annotations

import io

import numpy as np
import pytest
from PIL import Image

from lapp_data.episode import SEGMENTATION_ROBOT, read_episode
from lapp_model.checker.point_checker import (
    XARM7_PRIMITIVES,
    FrameCheck,
    PointChecker,
    PointCheckerConfig,
    PointCheckerError,
    dh_frames,
    forbidden_contact,
)
from lapp_model.core.frame import RgbdFrame
from pipelines import build_shards, sim_render
from tests.support.scenes import random_configs


@pytest.fixture(scope="module")
def rendered(tmp_path_factory):
    """Rendered held-out scenes with D435-like depth and masks, and their shards."""
    root = tmp_path_factory.mktemp("checker")
    for split, seed in (("unseen_class", 5), ("unseen_instance", 6)):
        assert sim_render.main(["--split", split, "--scenes", "3", "--seed", str(seed), "--states-per-scene", "40",
                                "--out", str(root / split)]) == 0
    assert build_shards.main(["--episodes", str(root / "unseen_class"), str(root / "unseen_instance"),
                              "--out", str(root / "shards")]) == 0
    episodes = {p.stem: read_episode(p) for p in sorted(root.glob("*/*.mcap"))}
    return episodes, root / "shards"


def _frame(episode) -> tuple[RgbdFrame, np.ndarray]:
    image = episode.images[0]
    colour = np.asarray(Image.open(io.BytesIO(image.data)).convert("RGB"))
    return (RgbdFrame(colour=colour, depth_mm=image.depth_mm, camera=image.camera,
                      capture_joints=image.capture_joints), image.segmentation)


def test_the_arm_is_lapp_sims_collision_model():
    from lapp_sim.fast_collision import arm_segments

    truth = arm_segments()
    assert len(XARM7_PRIMITIVES) == len(truth)
    for mine, seg in zip(XARM7_PRIMITIVES, truth):
        assert mine.frame == seg.frame, seg.link
        np.testing.assert_allclose(mine.p0, seg.p0, atol=1e-9, err_msg=seg.link)
        np.testing.assert_allclose(mine.p1, seg.p1, atol=1e-9, err_msg=seg.link)
        assert mine.radius == pytest.approx(seg.radius) and mine.cylinder == (seg.cylinder_half_length is not None)


def test_frames_and_table_clearance_match_lapp_sim():
    from lapp_sim.fast_collision import ArmCollisionModel

    q = random_configs(64, seed=3)
    truth = ArmCollisionModel()
    np.testing.assert_allclose(dh_frames(PointCheckerConfig().chain, q), truth.frames(q), atol=1e-9)
    checker = PointChecker()
    np.testing.assert_allclose(checker.table_clearance(checker.primitive_ends(q)), truth.table_clearance(q),
                               atol=1e-9)


def test_point_clearance_is_exact_for_capsules_and_cylinders():
    """Against segment distances (capsules) and an explicit inside test (the cylinders)."""
    from lapp_model.checker.point_checker import _primitive_clearance
    from lapp_sim.fast_collision import segment_distances

    checker = PointChecker()
    ends = checker.primitive_ends(random_configs(1, seed=4))[0]  # M x 2 x 3
    rng = np.random.default_rng(0)
    centres = ends.mean(axis=1)
    points = (centres[rng.integers(len(centres), size=3000)] + rng.normal(scale=0.08, size=(3000, 3)))
    got = _primitive_clearance(ends, checker.radius, checker.cylinder, points)  # M x N
    for m, primitive in enumerate(XARM7_PRIMITIVES):
        a, b = ends[m, 0], ends[m, 1]
        if not primitive.cylinder:
            expected = segment_distances(a[:, None], b[:, None], points.T, points.T) - primitive.radius
            np.testing.assert_allclose(got[m], expected, atol=1e-9)
            continue
        axis = (b - a) / np.linalg.norm(b - a)
        along = (points - a) @ axis
        radial = np.linalg.norm(points - a - along[:, None] * axis, axis=1)
        inside = (along >= 0) & (along <= np.linalg.norm(b - a)) & (radial <= primitive.radius)
        assert inside.any() and (~inside).any()
        np.testing.assert_array_equal(got[m] < 0, inside)
        outside_radially = (along >= 0) & (along <= np.linalg.norm(b - a)) & ~inside
        np.testing.assert_allclose(got[m][outside_radially], radial[outside_radially] - primitive.radius, atol=1e-9)


def test_a_prompt_allows_the_objects_it_names_and_never_the_table():
    checker = PointChecker()
    q = random_configs(8, seed=1)
    flange = dh_frames(checker.config.chain, q)[:, 7, :3, 3]
    far = np.array([[3.0, 3.0, 3.0]])
    # object 1 sits on the flange of state 0; object 3 far from every state
    check = FrameCheck(checker, points=np.concatenate([flange[:1], far]), object_starts=np.array([0, 1]),
                       objects=np.array([1, 3]), table_height=-5.0)
    objects, table = check.clearances(q)
    assert objects.shape == (8, 4) and np.isinf(objects[:, [0, 2]]).all()
    assert objects[0, 1] < 0 and (objects[:, 3] > 0).all() and (table > 0).all()
    assert check.collides(q, 0)[0] and not check.collides(q, 0b10)[0]
    assert check.collides(q, np.array([0b1000] * 8))[0]
    raised = FrameCheck(checker, check.points, check.object_starts, check.objects, table_height=5.0)
    assert raised.collides(q, 0b1111).all(), "the table is below every state: no prompt allows it"
    assert (forbidden_contact(objects, table, 0b10) == check.collides(q, 0b10)).all()


@pytest.mark.slow
def test_contacts_agree_with_the_simulator_and_ignore_the_arms_own_pixels(rendered):
    episodes, _ = rendered
    checker = PointChecker()
    agree, touching, found = [], 0, 0
    for episode in episodes.values():
        frame, mask = _frame(episode)
        check = checker.frame_check(frame, mask)
        objects, _ = check.clearances(episode.joints)
        n = episode.object_collision.shape[1]
        contact = np.zeros_like(episode.object_collision)
        contact[:, :min(n, objects.shape[1])] = objects[:, :n] < 0
        agree.append((contact == episode.object_collision).mean())
        touching += int(episode.object_collision.sum())
        found += int((contact & episode.object_collision).sum())
        # at capture the arm is clear of every object; its own pixels, if read as an object, would touch it
        at_capture = checker.frame_check(frame, mask).clearances(frame.capture_joints)[0]
        assert (at_capture >= 0).all()
        relabelled = np.where(mask == SEGMENTATION_ROBOT, 1, mask).astype(np.uint16)
        assert (checker.frame_check(frame, relabelled).clearances(frame.capture_joints)[0][:, 0] < 0).all()
    assert touching > 10
    assert np.mean(agree) > 0.95 and found / touching > 0.8


@pytest.mark.slow
def test_the_checker_scores_the_shards_samples_through_evaluate(rendered):
    from lapp_model.evaluation.scores import evaluate_point_checker, missing_geometry, shard_frames
    from lapp_model.inputs.shard_index import load_shard_index

    episodes, shards = rendered
    index = load_shard_index(shards)
    assert missing_geometry(index, masks=True) is None
    frame, mask = shard_frames(index)(0)
    from_episode, episode_mask = _frame(episodes[index.image_scene[0]])
    assert (frame.depth_mm == from_episode.depth_mm).all() and (mask == episode_mask).all()
    result = evaluate_point_checker(index, shard_frames(index))
    for split in ("test_unseen_class", "test_unseen_instance"):
        assert result["by_split"][split]["accuracy"] > 0.9
        assert result["by_split"][split]["balanced_accuracy"] > 0.75


@pytest.mark.slow
def test_frames_the_checker_cannot_use_are_refused(rendered):
    episodes, _ = rendered
    frame, mask = _frame(next(iter(episodes.values())))
    checker = PointChecker()
    with pytest.raises(PointCheckerError, match="segmentation is"):
        checker.frame_check(frame, mask[:-4])
    with pytest.raises(PointCheckerError, match="no depth"):
        checker.frame_check(RgbdFrame(frame.colour, None, frame.camera, frame.capture_joints), mask)
    with pytest.raises(PointCheckerError, match="non-finite"):
        checker.frame_check(frame, mask).clearances(np.full((2, 7), np.nan))
    with pytest.raises(ValueError, match="primitives\\[0\\].frame"):
        PointCheckerConfig(primitives=(XARM7_PRIMITIVES[0].__class__(9, (0, 0, 0), (0, 0, 0), 0.1),))
