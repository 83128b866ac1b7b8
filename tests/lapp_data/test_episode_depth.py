"""Episode schema 2: aligned depth, segmentation and the capture configuration per frame, exact
round trip, one clear error per bad input, version-1 episodes still read, Foxglove-readable."""

from __future__ import annotations

import json

import numpy as np
import pytest

import lapp_data.episode.writer as episode_writer
from lapp_data.episode import EPISODE_SCHEMA_VERSION, EpisodeError, EpisodeWriter, read_episode
from lapp_data.episode.schema import SEGMENTATION_ROBOT
from lapp_data.scene import CameraSpec
from tests.support.episodes import (
    PRODUCER,
    hand_made_scene as _scene,
    png as _png,
    rewrite_mcap as _rewrite,
    write_episode as _write,
)

W, H = 64, 48  # the test scene camera's size
Q = np.array([0.1, -0.25, 0.3, 0.6, -0.05, 0.8, 1e-9])


def _depth(rng) -> np.ndarray:
    depth = rng.integers(0, 65536, (H, W), dtype=np.uint16)
    depth[0, :5] = (0, 1, 65535, 256, 1)  # no reading, and the byte order made visible
    return depth


def _segmentation(rng, n_objects: int) -> np.ndarray:
    labels = rng.integers(0, n_objects + 2, (H, W)).astype(np.uint16)
    labels[labels == n_objects + 1] = SEGMENTATION_ROBOT
    return labels


def _write_rgbd(path, scene=None, offset_ns: int = 0):
    """Three frames: RGB-D with mask and capture joints, RGB only, depth and capture joints only."""
    scene = scene or _scene()
    rng = np.random.default_rng(1)
    depth0, seg0, depth2 = _depth(rng), _segmentation(rng, len(scene.objects)), _depth(rng)
    with EpisodeWriter(path, scene, PRODUCER) as writer:
        assert writer.write_image(_png(), "png", depth_mm=depth0, segmentation=seg0, capture_joints=Q) == 0
        writer.write_image(_png(), "png")
        writer.write_image(_png(), "png", depth_mm=depth2, capture_joints=Q[::-1].copy(),
                           capture_time_offset_ns=offset_ns)
    return depth0, seg0, depth2


def test_round_trip_is_bit_exact(tmp_path):
    path = tmp_path / "e.mcap"
    depth0, seg0, depth2 = _write_rgbd(path, offset_ns=-3_500_000)
    ep = read_episode(path)
    assert ep.producer["episode_schema_version"] == str(EPISODE_SCHEMA_VERSION) == "2"
    first, plain, last = ep.images

    assert first.depth_mm.dtype == np.uint16 and first.depth_mm.shape == (H, W)
    np.testing.assert_array_equal(first.depth_mm, depth0)
    np.testing.assert_array_equal(first.segmentation, seg0)
    np.testing.assert_array_equal(first.capture_joints, Q.astype(np.float32))
    assert first.capture_joints.dtype == np.float32 and first.capture_time_offset_ns == 0
    np.testing.assert_array_equal(last.depth_mm, depth2)
    np.testing.assert_array_equal(last.capture_joints, Q[::-1].astype(np.float32))
    assert last.segmentation is None and last.capture_time_offset_ns == -3_500_000
    assert (plain.depth_mm, plain.segmentation, plain.capture_joints, plain.capture_time_offset_ns) == \
        (None, None, None, None)
    for array in (first.depth_mm, first.segmentation, first.capture_joints):
        assert not array.flags.writeable  # frames are values: nobody edits a shared episode in place


def test_big_endian_input_is_stored_little_endian(tmp_path):
    path = tmp_path / "e.mcap"
    depth = np.arange(H * W, dtype=">u2").reshape(H, W)
    with EpisodeWriter(path, _scene(), PRODUCER) as writer:
        writer.write_image(_png(), "png", depth_mm=depth)
    np.testing.assert_array_equal(read_episode(path).images[0].depth_mm, depth)


def test_version_1_episode_reads_without_depth(tmp_path, monkeypatch):
    # this code with the version set to 1 writes, for an RGB-only episode, what the version-1 code
    # wrote byte for byte (the new channels are registered on first use only)
    monkeypatch.setattr(episode_writer, "EPISODE_SCHEMA_VERSION", 1)
    path = tmp_path / "v1.mcap"
    _write(path)
    ep = read_episode(path)
    assert ep.producer["episode_schema_version"] == "1" and len(ep.images) == 2
    for image in ep.images:
        assert (image.depth_mm, image.segmentation, image.capture_joints, image.capture_time_offset_ns) == \
            (None, None, None, None)


def test_rgb_only_episode_declares_no_depth_channels(tmp_path):
    from mcap.reader import make_reader

    path = tmp_path / "e.mcap"
    _write(path)
    with open(path, "rb") as f:
        topics = {c.topic for c in make_reader(f).get_summary().channels.values()}
    assert topics == {"/camera/color", "/camera/calibration", "/tf", "/robot/joint_states", "/labels/contacts"}


_GOOD = {"depth_mm": np.zeros((H, W), np.uint16), "segmentation": np.zeros((H, W), np.uint16),
         "capture_joints": Q}


@pytest.mark.parametrize("field, value, match", [
    ("depth_mm", np.zeros((H, W), np.float32),
     r"/camera/depth frame 1: depth_mm: expected a uint16 numpy array, got float32"),
    ("depth_mm", np.zeros((H, W), np.int16),
     r"/camera/depth frame 1: depth_mm: expected a uint16 numpy array, got int16"),
    ("depth_mm", [[0] * W] * H, r"/camera/depth frame 1: depth_mm: expected a uint16 numpy array, got list"),
    ("depth_mm", np.zeros((H, W - 1), np.uint16),
     r"/camera/depth frame 1: depth_mm: expected 48 x 64 \(the colour image's height x width\), got shape \(48, 63\)"),
    ("depth_mm", np.zeros((H, W, 1), np.uint16), r"/camera/depth frame 1: depth_mm: expected 48 x 64 .*\(48, 64, 1\)"),
    ("segmentation", np.zeros((H, W), np.uint8),
     r"/camera/segmentation frame 1: segmentation: expected a uint16 numpy array, got uint8"),
    ("segmentation", np.zeros((W, H), np.uint16),
     r"/camera/segmentation frame 1: segmentation: expected 48 x 64 .*got shape \(64, 48\)"),
    ("segmentation", np.full((H, W), 4, np.uint16),
     (r"/camera/segmentation frame 1: segmentation: value 4 at pixel \(row 0, column 0\) names no object "
      r"\(the scene has 3; 0 = background, 65535 = robot\)")),
    ("segmentation", np.full((H, W), 65534, np.uint16),
     r"/camera/segmentation frame 1: segmentation: value 65534 at pixel"),
    ("capture_joints", np.r_[Q[:6], np.nan],
     r"/camera/capture_joint_state frame 1: capture_joints: expected 7 finite joint values, got \[.*nan\]"),
    ("capture_joints", np.r_[Q[:6], np.inf], r"/camera/capture_joint_state frame 1: capture_joints: .*inf\]"),
    ("capture_joints", Q[:6], r"/camera/capture_joint_state frame 1: capture_joints: expected 7 .*shape \(6,\)"),
    ("capture_joints", "home", r"/camera/capture_joint_state frame 1: capture_joints: could not convert"),
    ("capture_time_offset_ns", 0.5,
     r"/camera/capture_joint_state frame 1: capture_time_offset_ns: expected an integer \(ns\), got 0.5"),
])
def test_each_bad_input_is_one_clear_error_and_writes_nothing(tmp_path, field, value, match):
    path = tmp_path / "scene_00003.mcap"
    with EpisodeWriter(path, _scene(), PRODUCER) as writer:
        writer.write_image(_png(), "png", **_GOOD)
        with pytest.raises(EpisodeError, match=r"scene_00003\.mcap: " + match):
            writer.write_image(_png(), "png", **{**_GOOD, field: value})
        writer.write_image(_png((1, 2, 3)), "png")  # the refused call left nothing behind
    images = read_episode(path).images
    assert len(images) == 2 and images[1].depth_mm is None and images[1].capture_joints is None


def test_aligned_images_need_the_camera_of_the_colour_image(tmp_path):
    small = CameraSpec.look_at((1.5, 0.0, 1.5), (0.22, 0.0, 0.0), 42.0, 32, 24)
    with EpisodeWriter(tmp_path / "e.mcap", _scene(), PRODUCER) as writer:
        writer.write_image(_png(), "png", camera=small)  # RGB only: the camera is not compared
        with pytest.raises(EpisodeError, match=r"e\.mcap: /camera/color frame 1: camera: the image is 64 x 48, "
                                               r"the camera 32 x 24"):
            writer.write_image(_png(), "png", camera=small, depth_mm=_GOOD["depth_mm"])


def test_segmentation_may_name_every_object_and_the_robot(tmp_path):
    labels = np.zeros((H, W), np.uint16)
    labels[0, :5] = (1, 2, 3, SEGMENTATION_ROBOT, 0)
    with EpisodeWriter(tmp_path / "e.mcap", _scene(3), PRODUCER) as writer:
        writer.write_image(_png(), "png", segmentation=labels)
    np.testing.assert_array_equal(read_episode(tmp_path / "e.mcap").images[0].segmentation, labels)


def test_standard_mcap_reader_decodes_depth_as_foxglove_raw_image(tmp_path):
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory

    path = tmp_path / "e.mcap"
    depth0, seg0, depth2 = _write_rgbd(path)
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        schemas = {c.topic: (summary.schemas[c.schema_id].name, c.message_encoding)
                   for c in summary.channels.values()}
        assert schemas["/camera/depth"] == schemas["/camera/segmentation"] == ("foxglove.RawImage", "protobuf")
        assert schemas["/camera/capture_joint_state"] == ("lapp.CaptureJointState", "json")

        decoded = {(channel.topic, message.sequence): image for _, channel, message, image
                   in reader.iter_decoded_messages(topics=["/camera/depth", "/camera/segmentation"])}
        assert sorted(decoded) == [("/camera/depth", 0), ("/camera/depth", 2), ("/camera/segmentation", 0)]
        for (topic, frame), want in zip(sorted(decoded), (depth0, depth2, seg0)):
            image = decoded[topic, frame]
            assert type(image).__name__ == "RawImage"
            assert (image.encoding, image.width, image.height, image.step) == ("16UC1", W, H, 2 * W)
            assert image.frame_id == "camera_color_optical_frame"  # the colour image's optical frame
            assert image.timestamp.ToNanoseconds() == frame * 1_000_000_000  # the colour frame's time
            np.testing.assert_array_equal(np.frombuffer(image.data, "<u2").reshape(H, W), want)

        (_, _, message), _ = reader.iter_messages(topics=["/camera/capture_joint_state"])
        body = json.loads(message.data)
        assert message.sequence == 0 and body == {"name": [f"joint{i}" for i in range(1, 8)],
                                                  "position": Q.tolist(), "time_offset_ns": 0}


# --- strict reading of the new channels: rewrite a valid file with one defect --------------------


def _edit_raw(topic, frame, **fields):
    from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
    from mcap.records import Message

    def message(t, msg):
        if t != topic or msg.sequence != frame:
            return [msg]
        image = RawImage.FromString(msg.data)
        for name, value in fields.items():
            setattr(image, name, value(image) if callable(value) else value)
        return [Message(channel_id=msg.channel_id, sequence=msg.sequence, log_time=msg.log_time,
                        publish_time=msg.publish_time, data=image.SerializeToString())]
    return message


def _edit_capture(edit):
    from mcap.records import Message

    def message(t, msg):
        if t != "/camera/capture_joint_state":
            return [msg]
        return [Message(channel_id=msg.channel_id, sequence=msg.sequence, log_time=msg.log_time,
                        publish_time=msg.publish_time, data=json.dumps(edit(json.loads(msg.data))).encode())]
    return message


def _renumber(topic, frame, to):
    from mcap.records import Message

    def message(t, msg):
        if t != topic or msg.sequence != frame:
            return [msg]
        return [Message(channel_id=msg.channel_id, sequence=to, log_time=msg.log_time,
                        publish_time=msg.publish_time, data=msg.data)]
    return message


@pytest.mark.parametrize("edit, match", [
    (_edit_raw("/camera/depth", 2, encoding="32FC1"),
     r"/camera/depth frame 2: encoding: expected '16UC1', got '32FC1'"),
    (_edit_raw("/camera/depth", 0, width=W - 1, step=2 * (W - 1)),
     r"/camera/depth frame 0: width x height: expected the colour camera's 64 x 48, got 63 x 48"),
    (_edit_raw("/camera/depth", 0, step=W), r"/camera/depth frame 0: step: expected 128 bytes \(2 x width\), got 64"),
    (_edit_raw("/camera/depth", 0, data=lambda m: m.data[:-2]), r"/camera/depth frame 0: data: expected 6144 bytes"),
    (_edit_raw("/camera/depth", 0, frame_id="camera_depth_optical_frame"),
     r"/camera/depth frame 0: frame_id: expected 'camera_color_optical_frame'"),
    (_edit_raw("/camera/segmentation", 0, data=lambda m: b"\x07\x00" + m.data[2:]),
     r"/camera/segmentation frame 0: value 7 names no object \(the scene has 3"),
    (_renumber("/camera/depth", 2, 5), r"/camera/depth frame 5: no matching image message"),
    (_renumber("/camera/depth", 2, 0), r"/camera/depth frame 0: duplicate frame index"),
    (_edit_capture(lambda b: {**b, "position": b["position"][:6] + [None]}),
     r"/camera/capture_joint_state frame 0: position: joints must be finite numbers"),
    (_edit_capture(lambda b: {**b, "time_offset_ns": 1.5}),
     r"/camera/capture_joint_state frame 0: time_offset_ns: expected an integer, got 1.5"),
    (_edit_capture(lambda b: {k: v for k, v in b.items() if k != "name"}),
     r"/camera/capture_joint_state frame 0: name: expected \['joint1'"),
])
def test_strict_reading_of_aligned_channels(tmp_path, edit, match):
    src, dst = tmp_path / "src.mcap", tmp_path / "scene_00012.mcap"
    _write_rgbd(src)
    _rewrite(src, src.with_suffix(".copy.mcap"))
    read_episode(src.with_suffix(".copy.mcap"))  # the rewrite itself is faithful
    _rewrite(src, dst, message=edit)
    with pytest.raises(EpisodeError, match=r"scene_00012\.mcap: " + match):
        read_episode(dst)
