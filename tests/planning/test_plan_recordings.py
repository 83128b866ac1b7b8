"""What LACO believed in the ``.rrd`` recordings (issue 27 item 3): ``plan_eval``'s per-problem recordings
carry the belief layers in the scene's world frame, and the image overlay lands where the camera saw each
point (read back with rerun's own reader)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from lapp_data.scene import Pose
from lapp_sim.depth_noise import DepthNoiseConfig
from planning.beliefs import POINT_ALLOWED, RGB_MODEL_NOTE, collision_colour, frame_beliefs
from planning.collision import scene_frame
from planning.problems import ProblemGenerator
from planning.recording import BELIEF_ENTITY_PATHS, ENTITY_PATHS, write_plan_recording
from planning.run_config import RunConfig
from planning.scene_plan import JointGoal, PlanSettings, plan
from planning.solve import solve_problem
from tests.planning.test_plan_foxglove import _packed, _rrd


@pytest.fixture(scope="module")
def tiny_rgbd(tmp_path_factory):
    """A random-weight RGB-D LACO, exported and loaded back."""
    import torch

    from lapp_model.backbones import TextEncoderSpec
    from lapp_model.export import export_model, load
    from lapp_model.rgbd.model import RgbdLacoConfig, RgbdLacoModel
    from lapp_model.rgbd.network import RgbdNetworkConfig

    torch.manual_seed(1)
    cfg = RgbdLacoConfig(text_encoder=TextEncoderSpec(kind="sentence_transformers", granularity="phrases"),
                         network=RgbdNetworkConfig(d_point=16, neighbours=4, point_layers=1, n_heads=2,
                                                   head_hidden=(16,)))
    out = tmp_path_factory.mktemp("rgbd_recordings")
    export_model(RgbdLacoModel(cfg), out)
    return out, load(out)


@pytest.fixture(scope="module")
def shifted_problem():
    """A sampled reach problem whose robot base stands 10 cm / 5 cm off the world origin."""
    problem = ProblemGenerator("reach_1lang", seed=0).problem(0)
    spec = problem.scene
    return replace(problem, scene=replace(spec, robot=replace(spec.robot, base_pose=Pose((0.1, 0.05, 0.0)))))


def test_plan_eval_recordings_carry_the_beliefs_in_the_world_frame(tiny_rgbd, shifted_problem, tmp_path):
    path, model = tiny_rgbd
    cfg = RunConfig(model=str(path), record=True, laco_threshold=0.6)
    rows = solve_problem(shifted_problem, [("trajopt", "laco"), ("trajopt", "ground_truth")], cfg,
                         {("trajopt", "laco"): tmp_path / "laco", ("trajopt", "ground_truth"): tmp_path / "gt"})
    assert all(r["status"] != "error" for r in rows), [r["reason"] for r in rows]
    frame = scene_frame(shifted_problem.scene, depth_noise=DepthNoiseConfig.preset(cfg.depth_noise))
    points = model.frame_points(frame)
    base = shifted_problem.scene.robot.base_pose.matrix()
    world = points.xyz[points.valid] @ base[:3, :3].T + base[:3, 3]
    for row in rows:
        rrd = _rrd(row["recording"])
        assert {"/" + e for e in ENTITY_PATHS if e != "world/objects"} <= set(rrd)
        for entity in BELIEF_ENTITY_PATHS:
            assert "/" + entity in rrd, (row["collision"], entity)
        (chunk,) = rrd["/world/beliefs/p_allowed"]
        np.testing.assert_allclose(np.asarray(chunk["Points3D:positions"].to_pylist()[0]), world, atol=1e-5)
        # the arm along the path: one probability per drawn state, and the capsules in its colour
        probs = [v[0] for c in rrd["/collision/laco_prob_along_path"] for v in c["Scalars:scalars"].to_pylist()]
        arm = [set(v) for c in rrd["/world/robot"] for v in c["Capsules3D:colors"].to_pylist()]
        assert len(probs) == len(arm) > 1 and all(len(colours) == 1 for colours in arm)
        assert {_packed(collision_colour(p, cfg.laco_threshold)) for p in probs} == set.union(*arm)
        (text,) = rrd["/prompt"]
        assert "scene points allowed" in text["TextDocument:text"].to_pylist()[0][0]


def test_the_overlay_is_the_allowed_points_where_the_camera_saw_them(tiny_rgbd, shifted_problem, tmp_path):
    _, model = tiny_rgbd
    frame = scene_frame(shifted_problem.scene, depth_noise=DepthNoiseConfig())
    beliefs = frame_beliefs(model, frame, "bag")
    # projected with the frame's camera, each point lands within a cell (1.5 cm) of the pixel it came from
    h, w = frame.colour.shape[:2]
    source = np.stack([beliefs.points.pixel % w, beliefs.points.pixel // w], axis=1)
    assert np.median(np.abs(beliefs.pixels - source).max(axis=1)) <= 2.0
    # the random model allows nothing: mark every other point allowed, and the overlay shows exactly those
    p_allowed = np.where(np.arange(len(beliefs.points)) % 2 == 0, 0.9, 0.1).astype(np.float32)
    marked = replace(beliefs, points=replace(beliefs.points, p_allowed=p_allowed))
    result = plan(frame, "bag", JointGoal((0.3, -0.3, 0.0, 0.6, 0.0, 0.9, 0.0)), model,
                  settings=PlanSettings(laco_threshold=0.6, rate=20.0))
    out = write_plan_recording(tmp_path / "plan.rrd", result, image=frame.colour, laco_prob=result.sample_prob,
                               beliefs=marked)
    (overlay,) = _rrd(out)["/scene/image/allowed_points"]
    shown = np.asarray(overlay["Points2D:positions"].to_pylist()[0])
    expected = marked.pixels[(p_allowed > POINT_ALLOWED) & np.isfinite(marked.pixels).all(axis=1)] + 0.5
    np.testing.assert_allclose(shown, expected, atol=1e-4)
    assert len(shown) == (len(p_allowed) + 1) // 2


def test_an_rgb_models_plan_eval_recording_says_it_has_no_points(random_rgb_laco_export, tmp_path):
    path, _ = random_rgb_laco_export
    problem = ProblemGenerator("reach_1lang", seed=0).problem(0)
    cfg = RunConfig(model=str(path), record=True)
    (row,) = solve_problem(problem, [("trajopt", "ground_truth")], cfg, {("trajopt", "ground_truth"): tmp_path})
    rrd = _rrd(row["recording"])
    assert not any(e.startswith("/world/beliefs") or e == "/scene/image/allowed_points" for e in rrd)
    (text,) = rrd["/prompt"]
    assert RGB_MODEL_NOTE in text["TextDocument:text"].to_pylist()[0][0]
