"""Episode MCAP files: exact round trip, Foxglove-readable channels, atomic writes, strict reads."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

from lapp_data.episode import (
    EPISODE_SCHEMA_VERSION,
    Contacts,
    ContactTable,
    EpisodeError,
    EpisodeWriter,
    is_complete_episode,
    read_episode,
)
from lapp_data.episode.schema import image_time_ns, state_time_ns
from lapp_data.scene import SceneSpec
from lapp_data.specs import SpecError
from tests.support.episodes import (
    HOME,
    PRODUCER,
    hand_made_scene as _scene,
    png as _png,
    rewrite_mcap as _rewrite,
    write_episode as _write,
)


def test_round_trip(tmp_path):
    path = tmp_path / "episodes" / "scene_00000.mcap"
    scene, cam2, states, producer = _write(path)
    ep = read_episode(path)

    assert ep.scene == scene
    assert ep.producer == producer
    assert producer == {"package": "lapp", **PRODUCER, "episode_schema_version": str(EPISODE_SCHEMA_VERSION)}
    assert [im.data for im in ep.images] == [_png(), _png((10, 200, 10))]
    assert [im.format for im in ep.images] == ["png", "png"]
    assert [im.timestamp_ns for im in ep.images] == [image_time_ns(0), image_time_ns(1)]
    assert ep.images[0].camera == scene.camera
    assert ep.images[1].camera == cam2  # jittered pose and intrinsics survive via /tf + calibration

    n = len(scene.objects)
    assert ep.joints.dtype == np.float32 and ep.joints.shape == (5, 7)
    np.testing.assert_array_equal(ep.joints, np.array([q for q, _ in states], dtype=np.float32))
    np.testing.assert_array_equal(ep.object_collision, [c.object_collision for _, c in states])
    assert ep.object_collision.shape == (5, n) and ep.object_collision.dtype == bool
    np.testing.assert_array_equal(ep.table_collision, [c.table_collision for _, c in states])
    for s, (_, c) in enumerate(states):
        if c.object_distance is None:
            assert np.isnan(ep.object_distance[s]).all() and np.isnan(ep.table_distance[s])
        else:
            np.testing.assert_array_equal(ep.object_distance[s], np.float32(c.object_distance))
            assert ep.table_distance[s] == np.float32(c.table_distance)
    np.testing.assert_array_equal(ep.state_timestamps_ns, [state_time_ns(s) for s in range(5)])


def test_zero_states_and_zero_objects(tmp_path):
    path = tmp_path / "e.mcap"
    _write(path, scene=_scene(0), n_states=0)
    ep = read_episode(path)
    assert ep.joints.shape == (0, 7) and ep.object_collision.shape == (0, 0) and ep.table_distance.shape == (0,)


def test_plain_mcap_reader_sees_foxglove_channels(tmp_path):
    from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory

    path = tmp_path / "e.mcap"
    scene, cam2, _, _ = _write(path)
    with EpisodeWriter(tmp_path / "with_entities.mcap", scene, PRODUCER) as writer:
        writer.write_image(_png(), "png")
        writer.write_scene_entities([("table", _Box(), (0.6, 0.5, 0.4, 1.0))])

    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        schemas = {c.topic: summary.schemas[c.schema_id].name for c in summary.channels.values()}
        assert schemas["/camera/color"] == "foxglove.CompressedImage"
        assert schemas["/camera/calibration"] == "foxglove.CameraCalibration"
        assert schemas["/tf"] == "foxglove.FrameTransform"
        encodings = {c.topic: c.message_encoding for c in summary.channels.values()}
        assert encodings["/robot/joint_states"] == encodings["/labels/contacts"] == "json"
        assert {summary.schemas[c.schema_id].encoding for c in summary.channels.values()
                if c.message_encoding == "json"} == {"jsonschema"}
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
        assert SceneSpec.from_json(meta["scene"]["json"]) == scene
        assert meta["producer"]["package"] == "lapp" and meta["producer"]["config_hash"] == "abc123"

        # decoded through the schema stored in the file, as Foxglove does
        calibrations = [m for _, c, _, m in reader.iter_decoded_messages(topics=["/camera/calibration"])]
        for calib, cam in zip(calibrations, (scene.camera, cam2)):
            np.testing.assert_array_equal(np.reshape(calib.K, (3, 3)), cam.intrinsic_matrix())
            assert (calib.width, calib.height, calib.distortion_model) == (cam.width, cam.height, "plumb_bob")
            assert list(calib.D) == [0.0] * 5 and list(calib.R) == [1, 0, 0, 0, 1, 0, 0, 0, 1]
            assert list(calib.P) == [cam.fx, 0, cam.cx, 0, 0, cam.fy, cam.cy, 0, 0, 0, 1, 0]
        _, _, raw = next(reader.iter_messages(topics=["/camera/color"]))
        image = CompressedImage.FromString(raw.data)
        assert image.format == "png" and image.frame_id == "camera_color_optical_frame" and image.data == _png()
        states = [json.loads(m.data) for _, _, m in reader.iter_messages(topics=["/robot/joint_states"])]
        assert states[2]["state_id"] == 2 and states[2]["name"] == [f"joint{i}" for i in range(1, 8)]

    with open(tmp_path / "with_entities.mcap", "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        (_, _, _, update), = reader.iter_decoded_messages(topics=["/scene/entities"])
        (entity,) = update.entities
        assert entity.id == "table" and entity.frame_id == "world"
        assert len(entity.triangles[0].points) == 8 and len(entity.triangles[0].indices) == 36
    read_episode(tmp_path / "with_entities.mcap")  # the optional channel does not disturb reading


class _Box:
    """A trimesh-like unit cube (vertices + faces), without importing trimesh."""

    vertices = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], dtype=float)
    faces = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
                      [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]])


def test_exception_inside_with_leaves_nothing(tmp_path):
    path = tmp_path / "e.mcap"
    with pytest.raises(RuntimeError, match="boom"):
        with EpisodeWriter(path, _scene(), PRODUCER) as writer:
            writer.write_image(_png(), "png")
            assert any(p.name.startswith("e.mcap.partial-") for p in tmp_path.iterdir())
            raise RuntimeError("boom")
    assert list(tmp_path.iterdir()) == []


def test_existing_file_is_replaced_only_on_success(tmp_path):
    path = tmp_path / "e.mcap"
    _write(path, n_states=2)
    before = path.read_bytes()
    with pytest.raises(RuntimeError):
        with EpisodeWriter(path, _scene(), PRODUCER) as writer:
            writer.write_image(_png(), "png")
            raise RuntimeError
    assert path.read_bytes() == before and sorted(os.listdir(tmp_path)) == ["e.mcap"]


def test_episode_without_image_is_refused_at_close(tmp_path):
    with pytest.raises(EpisodeError, match="at least one image"):
        with EpisodeWriter(tmp_path / "e.mcap", _scene(), PRODUCER):
            pass
    assert list(tmp_path.iterdir()) == []


def test_wrong_flag_count_on_write(tmp_path):
    path = tmp_path / "e.mcap"
    with pytest.raises(EpisodeError, match=r"e\.mcap: /labels/contacts state 0: expected 3 object flags, got 2"):
        with EpisodeWriter(path, _scene(3), PRODUCER) as writer:
            writer.write_image(_png(), "png")
            writer.write_state(HOME, Contacts((False, True), None, False))
    assert not path.exists()


@pytest.mark.parametrize("q, match", [
    ((0.0, float("nan"), 0, 0, 0, 0, 0), "position: joints must be finite"),
    ((0.0,) * 6, "expected 7 joint values"),
])
def test_bad_joints_on_write(tmp_path, q, match):
    with pytest.raises(EpisodeError, match=match):
        with EpisodeWriter(tmp_path / "e.mcap", _scene(1), PRODUCER) as writer:
            writer.write_image(_png(), "png")
            writer.write_state(q, Contacts((False,), (0.1,), False, 0.2))
    assert list(tmp_path.iterdir()) == []


def test_write_input_validation(tmp_path):
    with pytest.raises(EpisodeError, match="producer: missing required field.*config_hash"):
        EpisodeWriter(tmp_path / "e.mcap", _scene(), {"version": "0.1.0", "stage": "x"})
    with pytest.raises(EpisodeError, match=r"producer\.n: MCAP metadata values must be strings"):
        EpisodeWriter(tmp_path / "e.mcap", _scene(), {**PRODUCER, "n": 3})
    # the one contact check (lapp_data.episode.contacts) words these as the reader does
    with pytest.raises(SpecError, match=r"object_collision: expected booleans, got \[False, 'yes'\]"):
        Contacts((False, "yes"), None, False)
    with pytest.raises(SpecError, match="object_distance: expected 2 distances or nulls"):
        Contacts((False, True), (0.1,), False)
    with pytest.raises(SpecError, match="table_distance: expected a finite distance"):
        Contacts((), None, False, float("inf"))
    with EpisodeWriter(tmp_path / "e.mcap", _scene(1), PRODUCER) as writer:
        with pytest.raises(EpisodeError, match="not a jpeg image"):
            writer.write_image(_png(), "jpeg")
        with pytest.raises(EpisodeError, match="format must be one of png, jpeg"):
            writer.write_image(_png(), "bmp")
        writer.write_image(_png(), "png")  # the rejected calls wrote nothing
    assert len(read_episode(tmp_path / "e.mcap").images) == 1


def test_truncated_file(tmp_path):
    path = tmp_path / "scene_00012.mcap"
    _write(path)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(EpisodeError, match=r"scene_00012\.mcap: .*truncated or corrupt"):
        read_episode(path)
    assert not is_complete_episode(path)


def test_corrupt_chunk_is_detected(tmp_path):
    path = tmp_path / "e.mcap"
    _write(path)
    data = bytearray(path.read_bytes())
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        chunk = make_reader(f).get_summary().chunk_indexes[0]
    middle = chunk.chunk_start_offset + chunk.chunk_length // 2
    data[middle] ^= 0xFF
    path.write_bytes(bytes(data))
    with pytest.raises(EpisodeError, match=r"e\.mcap: "):
        read_episode(path)


def test_is_complete_episode(tmp_path):
    path = tmp_path / "e.mcap"
    assert not is_complete_episode(path)  # missing
    _write(path, n_states=1)
    assert is_complete_episode(path)
    (tmp_path / "empty.mcap").write_bytes(b"")
    assert not is_complete_episode(tmp_path / "empty.mcap")
    (tmp_path / "junk.mcap").write_bytes(b"not an mcap file at all" * 10)
    assert not is_complete_episode(tmp_path / "junk.mcap")
    assert not is_complete_episode(tmp_path)  # a directory
    _rewrite(path, tmp_path / "no_scene.mcap", metadata=lambda name, m: None if name == "scene" else m)
    assert not is_complete_episode(tmp_path / "no_scene.mcap")


# --- strict reading: rewrite a valid file with one defect ---------------------------------------


def _edit_json(topic, state_id, edit):
    from mcap.records import Message

    def message(t, msg):
        if t != topic:
            return [msg]
        body = json.loads(msg.data)
        if body["state_id"] != state_id:
            return [msg]
        out = edit(body)
        if out is None:
            return []
        return [Message(channel_id=msg.channel_id, sequence=msg.sequence, log_time=msg.log_time,
                        publish_time=msg.publish_time, data=json.dumps(b).encode())
                for b in (out if isinstance(out, list) else [out])]
    return message


def _scene_json_without_camera_fx(name, m):
    if name != "scene":
        return m
    d = json.loads(m["json"])
    del d["camera"]["fx"]
    return {"json": json.dumps(d)}


@pytest.mark.parametrize("kwargs, match", [
    ({"metadata": lambda name, m: None if name == "scene" else m}, "metadata scene: missing"),
    ({"metadata": lambda name, m: None if name == "producer" else m}, "metadata producer: missing"),
    ({"metadata": _scene_json_without_camera_fx}, r"metadata scene\.camera\.fx: missing"),
    ({"metadata": lambda name, m: {**m, "episode_schema_version": "99"} if name == "producer" else m},
     r"metadata producer\.episode_schema_version: this code reads 1, 2, got .99."),
    ({"message": _edit_json("/labels/contacts", 3, lambda b: {**b, "object_collision": b["object_collision"][:2]})},
     "/labels/contacts state 3: expected 3 object flags, got 2"),
    ({"message": _edit_json("/labels/contacts", 1, lambda b: {**b, "object_distance": [0.1]})},
     "/labels/contacts state 1: object_distance: expected 3 distances"),
    ({"message": _edit_json("/robot/joint_states", 2, lambda b: {**b, "position": [float("nan")] * 7})},
     "/robot/joint_states state 2: position: joints must be finite"),
    ({"message": _edit_json("/labels/contacts", 4, lambda b: None)},
     "/labels/contacts state 4: missing"),
    ({"message": _edit_json("/labels/contacts", 2, lambda b: {k: v for k, v in b.items() if k != "table_distance"})},
     "/labels/contacts state 2: missing field.s. table_distance"),
    ({"message": _edit_json("/labels/contacts", 3, lambda b: {**b, "object_collision": [False, 1, False]})},
     r"/labels/contacts state 3: object_collision: expected booleans, got \[False, 1, False\]"),
    ({"message": _edit_json("/labels/contacts", 4, lambda b: {**b, "object_distance": [0.1, "far", None]})},
     "/labels/contacts state 4: object_distance: expected finite numbers or nulls"),
    ({"message": _edit_json("/robot/joint_states", 3, lambda b: {**b, "state_id": True})},
     "/robot/joint_states message at log_time [0-9]+: state_id: expected a non-negative integer, got True"),
    ({"message": _edit_json("/robot/joint_states", 0, lambda b: None)},
     "/robot/joint_states state 0: missing"),
    ({"message": _edit_json("/robot/joint_states", 1, lambda b: [b, b])},
     "/robot/joint_states state 1: duplicate state id"),
    ({"message": lambda t, m: [] if t == "/camera/color" else [m]}, "/camera/color: no image"),
    ({"message": lambda t, m: [] if t == "/camera/calibration" and m.sequence == 1 else [m]},
     "/camera/calibration frame 1: no matching calibration"),
])
def test_strict_reading(tmp_path, kwargs, match):
    src, dst = tmp_path / "src.mcap", tmp_path / "scene_00012.mcap"
    _write(src)
    _rewrite(src, src.with_suffix(".copy.mcap"))
    read_episode(src.with_suffix(".copy.mcap"))  # the rewrite itself is faithful
    _rewrite(src, dst, **kwargs)
    with pytest.raises(EpisodeError, match=r"scene_00012\.mcap: " + match):
        read_episode(dst)


def test_missing_file_names_the_file(tmp_path):
    with pytest.raises(EpisodeError, match=r"nope\.mcap: cannot open"):
        read_episode(tmp_path / "nope.mcap")


def test_flipped_byte_in_scene_metadata_is_detected(tmp_path):
    # metadata records have no CRC of their own: the data-section CRC is what catches this
    path = tmp_path / "e.mcap"
    _write(path)
    data = path.read_bytes()
    assert data.count(b'"seed": 7') == 1
    path.write_bytes(data.replace(b'"seed": 7', b'"seed": 8'))
    with pytest.raises(EpisodeError, match=r"e\.mcap: MCAP data section CRC mismatch"):
        read_episode(path)


# --- the reader parses MCAP records itself: any layout a writer may choose, and its defects ------


@pytest.mark.parametrize("options", [
    {"compression": "NONE"}, {"compression": "LZ4"}, {"compression": "ZSTD", "chunk_size": 256},
    {"use_chunking": False}, {"enable_crcs": False, "use_summary_offsets": False, "use_statistics": False},
])
def test_reader_accepts_every_mcap_layout(tmp_path, options):
    from mcap.writer import CompressionType

    src, dst = tmp_path / "src.mcap", tmp_path / "copy.mcap"
    _write(src)
    if "compression" in options:
        options = {**options, "compression": CompressionType[options["compression"]]}
    _rewrite(src, dst, **options)
    a, b = read_episode(src), read_episode(dst)
    assert b.scene == a.scene and b.producer == a.producer
    assert [(i.frame_index, i.timestamp_ns, i.format, i.data, i.camera) for i in b.images] == \
        [(i.frame_index, i.timestamp_ns, i.format, i.data, i.camera) for i in a.images]
    for name in ("joints", "object_collision", "object_distance", "table_collision", "table_distance",
                 "state_timestamps_ns"):
        np.testing.assert_array_equal(getattr(b, name), getattr(a, name))
    assert b.sha256 != a.sha256 and is_complete_episode(dst)


def test_sha256_is_of_the_file_as_read(tmp_path):
    import hashlib

    path = tmp_path / "e.mcap"
    _write(path)
    assert read_episode(path).sha256 == hashlib.sha256(path.read_bytes()).hexdigest()


def _flip(path, offset):
    data = bytearray(path.read_bytes())
    data[offset] ^= 0xFF
    path.write_bytes(bytes(data))


def test_chunk_crc_catches_corruption_without_a_data_section_crc(tmp_path):
    from mcap.writer import CompressionType

    src, path = tmp_path / "src.mcap", tmp_path / "e.mcap"
    _write(src)
    _rewrite(src, path, compression=CompressionType.NONE)  # no data-section CRC: the chunk CRC must catch it
    _flip(path, path.read_bytes().index(b'{"state_id": 2, "name"') + 3)  # a message inside the chunk
    with pytest.raises(EpisodeError, match=r"e\.mcap: not a readable MCAP file: corrupt record .*chunk CRC mismatch"):
        read_episode(path)


def test_summary_crc_mismatch_is_detected(tmp_path):
    path = tmp_path / "e.mcap"
    _write(path)
    data = path.read_bytes()
    summary_start = int.from_bytes(data[-28:-20], "little")  # the footer's first field (then 2 fields + magic)
    assert data.rindex(b"/camera/color") > summary_start  # the channel record repeated in the summary
    _flip(path, data.rindex(b"/camera/color"))
    with pytest.raises(EpisodeError, match=r"e\.mcap: MCAP summary CRC mismatch"):
        read_episode(path)
    assert not is_complete_episode(path)


def test_message_on_undeclared_channel_is_refused(tmp_path):
    from mcap.writer import CompressionType

    src, path = tmp_path / "src.mcap", tmp_path / "e.mcap"
    _write(src)
    _rewrite(src, path, use_chunking=False, compression=CompressionType.NONE)  # messages in the data section
    data = bytearray(path.read_bytes())
    payload = data.index(b'{"state_id": 3, "name"')
    data[payload - 22:payload - 20] = (999).to_bytes(2, "little")  # the record's channel id
    path.write_bytes(bytes(data))
    with pytest.raises(EpisodeError, match=r"e\.mcap: message at log_time \d+ on channel id 999, which no channel"):
        read_episode(path)


def test_record_running_past_its_section_is_refused(tmp_path):
    from mcap.writer import CompressionType

    src, path = tmp_path / "src.mcap", tmp_path / "e.mcap"
    _write(src)
    _rewrite(src, path, use_chunking=False, compression=CompressionType.NONE)
    data = bytearray(path.read_bytes())
    payload = data.index(b'{"state_id": 3, "name"')
    data[payload - 30:payload - 22] = (1 << 40).to_bytes(8, "little")  # the message record's length
    path.write_bytes(bytes(data))
    with pytest.raises(EpisodeError, match=r"e\.mcap: not a readable MCAP file: corrupt record .*runs past the end"):
        read_episode(path)


# --- batched writes and the one contact check -------------------------------------------------


def _columns(rng, n_states: int, n_objects: int):
    """Contact columns as the simulator gives them (float32 distances, bool flags)."""
    distance = rng.normal(0.05, 0.05, (n_states, n_objects)).astype(np.float32)
    table = rng.normal(0.1, 0.1, n_states).astype(np.float32)
    return ContactTable(object_collision=distance < 0, object_distance=distance, table_collision=table < 0,
                        table_distance=table)


def test_write_states_is_byte_identical_to_write_state(tmp_path):
    scene = _scene(3)
    rng = np.random.default_rng(5)
    q = rng.uniform(-2, 2, (6, 7))
    labels = _columns(rng, 6, 3)
    times = [None, 7, None, 10**12, None, None]
    with EpisodeWriter(tmp_path / "one.mcap", scene, PRODUCER) as writer:
        writer.write_image(_png(), "png")
        for s in range(6):
            contacts = Contacts(tuple(labels.object_collision[s]), tuple(labels.object_distance[s]),
                                labels.table_collision[s], labels.table_distance[s])
            assert writer.write_state(q[s], contacts, timestamp_ns=times[s]) == s
    with EpisodeWriter(tmp_path / "batch.mcap", scene, PRODUCER) as writer:
        writer.write_image(_png(), "png")
        assert writer.write_states(q[:2], ContactTable(labels.object_collision[:2], labels.object_distance[:2],
                                                       labels.table_collision[:2], labels.table_distance[:2]),
                                   timestamps_ns=times[:2]) == range(0, 2)
        assert writer.write_states(q[2:], ContactTable(labels.object_collision[2:], labels.object_distance[2:],
                                                       labels.table_collision[2:], labels.table_distance[2:]),
                                   timestamps_ns=times[2:]) == range(2, 6)
    assert (tmp_path / "one.mcap").read_bytes() == (tmp_path / "batch.mcap").read_bytes()
    ep = read_episode(tmp_path / "batch.mcap")
    np.testing.assert_array_equal(ep.object_distance, labels.object_distance)
    assert ep.state_timestamps_ns.tolist() == [state_time_ns(0), 7, state_time_ns(2), 10**12, state_time_ns(4),
                                               state_time_ns(5)]


def test_write_states_unknown_distances_as_real_episodes_write_them(tmp_path):
    flags = ((False, True), (True, False), (False, False))
    with EpisodeWriter(tmp_path / "e.mcap", _scene(2), PRODUCER) as writer:
        writer.write_image(_png(), "png")
        writer.write_states(np.zeros((3, 7)), ContactTable(flags, None, (True, False, False)))
    ep = read_episode(tmp_path / "e.mcap")
    assert ep.object_collision.tolist() == [list(f) for f in flags]
    assert ep.table_collision.tolist() == [True, False, False]
    assert np.isnan(ep.object_distance).all() and np.isnan(ep.table_distance).all()


@pytest.mark.parametrize("edit, match", [
    (lambda c: {**c, "object_collision": c["object_collision"][:, :2]},
     r"/labels/contacts state 2: expected 3 object flags, got 2"),
    (lambda c: {**c, "object_distance": np.where(np.arange(5)[:, None] == 3, np.nan, c["object_distance"])},
     r"/labels/contacts state 5: object_distance: expected finite numbers or nulls"),
    (lambda c: {**c, "table_collision": c["table_collision"][:4]},
     r"/labels/contacts: table_collision: expected 5 rows \(one per state\), got 4 rows"),
    (lambda c: {**c, "object_collision": c["object_collision"].astype(int)},
     r"/labels/contacts state 2: object_collision: expected booleans, got \[[01], [01], [01]\]"),
])
def test_a_refused_batch_writes_nothing(tmp_path, edit, match):
    rng = np.random.default_rng(1)
    good = _columns(rng, 5, 3)
    columns = edit(dict(vars(good)))
    with EpisodeWriter(tmp_path / "e.mcap", _scene(3), PRODUCER) as writer:
        writer.write_image(_png(), "png")
        writer.write_states(np.zeros((2, 7)), ContactTable(*[np.asarray(v)[:2] for v in vars(good).values()]))
        with pytest.raises(EpisodeError, match=r"e\.mcap: " + match):
            writer.write_states(np.zeros((5, 7)), ContactTable(**columns))
        with pytest.raises(EpisodeError, match=r"/robot/joint_states state 3: position: joints must be finite"):
            writer.write_states(np.array([[0.0] * 7, [0.0] * 6 + [np.inf]]), ContactTable(**vars(good)))
    assert read_episode(tmp_path / "e.mcap").num_states == 2


def test_writer_reader_and_contacts_share_one_contact_check(tmp_path):
    """The same defect gets the same words from ``Contacts``, the writer and the reader."""
    with pytest.raises(SpecError) as built:
        Contacts((False, 1), None, False)
    with EpisodeWriter(tmp_path / "e.mcap", _scene(2), PRODUCER) as writer:
        writer.write_image(_png(), "png")
        with pytest.raises(EpisodeError) as written:
            writer.write_states(np.zeros((1, 7)), ContactTable([[False, 1]], None, [False]))
        writer.write_state(HOME, Contacts((False, False), None, False))
    _rewrite(tmp_path / "e.mcap", tmp_path / "bad.mcap",
             message=_edit_json("/labels/contacts", 0, lambda b: {**b, "object_collision": [False, 1]}))
    with pytest.raises(EpisodeError) as read:
        read_episode(tmp_path / "bad.mcap")
    words = "object_collision: expected booleans, got [False, 1]"
    assert str(built.value) == words
    assert str(written.value).endswith(f"/labels/contacts state 0: {words}")
    assert str(read.value).endswith(f"/labels/contacts state 0: {words}")
