"""The proxy-real renderer (``lapp_sim.proxy_render``): OpenGL through pybullet's EGL plugin, headless,
and one proxy-real capture (``lapp_sim.proxy_real``).

Its depth must be metric and aligned with its colour and with ``CameraSpec`` (the table's pixels
back-project onto the rig's table; its object masks are TinyRenderer's), and its appearance must
not be TinyRenderer's."""

from __future__ import annotations

import io
import math
from dataclasses import replace

import numpy as np
import pytest
import yaml
from PIL import Image

from lapp_data.cli import UserInputError
from lapp_data.point_map import point_map
from lapp_data.scene import DEFAULT_LIGHTING
from lapp_sim.depth_noise import DepthNoiseConfig
from lapp_sim.episodes import stored_depth
from lapp_sim.proxy_real import ProxyRealConfig, capture_scene, scene_labels
from lapp_sim.proxy_render import EglWorld, ProxyRenderConfig, proxy_lighting, render_proxy
from lapp_sim.render import render
from lapp_sim.rig import CameraPerturbationConfig, load_rig, perturb_pose
from lapp_sim.scene_sampler import SamplerConfig, SceneSampler
from lapp_sim.world import World
from tests.support.paths import DEFAULT_RIG, ROOT


@pytest.fixture(scope="module")
def rig_scene():
    rig = load_rig(DEFAULT_RIG)
    sampler = SceneSampler(SamplerConfig(min_objects=3, max_objects=5, split_name="twin", source="twin",
                                         category_split="real_twin"), rig=rig)
    spec = sampler.sample(3)
    camera = replace(spec.camera, pose=perturb_pose(spec.camera.pose, np.random.default_rng(7),
                                                    CameraPerturbationConfig(0.006, 1.5)))
    with World(spec) as world:
        tiny = render(world, camera)
    with EglWorld(spec) as world:
        proxy = render_proxy(world, camera)
        table_body = world.table
        relit = render_proxy(world, camera, proxy_lighting(np.random.default_rng(1), ProxyRenderConfig()))
    return rig, spec, camera, tiny, proxy, relit, table_body


def test_proxy_depth_is_metric_on_the_rig_table(rig_scene):
    """Back-projected through the (perturbed) camera, the table's pixels lie at the rig's table height."""
    rig, _, camera, _, proxy, _, table_body = rig_scene
    depth_mm = stored_depth(proxy.depth, camera.far, DepthNoiseConfig.none(), np.random.default_rng(0))
    points, valid = point_map(depth_mm, camera)
    table = rig.table
    inside = (valid & (proxy.segmentation == table_body)
              & (np.abs(points[..., 0] - table.centre[0]) < table.size[0] / 2 - 0.03)
              & (np.abs(points[..., 1] - table.centre[1]) < table.size[1] / 2 - 0.03))
    assert inside.sum() > 0.2 * inside.size
    error = np.abs(points[inside][:, 2] - table.height)
    assert np.median(error) < 0.001 and np.percentile(error, 99) < 0.003


def test_proxy_pixels_are_where_tinyrenderer_puts_them_but_look_different(rig_scene):
    """Same geometry (masks agree, depth agrees off the edges), another appearance model."""
    _, _, _, tiny, proxy, _, _ = rig_scene
    assert proxy.rgb.shape == tiny.rgb.shape == (240, 320, 3) and proxy.depth.dtype == np.float32
    assert proxy.object_ids == tiny.object_ids and all(n > 0 for n in proxy.object_pixel_counts())
    assert np.mean(proxy.segmentation == tiny.segmentation) > 0.995
    # shifting the proxy's mask by one pixel makes it agree less: the alignment is to the pixel
    for shift in ((0, 1), (1, 0)):
        assert np.mean(np.roll(proxy.segmentation, shift, (0, 1)) == tiny.segmentation) < 0.995
    same = proxy.segmentation == tiny.segmentation
    assert np.median(np.abs(proxy.depth - tiny.depth)[same]) < 0.001
    assert np.abs(proxy.rgb.astype(float) - tiny.rgb.astype(float)).mean() > 10.0


def test_the_proxy_light_changes_shading_from_outside_the_training_range(rig_scene):
    _, _, _, _, proxy, relit, _ = rig_scene
    assert np.mean(proxy.segmentation == relit.segmentation) > 0.999
    assert np.abs(proxy.rgb.astype(float) - relit.rgb.astype(float)).mean() > 2.0
    config = ProxyRenderConfig()
    rng = np.random.default_rng(0)
    for _ in range(50):
        light = proxy_lighting(rng, config)
        assert math.isclose(float(np.linalg.norm(light.direction)), 1.0, rel_tol=1e-9)
        elevation = math.degrees(math.asin(light.direction[2]))
        assert config.light_elevation_deg[0] - 1e-9 <= elevation <= config.light_elevation_deg[1] + 1e-9 < 35.0
        assert light.ambient == DEFAULT_LIGHTING.ambient


def test_render_proxy_refuses_a_world_without_the_plugin_and_a_bad_config(rig_scene):
    _, spec, *_ = rig_scene
    with World(spec) as world, pytest.raises(TypeError, match="needs an EglWorld"):
        render_proxy(world)
    with pytest.raises(UserInputError, match=r"light_elevation_deg: need 0 < low <= high <= 90, got \[40.0, 20.0\]"):
        ProxyRenderConfig(light_elevation_deg=(40.0, 20.0))


def _table_bias(depth_mm, camera, segmentation, table) -> float:
    """The 90th percentile over 16 x 16-pixel blocks of the table's pixels of the block's mean height
    error (m): the blocks average the D435 noise away, so what remains is the camera's pose error."""
    points, valid = point_map(depth_mm, camera)
    inside = (valid & (segmentation == 0)
              & (np.abs(points[..., 0] - table.centre[0]) < table.size[0] / 2 - 0.05)
              & (np.abs(points[..., 1] - table.centre[1]) < table.size[1] / 2 - 0.05))
    error = np.where(inside, points[..., 2] - table.height, 0.0)
    rows, cols = (s // 16 for s in error.shape)
    count = inside[:rows * 16, :cols * 16].reshape(rows, 16, cols, 16).sum(axis=(1, 3))
    total = error[:rows * 16, :cols * 16].reshape(rows, 16, cols, 16).sum(axis=(1, 3))
    full = count >= 128
    assert full.sum() > 50
    return float(np.percentile(np.abs(total[full] / count[full]), 90))


def test_a_proxy_capture_is_seen_from_the_true_camera_and_labelled_with_the_calibration(rig_scene):
    """The depth lies on the table through the true camera (D435 noise only), and misses it through
    the calibration the recording will carry; colour is the sensor's, not the clean rendering's."""
    from lapp_sim.sensor_artefacts import SensorArtefactConfig, StereoDepthConfig

    rig, spec, *_ = rig_scene
    # the training data's depth model only: the real camera's scale error would bias the table on purpose
    config = ProxyRealConfig(frames_per_scene=3, artefacts=SensorArtefactConfig(stereo=StereoDepthConfig.off()))
    frames = capture_scene(spec, rig, config)
    assert len(frames) == 3
    calibrated = rig.camera.camera_spec()
    true_errors, calibrated_errors = [], []
    for frame in frames:
        assert frame.calibrated_camera == calibrated and frame.true_camera.pose != calibrated.pose
        assert frame.colour.shape == (240, 320, 3) and frame.depth_mm.dtype == np.uint16
        assert 0 < np.mean(frame.depth_mm == 0) < 0.4  # holes (and the sky past 3 m), but mostly readings
        assert set(np.unique(frame.segmentation)) >= {0, 1, 2, 3}
        true_errors.append(_table_bias(frame.depth_mm, frame.true_camera, frame.segmentation, rig.table))
        calibrated_errors.append(_table_bias(frame.depth_mm, calibrated, frame.segmentation, rig.table))
    assert max(true_errors) < 0.001 and min(calibrated_errors) > 0.002
    assert len({f.artefacts.jpeg_quality for f in frames} | {round(f.artefacts.exposure_gain, 9) for f in frames}) > 3
    again = capture_scene(spec, rig, config)
    assert [f.artefacts for f in again] == [f.artefacts for f in frames]
    assert all(np.abs(a.colour.astype(float) - b.colour.astype(float)).mean() < 0.5 for a, b in zip(frames, again))


def test_proxy_labels_are_a_valid_label_file_of_the_ground_truth(rig_scene, tmp_path):
    """The label file parses with the real-data loader, says the calibration (not the true pose),
    and its contacts are the simulator's for the joint states labelled."""
    import yaml

    from lapp_data.real_labels import load_labels
    from lapp_sim.joint_states import ConfigurationSamplerConfig, sample_configurations

    rig, spec, *_ = rig_scene
    joints = sample_configurations(spec, np.random.default_rng(0), ConfigurationSamplerConfig(n_states=8)).q
    calibrated = rig.camera.camera_spec()
    label_path = tmp_path / "scene.labels.yaml"
    data = scene_labels(spec, calibrated, joints, {"topic": "/xarm/joint_states"})
    label_path.write_text(yaml.safe_dump(data, sort_keys=False))
    labels = load_labels(label_path)
    assert [(o.category, o.colour) for o in labels.objects] == [(o.category, o.colour) for o in spec.objects]
    assert all(o.pose is None for o in labels.objects) and labels.joint_states.topic == "/xarm/joint_states"
    assert np.allclose(labels.camera_pose.position, calibrated.pose.position)
    assert np.allclose(labels.camera_pose.orientation, calibrated.pose.orientation)
    with World(spec) as world:
        truth = world.query(joints)
    assert np.array_equal(np.array(labels.contacts), truth.object_collision) and truth.object_collision.any()
    assert np.array_equal(np.array(labels.table_contacts), truth.table_collision)


def test_a_proxy_recording_goes_through_ingest_real_like_a_viewer_bag(rig_scene, tmp_path):
    """Bag (with the arm's joint states) + label file -> ``pipelines.ingest_real`` -> one real episode
    holding the sensor's colour and depth, seen by the calibrated camera, each frame captured at home,
    labelled with the ground truth."""
    import yaml

    from lapp_data.episode import read_episode
    from lapp_sim.joint_states import ConfigurationSamplerConfig, sample_configurations
    from lapp_sim.proxy_bag import JOINTS_TOPIC, write_viewer_bag
    from pipelines import ingest_real

    rig, spec, *_ = rig_scene
    frames = capture_scene(spec, rig, ProxyRealConfig(frames_per_scene=2))
    recordings = tmp_path / "recordings"
    recordings.mkdir()
    sampled = sample_configurations(spec, np.random.default_rng(0), ConfigurationSamplerConfig(n_states=6)).q
    joints = np.vstack([spec.robot.home, sampled])
    write_viewer_bag(recordings / "proxy_000.bag", frames, rig.camera.render_intrinsics(), joints)
    labels = scene_labels(spec, rig.camera.camera_spec(), joints, {"topic": JOINTS_TOPIC})
    (recordings / "proxy_000.labels.yaml").write_text(yaml.safe_dump(labels, sort_keys=False))
    assert ingest_real.main(["--input", str(recordings), "--out", str(tmp_path / "episodes")]) == 0
    episode = read_episode(tmp_path / "episodes" / "real_proxy_000.mcap")
    assert episode.scene.source == "real" and episode.producer["depth"] == "viewer_aligned"
    assert [o.category for o in episode.scene.objects] == [o.category for o in spec.objects]
    assert len(episode.images) == 2 and np.allclose(episode.joints, joints, atol=1e-6)
    assert np.array_equal(episode.object_collision, np.array(labels["contacts"]))
    calibrated = rig.camera.camera_spec()
    for image, frame in zip(episode.images, frames):
        assert np.allclose(image.camera.pose.matrix(), calibrated.pose.matrix(), atol=1e-6)
        assert np.allclose(image.capture_joints, spec.robot.home, atol=1e-6)
        assert (image.camera.fx, image.camera.cx) == pytest.approx((calibrated.fx, calibrated.cx))
        assert image.format == "png"  # ingest stores raw rgb8 losslessly
        assert np.array_equal(np.asarray(Image.open(io.BytesIO(image.data)).convert("RGB")), frame.colour)
        stored = np.asarray(image.depth_mm)
        both = (stored > 0) & (frame.depth_mm > 0)
        assert both.mean() > 0.5 and np.median(np.abs(stored[both].astype(int) - frame.depth_mm[both])) <= 1


@pytest.mark.slow
def test_make_proxy_real_writes_recordings_that_ingest_real_reads(tmp_path, capsys):
    import json

    from lapp_data.episode import read_episode
    from lapp_data.scene import SceneSpec
    from pipelines import ingest_real, make_proxy_real

    out = tmp_path / "proxy"
    assert make_proxy_real.main(["--rig", str(DEFAULT_RIG), "--scenes", "2", "--frames-per-scene", "2",
                                 "--states-per-scene", "4", "--test-scenes", "1", "--out", str(out)]) == 0
    assert sorted(p.name for p in out.iterdir()) == sorted(
        [f"proxy_0000{i}{suffix}" for i in range(2) for suffix in (".bag", ".labels.yaml", ".truth.json")]
        + ["make_proxy_real.json", "make_proxy_real.run.json"])
    truth = SceneSpec.from_json((out / "proxy_00000.truth.json").read_text())
    assert truth.source == "twin" and all(o.pose is not None for o in truth.objects)
    assert [yaml.safe_load((out / f"proxy_0000{i}.labels.yaml").read_text()).get("split") for i in range(2)] == \
        ["test", "train"]
    summary = json.loads((out / "make_proxy_real.json").read_text())
    assert summary["what"].startswith("A PROXY for real recordings, not real data")
    assert ingest_real.main(["--input", str(out), "--out", str(tmp_path / "episodes")]) == 0
    episodes = [read_episode(p) for p in sorted((tmp_path / "episodes").glob("*.mcap"))]
    assert len(episodes) == 2 and all(len(e.images) == 2 and e.num_states == 5 for e in episodes)
    assert all(i.depth_mm is not None and i.capture_joints is not None for e in episodes for i in e.images)
    assert episodes[0].scene.categories != episodes[1].scene.categories or \
        episodes[0].scene.objects[0].colour != episodes[1].scene.objects[0].colour
    assert [e.scene.dataset_split for e in episodes] == ["real_test", "real_train"]
    assert [o.category for o in truth.objects] == list(episodes[0].scene.categories)
    with pytest.raises(SystemExit) as exit_info:
        make_proxy_real.main(["--rig", str(DEFAULT_RIG), "--scenes", "2", "--val-scenes", "2", "--test-scenes", "1",
                              "--out", str(tmp_path / "c")])
    assert exit_info.value.code == 2 and "exceed --scenes 2" in capsys.readouterr().err
    bad = tmp_path / "bad.yaml"
    bad.write_text(DEFAULT_RIG.read_text().replace("spam", "teapot"))
    assert make_proxy_real.main(["--rig", str(bad), "--scenes", "1", "--out", str(tmp_path / "b")]) == 1
    assert f"error: {bad}: objects[0]: unknown category 'teapot'" in capsys.readouterr().err


@pytest.mark.slow
def test_a_process_that_rendered_proxy_frames_can_still_import_torch_dynamo(tmp_path):
    """Mesa's LLVM (the EGL plugin) before triton's crashed ``import torch._dynamo``; in a fresh process,
    as a user's script would: render first, then import what lapp_model imports."""
    import subprocess
    import sys

    script = ("from lapp_sim.proxy_render import EglWorld, render_proxy\n"
              "from lapp_sim.rig import load_rig\n"
              "from lapp_sim.episodes import EpisodeConfig\n"
              f"rig = load_rig({str(DEFAULT_RIG)!r})\n"
              "spec = EpisodeConfig(split='twin', rig=rig).scene_sampler().sample(0)\n"
              "with EglWorld(spec) as world:\n"
              "    render_proxy(world)\n"
              "import torch._dynamo\n"
              "print('ok')\n")
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120,
                          cwd=ROOT)
    assert done.returncode == 0 and done.stdout.strip().endswith("ok"), done.stderr[-2000:]
