"""Depth, segmentation, the camera and the capture configuration through build_shards, validate
and the training index (shard schema 2), and the 16-bit PNG codec they are stored with.

The episodes here are written with a depth image computed independently in numpy (the
table plane seen through the frame's camera, with dropout), so the stored intrinsics and
``camera_to_base`` are checked by lifting the stored depth back onto that plane.
"""

from __future__ import annotations

import io
import json
import re
import shutil
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from PIL import Image

from lapp_data.episode import SEGMENTATION_ROBOT, Contacts, EpisodeWriter
from lapp_data.files import sha256_file
from lapp_data.image_codec import ImageCodecError, decode_depth_png, encode_depth_png
from lapp_data.scene import CameraSpec
from lapp_data.shard_schema import DEPTH_UNITS_M, SCHEMAS
from lapp_data.shards import CAMERA_POSE_SOURCE, NOMINAL_CAMERA_POSE
from lapp_data.validation import validate_dataset
from lapp_data.validation.image_channels import MIN_VALID_DEPTH_FRACTION
from lapp_model.inputs.shard_index import load_shard_index
from lapp_sim.scene_sampler import SamplerConfig, SceneSampler
from pipelines import build_shards, validate
from tests.support.shards import VOCAB

WIDTH, HEIGHT = 40, 30
N_STATES = 6
DROPOUT = 0.2


# ----------------------------------------------------------------------------- the codec


@pytest.mark.parametrize("shape", [(1, 1), (3, 5), (30, 40), (224, 224)])
def test_png_round_trip_is_exact_including_0_and_65535(shape):
    pixels = np.random.default_rng(shape[0]).integers(0, 65536, size=shape, dtype=np.uint16)
    pixels.flat[0], pixels.flat[-1] = 0, 65535
    data = encode_depth_png(pixels)
    back = decode_depth_png(data)
    assert back.dtype == np.uint16 and back.shape == shape and np.array_equal(back, pixels)
    with Image.open(io.BytesIO(data)) as image:  # an ordinary 16-bit greyscale PNG to any reader
        assert image.format == "PNG" and image.size == (shape[1], shape[0])
        assert np.array_equal(np.asarray(image).astype(np.uint16), pixels)


def _pil_png(array: np.ndarray) -> bytes:
    buffer = io.BytesIO()
    Image.fromarray(array).save(buffer, format="PNG")
    return buffer.getvalue()


@pytest.mark.parametrize("data, message", [
    (_pil_png(np.zeros((4, 4), np.uint8)), r"depth: a 8-bit greyscale PNG, expected 16-bit greyscale"),
    (_pil_png(np.zeros((4, 4, 3), np.uint8)), r"depth: a 8-bit RGB PNG, expected 16-bit greyscale"),
    (b"\xff\xd8\xff\xe0 a jpeg", r"depth: not a PNG"),
    (encode_depth_png(np.ones((4, 4), np.uint16))[:20], r"depth: truncated PNG header"),
    (encode_depth_png(np.ones((4, 4), np.uint16))[:45], r"depth: PNG does not decode"),
])
def test_a_png_that_is_not_16_bit_greyscale_is_a_clear_error(data, message):
    with pytest.raises(ImageCodecError, match=message):
        decode_depth_png(data, "depth")


@pytest.mark.parametrize("pixels", [np.zeros((4, 4), np.uint8), np.zeros((4, 4, 1), np.uint16),
                                    np.zeros((0, 4), np.uint16), [[1, 2]]])
def test_encoding_refuses_what_is_not_an_h_x_w_uint16_image(pixels):
    with pytest.raises(ImageCodecError, match="H x W uint16"):
        encode_depth_png(pixels)


# ----------------------------------------------------------------------------- RGB-D episodes


def _rotation_from_quaternion(q) -> np.ndarray:
    """(x, y, z, w) -> 3 x 3, the textbook formula (independent of ``Pose.matrix``)."""
    x, y, z, w = np.asarray(q, dtype=np.float64) / np.linalg.norm(q)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def _pose_matrix(camera: CameraSpec) -> np.ndarray:
    t = np.eye(4)
    t[:3, :3] = _rotation_from_quaternion(camera.pose.orientation)
    t[:3, 3] = camera.pose.position
    return t


def table_depth_mm(camera: CameraSpec, table_top: float, rng: np.random.Generator) -> np.ndarray:
    """The table plane z = ``table_top`` as the camera sees it (mm along the optical axis), with dropout."""
    rows, cols = np.mgrid[0:camera.height, 0:camera.width].astype(np.float64)
    rays = np.stack([(cols + 0.5 - camera.cx) / camera.fx, (rows + 0.5 - camera.cy) / camera.fy,
                     np.ones_like(rows)], axis=-1)  # optical frame, z = 1: the ray's length along the axis
    pose = _pose_matrix(camera)
    z_along_axis = (table_top - pose[2, 3]) / (rays @ pose[:3, :3].T)[..., 2]
    depth = np.rint(z_along_axis * 1000).astype(np.uint16)
    depth[rng.random(depth.shape) < DROPOUT] = 0
    return depth


def _segmentation(n_objects: int) -> np.ndarray:
    labels = np.zeros((HEIGHT, WIDTH), np.uint16)
    for k in range(n_objects):
        labels[2 + 5 * k:5 + 5 * k, 3:9] = k + 1
    labels[-4:, :] = SEGMENTATION_ROBOT
    return labels


def _colour_png() -> bytes:
    return _pil_png(np.full((HEIGHT, WIDTH, 3), 90, np.uint8))


def write_rgbd_episodes(out: Path, n: int, nominal: tuple[int, ...] = (), rgb_only: tuple[int, ...] = ()) -> dict:
    """``n`` episodes of two frames each (two camera poses); episodes in ``nominal`` carry
    ``camera_pose_source = nominal``, those in ``rgb_only`` have no depth, segmentation or
    capture joints. Returns what was written, per scene id."""
    out.mkdir(parents=True, exist_ok=True)
    sampler = SceneSampler(SamplerConfig(category_split="train", split_name="train"))
    written = {}
    for i in range(n):
        spec = sampler.sample(500 + i)
        table_top = spec.table.pose.position[2] + spec.table.size[2] / 2
        rng = np.random.default_rng(i)
        producer = {"version": "test", "stage": "test", "config_hash": "0"}
        if i in nominal:
            producer[CAMERA_POSE_SOURCE] = NOMINAL_CAMERA_POSE
        path = out / f"rgbd-{i:03d}.mcap"
        frames = []
        with EpisodeWriter(path, spec, producer) as writer:
            for f, eye in enumerate(((1.3, 0.1 * i, 1.2), (1.1, -0.4, 1.5))):
                camera = CameraSpec.look_at(eye, (0.4, 0.0, table_top), 50.0, WIDTH, HEIGHT)
                frame = {"camera": camera, "table_top": table_top}
                if i not in rgb_only:
                    frame |= {"depth": table_depth_mm(camera, table_top, rng), "segmentation": _segmentation(
                        len(spec.objects)), "capture_joints": rng.uniform(-1, 1, 7).astype(np.float32)}
                writer.write_image(_colour_png(), "png", camera=camera, depth_mm=frame.get("depth"),
                                   segmentation=frame.get("segmentation"), capture_joints=frame.get("capture_joints"))
                frames.append(frame)
            n_obj = len(spec.objects)
            for s in range(N_STATES):
                writer.write_state(rng.uniform(-1, 1, 7), Contacts((False,) * n_obj, (0.1,) * n_obj, False, 0.2))
        written[path.stem] = {"frames": frames, "episode": f"{out.name}/{path.name}", "n_objects": n_obj,
                              "nominal": i in nominal}
    return written


@pytest.fixture(scope="module")
def rgbd(tmp_path_factory):
    root = tmp_path_factory.mktemp("rgbd")
    written = write_rgbd_episodes(root / "sim_train", 6, nominal=(2,), rgb_only=(4,))
    out = root / "shards"
    assert build_shards.main(["--episodes", str(root / "sim_train"), "--out", str(out)]) == 0
    return {"root": root, "shards": out, "written": written}


def _images(shards: Path) -> dict[tuple[str, int], dict]:
    table = pa.concat_tables(pq.read_table(p) for p in sorted(shards.glob("images-*.parquet")))
    return {(row["scene_id"], row["image_id"]): row for row in table.to_pylist()}


def test_images_table_carries_depth_segmentation_camera_and_capture_joints(rgbd):
    rows = _images(rgbd["shards"])
    assert pq.read_schema(rgbd["shards"] / "images-00000.parquet").equals(SCHEMAS["images"], check_metadata=False)
    for scene_id, written in rgbd["written"].items():
        for f, frame in enumerate(written["frames"]):
            row, camera = rows[(scene_id, f)], frame["camera"]
            assert (row["width"], row["height"]) == (WIDTH, HEIGHT)
            assert row["intrinsics"] == [camera.fx, camera.fy, camera.cx, camera.cy]
            if written["nominal"]:
                assert row["camera_to_base"] is None
            else:
                np.testing.assert_allclose(np.reshape(row["camera_to_base"], (4, 4)), _pose_matrix(camera), atol=1e-12)
            if "depth" not in frame:
                assert row["depth"] is row["depth_units"] is row["segmentation"] is None
                assert row["capture_joints"] is row["capture_time_offset_ns"] is None
                continue
            assert np.array_equal(decode_depth_png(row["depth"]), frame["depth"])
            assert row["depth_units"] == np.float32(DEPTH_UNITS_M)
            assert np.array_equal(decode_depth_png(row["segmentation"]), frame["segmentation"])
            assert np.array_equal(np.float32(row["capture_joints"]), frame["capture_joints"])
            assert row["capture_time_offset_ns"] == 0


def test_stored_depth_lifted_with_the_stored_camera_lies_on_the_table(rgbd):
    rows = _images(rgbd["shards"])
    checked = 0
    for scene_id, written in rgbd["written"].items():
        for f, frame in enumerate(written["frames"]):
            row = rows[(scene_id, f)]
            if row["depth"] is None or row["camera_to_base"] is None:
                continue
            depth_m = decode_depth_png(row["depth"]) * np.float64(row["depth_units"])
            fx, fy, cx, cy = row["intrinsics"]
            r, c = np.nonzero(depth_m)
            z = depth_m[r, c]
            optical = np.stack([(c + 0.5 - cx) / fx * z, (r + 0.5 - cy) / fy * z, z, np.ones_like(z)])
            base = np.reshape(row["camera_to_base"], (4, 4)) @ optical
            # 1 mm depth quantisation along a ray at most ~60 degrees from the vertical: < 2 mm in height
            assert np.abs(base[2] - frame["table_top"]).max() < 2e-3
            checked += 1
    assert checked == 2 * 4


def test_manifest_counts_rgbd_images_and_names_episodes_without_a_camera_pose(rgbd):
    card = json.loads((rgbd["shards"] / "manifest.json").read_text())
    counts, scenes = card["counts"], pq.read_table(rgbd["shards"] / "scenes-00000.parquet").to_pydict()
    split_of = dict(zip(scenes["scene_id"], scenes["split"]))
    expected = {key: {} for key in ("images", "rgbd_images", "images_with_segmentation")}
    for scene_id, written in rgbd["written"].items():
        split = split_of[scene_id]
        for frame in written["frames"]:
            has_depth = "depth" in frame
            for key, counted in (("images", True), ("rgbd_images", has_depth and not written["nominal"]),
                                 ("images_with_segmentation", has_depth)):
                expected[key][split] = expected[key].get(split, 0) + counted
    for key, per_split in expected.items():
        assert counts[key] == per_split, key
    assert card["episodes_without_camera_pose"] == ["sim_train/rgbd-002.mcap"]


def test_validate_passes_and_reports_the_share_of_valid_depth_per_split(rgbd, tmp_path):
    report_path = tmp_path / "validation.json"
    assert validate.main([str(rgbd["shards"]), "--report", str(report_path)]) == 0
    report = json.loads(report_path.read_text())
    scenes = pq.read_table(rgbd["shards"] / "scenes-00000.parquet").to_pydict()
    split_of = dict(zip(scenes["scene_id"], scenes["split"]))
    fractions: dict[str, list[float]] = {}
    for scene_id, written in rgbd["written"].items():
        for frame in written["frames"]:
            if "depth" in frame:
                fractions.setdefault(split_of[scene_id], []).append(float(np.mean(frame["depth"] > 0)))
    for split, values in fractions.items():
        stats = report["depth_valid_fraction"][split]
        assert stats["images"] == len(values)
        assert stats["min"] == pytest.approx(min(values)) and stats["mean"] == pytest.approx(np.mean(values))
    assert report["episodes_without_camera_pose"] == ["sim_train/rgbd-002.mcap"]


def test_training_index_serves_each_images_geometry(rgbd):
    index = load_shard_index(rgbd["shards"])
    rows = _images(rgbd["shards"])
    n = len(index.image_bytes)
    assert n == len(rows) == 12
    assert index.image_intrinsics.shape == (n, 4) and index.image_camera_to_base.shape == (n, 4, 4)
    assert index.image_capture_joints.shape == (n, 7) and index.image_capture_joints.dtype == np.float32
    assert index.image_size.tolist() == [[WIDTH, HEIGHT]] * n
    image_ids = pa.concat_tables(pq.read_table(p, columns=["image_id"])
                                 for p in sorted(rgbd["shards"].glob("images-*.parquet"))).column("image_id")
    for i, (scene_id, image_id) in enumerate(zip(index.image_scene, image_ids.to_pylist())):
        written = rgbd["written"][scene_id]
        frame = written["frames"][image_id]
        assert index.image_depth[i] == rows[(scene_id, image_id)]["depth"]
        assert index.image_segmentation[i] == rows[(scene_id, image_id)]["segmentation"]
        camera = frame["camera"]
        assert index.image_intrinsics[i].tolist() == [camera.fx, camera.fy, camera.cx, camera.cy]
        if written["nominal"]:
            assert np.isnan(index.image_camera_to_base[i]).all()
        else:
            np.testing.assert_allclose(index.image_camera_to_base[i], _pose_matrix(camera), atol=1e-12)
        if "capture_joints" in frame:
            assert np.array_equal(index.image_capture_joints[i], frame["capture_joints"])
        else:
            assert np.isnan(index.image_capture_joints[i]).all() and index.image_depth[i] is None


def test_rgbd_shards_do_not_depend_on_the_worker_count(rgbd, tmp_path):
    out = tmp_path / "two_workers"
    assert build_shards.main(["--episodes", str(rgbd["root"] / "sim_train"), "--out", str(out),
                              "--workers", "2"]) == 0
    def shards(root: Path) -> list[tuple[str, str]]:
        return [(s["path"], s["sha256"]) for s in json.loads((root / "manifest.json").read_text())["shards"]]

    assert shards(out) == shards(rgbd["shards"])


# ----------------------------------------------------------------------------- bad input at build time


def test_bad_depth_or_segmentation_skips_that_episode_with_its_reason(rgbd, tmp_path, monkeypatch, caplog):
    """Episodes another writer made (the writer's own checks bypassed): a label naming no
    object and a depth image of another size than colour."""
    folder = tmp_path / "sim_train"
    shutil.copytree(rgbd["root"] / "sim_train", folder)
    monkeypatch.setattr(EpisodeWriter, "_check_segmentation", lambda self, labels, where: None)
    monkeypatch.setattr(EpisodeWriter, "_check_aligned", staticmethod(lambda pixels, shape, where: None))
    spec = SceneSampler(SamplerConfig(category_split="train", split_name="train")).sample(900)
    n_obj = len(spec.objects)
    camera = CameraSpec.look_at((1.3, 0.0, 1.2), (0.4, 0.0, 0.0), 50.0, WIDTH, HEIGHT)
    bad = {"bad-label": {"segmentation": np.full((HEIGHT, WIDTH), n_obj + 1, np.uint16)},
           "bad-size": {"depth_mm": np.full((HEIGHT // 2, WIDTH // 2), 1500, np.uint16)}}
    for name, aligned in bad.items():
        with EpisodeWriter(folder / f"{name}.mcap", spec, {"version": "t", "stage": "t", "config_hash": "0"}) as w:
            w.write_image(_colour_png(), "png", camera=camera, **aligned)
            w.write_state(np.zeros(7), Contacts((False,) * n_obj, (0.1,) * n_obj, False, 0.2))
    out = tmp_path / "shards"
    assert build_shards.main(["--episodes", str(folder), "--out", str(out)]) == 1
    card = json.loads((out / "manifest.json").read_text())
    reasons = {s["episode"]: s["reason"] for s in card["skipped_episodes"]}
    assert reasons == {
        "sim_train/bad-label.mcap": f"sim_train/bad-label.mcap: /camera/segmentation frame 0: value {n_obj + 1} "
                                    f"names no object (the scene has {n_obj}; 0 = background, 65535 = robot)",
        "sim_train/bad-size.mcap": f"sim_train/bad-size.mcap: /camera/depth frame 0: width x height: expected the "
                                   f"colour camera's {WIDTH} x {HEIGHT}, got {WIDTH // 2} x {HEIGHT // 2}"}
    assert sum(card["counts"]["scenes"].values()) == len(rgbd["written"])
    assert all("\n" not in r for r in reasons.values())
    assert validate.main([str(out)]) == 0


# ----------------------------------------------------------------------------- validate catches


def _rewrite_images(root: Path, edit) -> None:
    """``edit(rows)`` changes images-00000's rows (dicts) in place; the shard's checksum is updated."""
    path = root / "images-00000.parquet"
    rows = pq.read_table(path).to_pylist()
    edit(rows)
    pq.write_table(pa.Table.from_pylist(rows, schema=SCHEMAS["images"]), path)
    card = json.loads((root / "manifest.json").read_text())
    for entry in card["shards"]:
        if entry["path"] == path.name:
            entry["sha256"] = sha256_file(path)
    (root / "manifest.json").write_text(json.dumps(card))


def _first_rgbd(rows: list[dict]) -> dict:
    return next(r for r in rows if r["depth"] is not None and r["camera_to_base"] is not None)


def _set(key, value):
    return lambda rows: _first_rgbd(rows).update({key: value})


def _sparse_depth(rows):
    row = _first_rgbd(rows)
    depth = np.zeros((HEIGHT, WIDTH), np.uint16)
    depth.reshape(-1)[:int(0.05 * depth.size)] = 1500  # a reading on 5 % of the pixels
    row["depth"] = encode_depth_png(depth)


def _not_rigid(rows):
    row = _first_rgbd(rows)
    matrix = np.reshape(row["camera_to_base"], (4, 4)).copy()
    matrix[:3, :3] *= 1.01
    row["camera_to_base"] = matrix.reshape(-1).tolist()


def _mirrored(rows):
    row = _first_rgbd(rows)
    matrix = np.reshape(row["camera_to_base"], (4, 4)).copy()
    matrix[:3, 0] *= -1
    row["camera_to_base"] = matrix.reshape(-1).tolist()


def _edit_card(edit):
    def tamper(root: Path) -> None:
        card = json.loads((root / "manifest.json").read_text())
        edit(card)
        (root / "manifest.json").write_text(json.dumps(card))
    return tamper


def _bump_rgbd(card):
    split = next(s for s, n in card["counts"]["rgbd_images"].items() if n)
    card["counts"]["rgbd_images"][split] += 1


TAMPERS = {
    "8-bit depth": (lambda root: _rewrite_images(root, _set("depth", _pil_png(np.ones((HEIGHT, WIDTH), np.uint8)))),
                    r"row \d+: scene \S+ image \d: depth: a 8-bit greyscale PNG, expected 16-bit greyscale"),
    "depth of another size": (lambda root: _rewrite_images(root, _set("depth", encode_depth_png(
        np.full((HEIGHT, WIDTH + 1), 900, np.uint16)))), r"depth: 41 x 30 pixels, the colour image is 40 x 30"),
    "segmentation of another size": (lambda root: _rewrite_images(root, _set("segmentation", encode_depth_png(
        np.zeros((HEIGHT - 1, WIDTH), np.uint16)))), r"segmentation: 40 x 29 pixels, the colour image is 40 x 30"),
    "depth in cm": (lambda root: _rewrite_images(root, _set("depth_units", 0.01)), r"depth_units 0\.01.*, expected 0\.001"),
    "units without depth": (lambda root: _rewrite_images(root, _set("depth", None)),
                            r"depth is null but depth_units is present"),
    "sparse depth": (lambda root: _rewrite_images(root, _sparse_depth),
                     (rf"scene \S+ image \d: depth: 5\.0 % of pixels have a reading, below the floor of "
                      rf"{100 * MIN_VALID_DEPTH_FRACTION:.0f} %")),
    "label naming no object": (lambda root: _rewrite_images(root, _set("segmentation", encode_depth_png(
        np.full((HEIGHT, WIDTH), 40, np.uint16)))), r"segmentation: value 40 names no object \(the scene has \d"),
    "negative focal length": (lambda root: _rewrite_images(root, _set("intrinsics", [-50.0, 50.0, 20.0, 15.0])),
                              r"intrinsics \[-50\.0, 50\.0, 20\.0, 15\.0\]: .* fx, fy positive"),
    "scaled rotation": (lambda root: _rewrite_images(root, _not_rigid), r"camera_to_base is not a rigid transform"),
    "mirrored rotation": (lambda root: _rewrite_images(root, _mirrored),
                          r"camera_to_base is not a rigid transform \(.*det -1"),
    "capture joints not finite": (lambda root: _rewrite_images(root, _set("capture_joints", [float("nan")] * 7)),
                                  r"capture_joints not finite"),
    "capture joints without offset": (lambda root: _rewrite_images(root, _set("capture_time_offset_ns", None)),
                                      r"capture_joints is present but capture_time_offset_ns is null"),
    "one image of a scene without pose": (lambda root: _rewrite_images(root, _set("camera_to_base", None)),
                                          r"camera_to_base is null, but not for the scene's other images"),
    "rgbd count": (_edit_card(_bump_rgbd), r"manifest\.json: counts\.rgbd_images\.\w+: \d+, the shards give \d+"),
    "episode list": (_edit_card(lambda card: card.update(episodes_without_camera_pose=[])),
                     r"episodes_without_camera_pose: omits 'sim_train/rgbd-002\.mcap', whose images have no"),
}


@pytest.mark.parametrize("name", list(TAMPERS))
def test_validate_catches_bad_depth_segmentation_and_camera(name, rgbd, tmp_path):
    tamper, message = TAMPERS[name]
    root = tmp_path / "shards"
    shutil.copytree(rgbd["shards"], root)
    tamper(root)
    report = validate_dataset(root, VOCAB)
    assert not report.ok and any(re.search(message, e) for e in report.errors), report.errors


def test_a_schema_1_dataset_is_refused_with_how_to_rebuild_it(rgbd, tmp_path):
    """A card as schema 1 wrote it (no image counts, no episode list): the version is the error, not a field."""
    from lapp_data.dataset import DatasetError, LappDataset

    root = tmp_path / "shards"
    shutil.copytree(rgbd["shards"], root)
    card = json.loads((root / "manifest.json").read_text())
    for key in ("images", "rgbd_images", "images_with_segmentation"):
        del card["counts"][key]
    del card["episodes_without_camera_pose"]
    card["schema_version"] = 1
    (root / "manifest.json").write_text(json.dumps(card))
    with pytest.raises(DatasetError, match=r"manifest.json: manifest\.schema_version: the dataset was built by schema "
                                           r"1, .* rebuild it with python -m pipelines\.build_shards$"):
        LappDataset.open(root)
    report = validate_dataset(root, VOCAB)
    assert report.errors == ["manifest.json: schema_version: the dataset was built by schema 1, this code reads "
                             "schema 2; rebuild it with python -m pipelines.build_shards"]
