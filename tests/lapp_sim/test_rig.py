"""The rig file (``lapp_sim.rig``) and ``sim_render --split twin --rig``: loading, bad input, and
what a rig's twin episodes contain (the rig's table, objects and calibrated camera, perturbed)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from lapp_data.cli import UserInputError
from lapp_data.dataset import LappDataset
from lapp_data.episode import read_episode
from lapp_data.point_map import point_map, project_to_camera
from lapp_data.scene import CameraSpec, Pose
from lapp_sim.catalog import categories_in_split
from lapp_sim.rig import RigError, load_rig
from lapp_sim.scene_sampler import SamplerConfig, SceneSampler
from pipelines import build_shards, sim_render, validate
from tests.support.paths import DEFAULT_RIG


def _default_data() -> dict:
    return yaml.safe_load(DEFAULT_RIG.read_text())


def _write(tmp_path: Path, data: dict, name: str = "rig.yaml") -> Path:
    path = tmp_path / name
    path.write_text(yaml.safe_dump(data))
    return path


def test_the_default_rig_loads_as_a_d435_of_the_twin_objects():
    rig = load_rig(DEFAULT_RIG)
    assert sorted(rig.objects) == sorted(c.name for c in categories_in_split("real_twin"))
    intr = rig.camera.intrinsics
    assert (intr.width, intr.height) == (640, 480) and 600 < intr.fx < 630 and 600 < intr.fy < 630
    # the rendered camera is the calibrated one scaled: a point lands at the same place in the image
    full = CameraSpec(width=640, height=480, fx=intr.fx, fy=intr.fy, cx=intr.cx + 0.5, cy=intr.cy + 0.5,
                      pose=rig.camera.pose.pose())
    rendered = rig.camera.camera_spec()
    assert (rendered.width, rendered.height) == tuple(rig.camera.render_size)
    points = np.array([[0.4, 0.0, rig.table.height], [0.3, -0.4, 0.2], [0.6, 0.5, 0.05]])
    scale = rendered.width / full.width
    np.testing.assert_allclose(project_to_camera(points, rendered).pixels,
                               (project_to_camera(points, full).pixels + 0.5) * scale - 0.5, atol=1e-9)


def _set(data: dict, dotted: str, value) -> dict:
    node = data
    *parents, last = dotted.split(".")
    for key in parents:
        node = node[key]
    node[last] = value
    return data


def _base_to_camera(data: dict) -> dict:
    """The calibration written the wrong way round: base-to-camera instead of camera-to-base."""
    pose = data["camera"]["pose"]
    inverse = np.linalg.inv(Pose(tuple(pose["translation"]), tuple(pose["rotation"])).matrix())
    wrong = Pose.from_matrix(inverse)
    return _set(data, "camera.pose", {"translation": list(wrong.position), "rotation": list(wrong.orientation)})


BAD_RIGS = {
    "not a rotation": (lambda d: _set(d, "camera.pose.rotation", [1.0, 1.0, 0.5, 0.7]),
                       "camera.pose.rotation: not a unit quaternion (norm 1.655)"),
    "zero quaternion": (lambda d: _set(d, "camera.pose.rotation", [0, 0, 0, 0]),
                        "camera.pose.rotation: not a unit quaternion (norm 0)"),
    "non-finite quaternion": (lambda d: _set(d, "camera.pose.rotation", [float("nan"), 0, 0, 1]),
                              "camera.pose.rotation[0]: must be finite"),
    "non-finite translation": (lambda d: _set(d, "camera.pose.translation", [1.5, float("inf"), 1.0]),
                               "camera.pose.translation[1]: must be finite"),
    "base-to-camera pose": (_base_to_camera, "camera.pose: the table's centre [0.4, 0.0, -0.012] is"),
    "unknown object": (lambda d: _set(d, "objects", ["spam", "teapot"]), "objects[1]: unknown category 'teapot'"),
    "no objects": (lambda d: _set(d, "objects", []), "objects: expected at least one catalog category"),
    "principal point outside": (lambda d: _set(d, "camera.intrinsics.cx", 700.0),
                                "camera.intrinsics: principal point (700, 238.6) lies outside the 640 x 480 image"),
    "render size of another shape": (lambda d: _set(d, "camera.render_size", [320, 200]),
                                     "camera.render_size: 320 x 200 does not match the intrinsics' 640 x 480"),
    "zero focal length": (lambda d: _set(d, "camera.intrinsics.fx", 0.0),
                          "camera.intrinsics.fx: focal length must be positive"),
    "negative table size": (lambda d: _set(d, "table.size", [-1.2, 1.6, 0.04]),
                            "table.size: every extent must be positive (m), got [-1.2, 1.6, 0.04]"),
    "misspelled field": (lambda d: _set(d, "table", {**d["table"], "hieght": 0.0}),
                         "table: unknown field(s) hieght for RigTable"),
}


@pytest.mark.parametrize("case", sorted(BAD_RIGS))
def test_a_bad_rig_file_is_one_line_naming_the_file_and_the_field(tmp_path, case):
    mutate, expected = BAD_RIGS[case]
    path = _write(tmp_path, mutate(_default_data()))
    with pytest.raises(RigError) as caught:
        load_rig(path)
    message = str(caught.value)
    assert isinstance(caught.value, UserInputError) and "\n" not in message
    assert message.startswith(f"{path}: {expected}"), message


def test_sim_render_reports_a_bad_rig_and_a_rig_outside_the_twin_split(tmp_path, capsys):
    bad = _write(tmp_path, _set(_default_data(), "camera.pose.rotation", [1.0, 1.0, 0.5, 0.7]))
    assert sim_render.main(["--split", "twin", "--rig", str(bad), "--scenes", "1", "--out", str(tmp_path / "a")]) == 1
    assert f"error: {bad}: camera.pose.rotation: not a unit quaternion" in capsys.readouterr().err
    assert sim_render.main(["--split", "train", "--rig", str(DEFAULT_RIG), "--scenes", "1",
                            "--out", str(tmp_path / "b")]) == 1
    assert "a rig renders the twin split only" in capsys.readouterr().err
    assert not list((tmp_path / "b").glob("*.mcap"))


def test_a_rig_table_bounds_where_objects_stand(tmp_path):
    """A rig whose table covers only part of the placement sector, holding two objects: every
    footprint lies on the table, and a rig with fewer objects than min_objects shows them all."""
    data = _set(_set(_default_data(), "table.size", [0.5, 0.7, 0.04]), "table.centre", [0.45, 0.0])
    rig = load_rig(_write(tmp_path, _set(data, "objects", ["pringles", "spam"])))
    sampler = SceneSampler(SamplerConfig(min_objects=3, max_objects=5, split_name="twin", source="twin",
                                         category_split="real_twin"), rig=rig)
    from lapp_sim.world import object_geometry

    for seed in range(4):
        spec = sampler.sample(seed)
        assert sorted(spec.categories) == ["pringles", "spam"]
        assert spec.table.size == (0.5, 0.7, 0.04) and spec.table.pose.position == (0.45, 0.0, rig.table.height)
        for obj in spec.objects:
            x, y, z = obj.pose.position
            radius = object_geometry(obj).footprint_radius()
            assert abs(x - 0.45) + radius <= 0.25 + 1e-9 and abs(y) + radius <= 0.35 + 1e-9
            assert z == rig.table.height


def test_a_rigless_config_records_and_hashes_as_before_rigs_existed():
    """Without a rig, the rig's fields are not in the record: the config hash of every earlier
    dataset, and so its episodes' producer records, stay what they were."""
    from dataclasses import fields

    from lapp_sim.episodes import EpisodeConfig

    rigless = EpisodeConfig(split="twin").record()
    assert set(rigless) == {f.name for f in fields(EpisodeConfig)} - {"rig", "camera_perturbation"}
    with_rig = EpisodeConfig(split="twin", rig=load_rig(DEFAULT_RIG)).record()
    assert with_rig["rig"]["camera"]["render_size"] == [320, 240] and "camera_perturbation" in with_rig
    assert {k: v for k, v in with_rig.items() if k not in ("rig", "camera_perturbation")} == rigless


def _rotation_angle_deg(r: np.ndarray) -> float:
    return math.degrees(math.acos(float(np.clip((np.trace(r) - 1.0) / 2.0, -1.0, 1.0))))


@pytest.fixture(scope="module")
def twin_run(tmp_path_factory):
    """2 scenes x 3 frames of the default rig, exact depth, a perturbation set by --config."""
    root = tmp_path_factory.mktemp("twin_rig")
    config = root / "episode.yaml"
    config.write_text(yaml.safe_dump({"camera_perturbation": {"max_translation": 0.006, "max_rotation_deg": 1.5}}))
    out = root / "episodes"
    assert sim_render.main(["--split", "twin", "--rig", str(DEFAULT_RIG), "--config", str(config), "--scenes", "2",
                            "--frames-per-scene", "3", "--states-per-scene", "6", "--depth-noise", "none",
                            "--out", str(out)]) == 0
    return out, [read_episode(p) for p in sorted(out.glob("*.mcap"))]


def test_twin_frames_are_the_rig_camera_perturbed_within_bounds(twin_run):
    _, episodes = twin_run
    rig = load_rig(DEFAULT_RIG)
    calibrated = rig.camera.camera_spec()
    nominal = np.array(Pose(tuple(rig.camera.pose.translation), tuple(rig.camera.pose.rotation)).matrix())
    moves, turns = [], []
    assert len(episodes) == 2
    for episode in episodes:
        assert episode.scene.source == "twin" and episode.scene.render_split == "twin"
        assert episode.producer["rig"] == DEFAULT_RIG.name
        assert len(set(episode.scene.categories)) == len(episode.scene.categories)
        assert set(episode.scene.categories) <= set(rig.objects)
        assert len(episode.images) == 3
        for image in episode.images:
            camera = image.camera
            assert (camera.width, camera.height, camera.fx, camera.fy, camera.cx, camera.cy) == \
                (calibrated.width, calibrated.height, calibrated.fx, calibrated.fy, calibrated.cx, calibrated.cy)
            # the pose difference in the camera's own frame, from the quaternion by hand
            x, y, z, w = camera.pose.orientation
            r = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                          [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                          [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
            delta_r = nominal[:3, :3].T @ r
            moves.append(float(np.linalg.norm(np.asarray(camera.pose.position) - nominal[:3, 3])))
            turns.append(_rotation_angle_deg(delta_r))
            assert image.depth_mm is not None and image.segmentation is not None
            assert image.capture_joints is not None and np.allclose(image.capture_joints, episode.scene.robot.home)
        first = episode.images[0].camera.pose  # frame 0's camera is the scene's
        assert np.allclose(first.position, episode.scene.camera.pose.position, atol=1e-9)
        assert np.allclose(first.orientation, episode.scene.camera.pose.orientation, atol=1e-9)
    assert max(moves) <= 0.006 + 1e-9 and max(turns) <= 1.5 + 1e-6
    assert min(moves) > 0 and min(turns) > 0 and len({round(m, 9) for m in moves}) == len(moves)


def test_twin_depth_lies_on_the_rig_table(twin_run):
    """Back-projected through each frame's own (perturbed) camera, the table's pixels lie at the rig's
    table height to the millimetre; the calibrated camera in their place would miss by millimetres to centimetres."""
    _, episodes = twin_run
    table = load_rig(DEFAULT_RIG).table
    for episode in episodes:
        for image in episode.images:
            points, valid = point_map(np.asarray(image.depth_mm), image.camera)
            inside = (valid & (image.segmentation == 0)
                      & (np.abs(points[..., 0] - table.centre[0]) < table.size[0] / 2 - 0.03)
                      & (np.abs(points[..., 1] - table.centre[1]) < table.size[1] / 2 - 0.03))
            assert inside.sum() > 0.2 * inside.size
            error = np.abs(points[inside][:, 2] - table.height)
            # exact depth: millimetre rounding only (the calibrated camera instead misses by 5-30 mm at p99)
            assert np.median(error) < 0.001 and np.percentile(error, 99) < 0.002


def test_build_shards_and_validate_accept_twin_rig_episodes(twin_run, tmp_path):
    out, episodes = twin_run
    shards = tmp_path / "shards"
    assert build_shards.main(["--episodes", str(out), "--out", str(shards)]) == 0
    assert validate.main([str(shards)]) == 0
    images = LappDataset.open(shards).images(columns=["width", "height", "camera_to_base"]).to_pydict()
    assert len(images["width"]) == 6 and set(images["width"]) == {320} and set(images["height"]) == {240}
    stored = sorted(tuple(np.round(m, 9)) for m in images["camera_to_base"])
    expected = sorted(tuple(np.round(image.camera.pose.matrix().reshape(-1), 9))
                      for episode in episodes for image in episode.images)
    assert stored == expected
