"""planning with an RGB-D LACO: the frame it is conditioned on (rendered or from a dataset), and its rows."""

from __future__ import annotations

import io
import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from lapp_data.scene import ObjectSpec, Pose
from lapp_model.core.frame import RgbdFrame
from lapp_model.rgbd.scene_points import ScenePointsError
from lapp_sim.depth_noise import DepthNoiseConfig
from planning.collision import CollisionFunction, LacoCollision, camera_in_base, scene_frame
from planning.problems import ProblemGenerator
from planning.run_config import RunConfig
from planning.runner import run_matrix
from planning.scenes import ProblemScenes
from planning.solve import solve_problem
from tests.support.scenes import make_scene
from tests.support.paths import DEFAULT_RIG


@pytest.fixture(scope="module")
def tiny_rgbd_laco(tmp_path_factory):
    """An RGB-D LACO with random weights and a small scratch text encoder, exported and loaded back."""
    from lapp_model.backbones import TextEncoderSpec
    from lapp_model.export import export_model, load
    from lapp_model.rgbd.model import RgbdLacoConfig, RgbdLacoModel
    from lapp_model.rgbd.network import RgbdNetworkConfig

    cfg = RgbdLacoConfig(text_encoder=TextEncoderSpec(kind="sentence_transformers", granularity="phrases"),
                         network=RgbdNetworkConfig(d_point=16, neighbours=4, point_layers=1, n_heads=2,
                                                   head_hidden=(16,)))
    out = tmp_path_factory.mktemp("rgbd_tiny")
    export_model(RgbdLacoModel(cfg), out)
    return out, load(out)


@pytest.fixture
def tiny_rgb_laco(random_rgb_laco_export):
    """The session's random-weight RGB LACO (``tests/planning/conftest.py``), loaded."""
    return random_rgb_laco_export[1]


@pytest.fixture(scope="module")
def problem():
    return ProblemGenerator("reach_1lang", seed=0).problem(0)


def _shifted_base_scene():
    """Two objects, the robot's base 10 cm / 5 cm off the world origin: base and world frames differ."""
    objects = (ObjectSpec(category="mug", instance=3, colour="red", rgb=(0.8, 0.1, 0.1), pose=Pose((0.55, 0.2, 0.0))),
               ObjectSpec(category="can", instance=5, colour="blue", rgb=(0.1, 0.1, 0.8), pose=Pose((0.5, -0.2, 0.0))))
    spec = make_scene(objects)
    return replace(spec, robot=replace(spec.robot, base_pose=Pose((0.1, 0.05, 0.0))))


def test_rendered_frame_holds_depth_pose_in_the_base_frame_and_the_home_joints(tiny_rgbd_laco):
    from lapp_sim.render import render_spec

    _, model = tiny_rgbd_laco
    spec = _shifted_base_scene()
    frame = scene_frame(spec, depth_noise=DepthNoiseConfig.none())
    exact = render_spec(spec).depth
    hit = exact < spec.camera.far
    assert frame.depth_mm.dtype == np.uint16 and frame.depth_mm.shape == frame.colour.shape[:2]
    np.testing.assert_allclose(frame.depth_mm[hit], exact[hit] * 1000.0, atol=1.0)
    assert (frame.depth_mm[~hit] == 0).all(), "nothing hit is no reading"
    np.testing.assert_array_equal(frame.capture_joints, spec.robot.home)
    np.testing.assert_allclose(frame.camera.pose.position,
                               np.asarray(spec.camera.pose.position) - (0.1, 0.05, 0.0), atol=1e-9)
    assert camera_in_base(spec) == frame.camera
    points = model.frame_points(frame)
    xyz = points.xyz[points.valid]
    for obj in spec.objects:  # obstacle points stand on each object, in the base frame
        centre = np.asarray(obj.pose.position[:2]) - (0.1, 0.05)
        assert np.linalg.norm(xyz[:, :2] - centre, axis=1).min() < 0.03, obj.category
    noisy = scene_frame(spec, depth_noise=DepthNoiseConfig())
    np.testing.assert_array_equal(noisy.depth_mm, scene_frame(spec, depth_noise=DepthNoiseConfig()).depth_mm)
    assert (noisy.depth_mm != frame.depth_mm).any(), "the D435 preset adds noise, drawn from the scene seed"
    assert scene_frame(spec).depth_mm is None, "an RGB model's frame is the colour image alone"


def test_laco_collision_conditions_each_kind_on_what_it_reads(tiny_rgbd_laco, tiny_rgb_laco, problem):
    _, rgbd = tiny_rgbd_laco
    frame = scene_frame(problem.scene, depth_noise=DepthNoiseConfig())
    laco = LacoCollision.from_model(rgbd, frame, problem.prompt)
    assert isinstance(laco, CollisionFunction)
    q = np.linspace(problem.start, problem.goal, 5)
    prob, grad = laco.prob_and_grad(q)
    assert prob.shape == (5,) and grad.shape == (5, 7) and np.isfinite(grad).all()
    np.testing.assert_allclose(laco.prob(q), prob, atol=1e-6)
    with pytest.raises(ScenePointsError, match="RgbdFrame .* A colour image alone has no depth"):
        LacoCollision.from_model(rgbd, frame.colour, problem.prompt)
    with pytest.raises(ScenePointsError, match="depth"):
        LacoCollision.from_model(rgbd, replace(frame, depth_mm=None), problem.prompt)
    # an RGB model reads the frame's colour image, exactly as it reads the bare image
    np.testing.assert_allclose(LacoCollision.from_model(tiny_rgb_laco, frame, problem.prompt).prob(q),
                               LacoCollision.from_model(tiny_rgb_laco, frame.colour, problem.prompt).prob(q))


@pytest.mark.slow
def test_planning_with_an_rgbd_model_renders_the_frame_for_a_sampled_scene(tiny_rgbd_laco, problem, tmp_path):
    path, _ = tiny_rgbd_laco
    cfg = RunConfig(model=str(path), record=False)
    row, = solve_problem(problem, [("trajopt", "laco")], cfg, {("trajopt", "laco"): tmp_path})
    assert row["status"] != "error", row["reason"]
    assert row["condition_time"] > 0 and np.isfinite(row["laco_prob_max"]) and row["n_waypoints"] > 0
    assert isinstance(row["violation"], bool) and isinstance(row["through_target"], bool)


# -- a dataset's frame --------------------------------------------------------------------------


def _png16(pixels: np.ndarray) -> bytes:
    """A 16-bit greyscale PNG written by PIL, not by the reader's codec."""
    from PIL import Image

    buffer = io.BytesIO()
    Image.fromarray(pixels.astype(np.uint16)).save(buffer, format="PNG")
    return buffer.getvalue()


def _rgbd_dataset(folder: Path, scenes: list[tuple[str, object]], with_depth: set[str]) -> dict[str, RgbdFrame]:
    """Test-split scenes whose ``images`` rows carry shard schema 2's frame columns (depth, units,
    intrinsics, camera_to_base, capture joints); the scenes not in ``with_depth`` have null depth."""
    import pyarrow as pa
    import pyarrow.parquet as pq
    from PIL import Image

    from lapp_data.shard_schema import SCHEMAS
    from tests.support.shards import write_dataset

    frames = {sid: scene_frame(spec, depth_noise=DepthNoiseConfig()) for sid, spec in scenes}
    colour = {}
    for sid, frame in frames.items():
        buffer = io.BytesIO()
        Image.fromarray(frame.colour).save(buffer, format="PNG")
        colour[sid] = buffer.getvalue()
    write_dataset(folder, [(sid, "test", spec) for sid, spec in scenes], images=colour)
    frame_fields = [pa.field("depth", pa.binary()), pa.field("depth_units", pa.float32()),
                    pa.field("segmentation", pa.binary()), pa.field("intrinsics", pa.list_(pa.float64(), 4)),
                    pa.field("camera_to_base", pa.list_(pa.float64(), 16)),
                    pa.field("capture_joints", pa.list_(pa.float32(), 7))]
    schema = SCHEMAS["images"]
    schema = pa.schema([*schema, *(f for f in frame_fields if f.name not in schema.names)])
    rows = []
    for sid, frame in frames.items():
        cam = frame.camera
        depth = sid in with_depth
        rows.append({"scene_id": sid, "image_id": 0, "format": "png", "width": cam.width, "height": cam.height,
                     "data": colour[sid], "depth": _png16(frame.depth_mm) if depth else None,
                     "depth_units": 0.001 if depth else None, "intrinsics": [cam.fx, cam.fy, cam.cx, cam.cy],
                     "camera_to_base": cam.pose.matrix().reshape(-1).tolist(),
                     "capture_joints": frame.capture_joints.tolist()})
    pq.write_table(pa.Table.from_pylist(rows, schema=schema), folder / "images-00000.parquet")
    return frames


@pytest.mark.slow
def test_planning_with_an_rgbd_model_reads_the_datasets_frame(tiny_rgbd_laco, tmp_path):
    pytest.importorskip("lapp_data.image_codec", reason="the shards' depth codec (shard schema 2) is not here yet")
    path, _ = tiny_rgbd_laco
    scenes = [ProblemScenes().get(seed) for seed in (11, 12)]
    bare, rgbd = (sid for sid, _ in scenes)
    written = _rgbd_dataset(tmp_path / "shards", scenes, with_depth={rgbd})
    source = ProblemScenes(scenes, shard_dir=tmp_path / "shards")
    frame = source.frame(rgbd, depth=True)
    np.testing.assert_array_equal(frame.colour, written[rgbd].colour)
    np.testing.assert_array_equal(frame.depth_mm, written[rgbd].depth_mm)
    np.testing.assert_allclose(frame.camera.pose.matrix(), written[rgbd].camera.pose.matrix(), atol=1e-9)
    assert (frame.camera.fx, frame.camera.cx) == (written[rgbd].camera.fx, written[rgbd].camera.cx)
    np.testing.assert_allclose(frame.capture_joints, written[rgbd].capture_joints, atol=1e-6)
    assert source.frame(bare, depth=True).depth_mm is None
    assert source.frame(rgbd).depth_mm is None, "an RGB model's frame: the colour image alone"

    cfg = RunConfig(model=str(path), record=False, scenes=str(tmp_path / "shards"), problems=3)
    rows = run_matrix(["reach_nolang"], [("trajopt", "laco")], cfg, tmp_path / "out")
    assert sorted(r["scene_id"] for r in rows) == [bare, rgbd, rgbd], "seed 0's problems use both scenes"
    for row in rows:
        if row["scene_id"] == rgbd:
            assert row["status"] != "error" and row["condition_time"] > 0, row["reason"]
        else:  # the row says why: the frame has no depth
            assert row["status"] == "error" and row["reason"].startswith("ScenePointsError: ") \
                and "depth" in row["reason"], row["reason"]
    summary = json.loads((tmp_path / "out" / "reach_nolang-trajopt-laco" / "summary.json").read_text())
    assert summary["plans"] == 2 and summary["problems"] == 3


@pytest.mark.slow
def test_planning_on_proxy_real_recordings_is_judged_by_their_true_scenes(tiny_rgbd_laco, tmp_path):
    """``--scenes SHARDS --truth DIR``: problems on the held-out recordings, posed in and judged by the
    true scene (make_proxy_real's NAME.truth.json), LACO conditioned on the recording's frame."""
    from lapp_data.scene import SceneSpec
    from lapp_data.specs import SpecError
    from pipelines import build_shards, ingest_real, make_proxy_real
    from planning.runner import PlanningInputError
    from planning.solve import scene_source

    proxy, shards = tmp_path / "proxy", tmp_path / "shards"
    rig = DEFAULT_RIG
    assert make_proxy_real.main(["--rig", str(rig), "--scenes", "2", "--test-scenes", "1",
                                 "--frames-per-scene", "1", "--states-per-scene", "4", "--out", str(proxy)]) == 0
    assert ingest_real.main(["--input", str(proxy), "--out", str(tmp_path / "episodes")]) == 0
    assert build_shards.main(["--episodes", str(tmp_path / "episodes"), "--out", str(shards)]) == 0
    path, _ = tiny_rgbd_laco
    cfg = RunConfig(model=str(path), record=False, scenes=str(shards), truth=str(proxy), problems=2)
    true = SceneSpec.from_json((proxy / "proxy_00000.truth.json").read_text())
    assert scene_source(cfg).scenes == [("real_proxy_00000", true)]
    frame = scene_source(cfg).frame("real_proxy_00000", depth=True)
    assert frame.depth_mm is not None and frame.capture_joints is not None
    rows = run_matrix(["reach_nolang"], [("trajopt", "ground_truth"), ("trajopt", "laco")], cfg, tmp_path / "out")
    assert {r["scene_id"] for r in rows} == {"real_proxy_00000"} and len(rows) == 4
    assert all(r["render_split"] == "twin" for r in rows)
    assert all(r["status"] != "error" for r in rows), [r["reason"] for r in rows]
    assert all(r["condition_time"] > 0 for r in rows if r["collision"] == "laco")

    (tmp_path / "no_truth").mkdir()
    with pytest.raises(PlanningInputError, match="no proxy_00000.truth.json for recording real_proxy_00000"):
        run_matrix(["reach_nolang"], [("trajopt", "ground_truth")], replace(cfg, truth=str(tmp_path / "no_truth")),
                   tmp_path / "out2")
    with pytest.raises(SpecError, match="truth: needs scenes"):
        RunConfig(truth=str(proxy))


# -- the measured table plane --------------------------------------------------------------------


def test_support_plane_adds_one_row_the_arm_keeps_above_the_measured_plane(tiny_rgbd_laco, problem):
    """``WithSupportPlane``: LACO's probability unchanged, one more row ``margin - clearance`` whose
    gradient is the clearance's (checked against the clearance at a joint step), ``collides`` also
    below the margin; the plane is the one the RGB-D front end measured, in the world frame."""
    from lapp_sim.fast_collision import ArmCollisionModel
    from planning.support_plane import SupportPlaneConfig, WithSupportPlane

    _, rgbd = tiny_rgbd_laco
    spec = _shifted_base_scene()
    frame = scene_frame(spec, depth_noise=DepthNoiseConfig())
    laco = LacoCollision.from_model(rgbd, frame, "mug")
    base = spec.robot.base_pose.matrix()
    plane = WithSupportPlane.for_laco(laco, base, SupportPlaneConfig(margin=0.02))
    measured = float(laco.predictor.ctx.table_height.reshape(-1)[0])
    table_top = float(spec.table.pose.position[2])  # the world's table top; base z is 0 here
    assert abs(plane.plane_z - table_top) < 0.01 and plane.plane_z == pytest.approx(base[2, 3] + measured)
    assert plane.n_constraints == laco.n_constraints + 1 and plane.name == "laco"

    q = np.linspace(spec.robot.home, np.array([0.0, 1.2, 0.0, 1.6, 0.0, 0.6, 0.0]), 9)  # reaching down
    np.testing.assert_allclose(plane.prob(q), laco.prob(q))
    cv, inner = plane.constraints(q), laco.constraints(q)
    np.testing.assert_allclose(cv.value[:, :1], inner.value, atol=1e-6)
    clearance = ArmCollisionModel(base_pose=base, table_top_z=plane.plane_z).table_clearance(q)
    np.testing.assert_allclose(cv.value[:, 1], 0.02 - clearance, atol=1e-12)
    assert (clearance < 0.02).any() and (clearance > 0.02).any(), "the path crosses the margin"
    step = np.zeros(7)
    step[1] = 1e-3
    moved = ArmCollisionModel(base_pose=base, table_top_z=plane.plane_z).table_clearance(q + step)
    np.testing.assert_allclose(-cv.grad[:, 1, 1] * 1e-3, moved - clearance, atol=2e-6)
    np.testing.assert_array_equal(plane.collides(q), laco.collides(q) | (clearance < 0.02))
    with pytest.raises(ValueError, match="level"):
        tilted = base.copy()
        tilted[:3, :3] = [[1, 0, 0], [0, 0, -1], [0, 1, 0]]
        WithSupportPlane.for_laco(laco, tilted)


def test_planning_keeps_the_support_plane_for_rgbd_models_only(tiny_rgbd_laco, tiny_rgb_laco, problem):
    from planning.run import add_common_arguments, config_from_args
    from planning.solve import with_support_plane
    from planning.support_plane import WithSupportPlane

    _, rgbd = tiny_rgbd_laco
    frame = scene_frame(problem.scene, depth_noise=DepthNoiseConfig())
    laco = LacoCollision.from_model(rgbd, frame, problem.prompt)
    wrapped = with_support_plane(laco, problem.scene, RunConfig())
    assert isinstance(wrapped, WithSupportPlane) and wrapped.config.margin == RunConfig().support_plane_margin
    assert with_support_plane(laco, problem.scene, RunConfig(support_plane_margin=None)) is laco
    rgb = LacoCollision.from_model(tiny_rgb_laco, frame, problem.prompt)
    assert with_support_plane(rgb, problem.scene, RunConfig()) is rgb, "an RGB model measures no plane"

    import argparse

    def parsed(*flags):
        parser = argparse.ArgumentParser()
        add_common_arguments(parser)
        return config_from_args(parser.parse_args(["--out", "x", *flags]))
    assert parsed().support_plane_margin == RunConfig().support_plane_margin
    assert parsed("--support-plane-margin", "none").support_plane_margin is None
    assert parsed("--support-plane-margin", "0.02").support_plane_margin == 0.02
    with pytest.raises(Exception, match="support_plane_margin"):
        parsed("--support-plane-margin", "-0.01")
