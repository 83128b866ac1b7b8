"""What LACO believed, where a person looks (issue 27 items 1 and 3): ``plan.mcap`` for Foxglove and the
belief layers of ``plan.rrd``, read back and checked against what the model computes on the frame."""

from __future__ import annotations

import json
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from lapp_data.episode.schema import CAMERA_FRAME
from lapp_sim.urdf import URDF_PATH
from lapp_sim.xarm7 import TOOL_LENGTH
from planning.beliefs import POINT_ALLOWED, RGB_MODEL_NOTE, collision_colour, ramp
from planning.foxglove import joint_transforms, urdf_joints
from planning.plan import NO_PATH_EXIT, PLAN_FILES, main
from planning.recording import BELIEF_ENTITY_PATHS, PLAN_ENTITY_PATHS, ROBOT_RGBA
from planning.robot import RobotModel
from tests.planning.test_plan_command import FREE, GOAL, episode, model_dir  # noqa: F401 (module fixtures)

PROMPT = "you may push the yellow bottle"


def _read_mcap(path: Path) -> dict:
    """Topic -> [(log_time, decoded message)], and the schemas, metadata and attachments."""
    out: dict = {"messages": {}, "schemas": {}}
    factory = DecoderFactory()
    with open(path, "rb") as f:
        reader = make_reader(f)
        for schema, channel, message in reader.iter_messages(log_time_order=True):
            out["schemas"][channel.topic] = (schema.name, schema.encoding, channel.message_encoding)
            if channel.message_encoding == "json":
                decoded = json.loads(message.data)
            else:
                decoded = factory.decoder_for(channel.message_encoding, schema)(message.data)
            out["messages"].setdefault(channel.topic, []).append((message.log_time, decoded))
        out["metadata"] = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        out["attachments"] = {a.name: a.data for a in reader.iter_attachments()}
    return out


def _rrd(path: Path) -> dict[str, list[dict]]:
    """Entity path -> one dict of column -> values per chunk (rerun's own reader)."""
    from rerun.chunk import RrdReader

    out: dict[str, list[dict]] = {}
    for chunk in RrdReader(path).stream():
        batch = chunk.to_record_batch()
        out.setdefault(chunk.entity_path, []).append(
            {name: batch.column(name) for name in batch.schema.names if ":" in name})
    return out


@pytest.fixture(scope="module")
def planned(episode, model_dir, tmp_path_factory):  # noqa: F811 (the fixtures imported above)
    """One plan of the tiny episode with the random RGB-D model, every output written."""
    out = tmp_path_factory.mktemp("foxglove") / "plan"
    code = main(["--episode", str(episode), "--frame", "0", "--model", str(model_dir), "--out", str(out),
                 "--prompt", PROMPT, "--goal-position", *GOAL, "--threshold", FREE, "--rate", "50"])
    assert code == 0
    return out


@pytest.fixture(scope="module")
def computed(episode, model_dir):  # noqa: F811
    """What the model computes on the frame, apart from the recordings: its points, and its predictor's
    weights (p(obstacle), p(obstacle) (1 - p(allowed))) for the conditioned prompt."""
    from lapp_model import load
    from planning.frame_sources import EpisodeFrame

    frame = EpisodeFrame(episode, 0).read().frame
    model = load(model_dir)
    points = model.frame_points(frame)
    ctx = model.condition(frame, "yellow bottle").ctx
    return dict(frame=frame, points=points, xyz=ctx.xyz[0].numpy(), w_y=ctx.w_y[0].numpy(),
                w_y_l=ctx.w_y_l[0].numpy())


def test_plan_mcap_has_the_frame_the_points_with_beliefs_and_the_arm_on_the_trajectorys_clock(planned, computed):
    doc = json.loads((planned / "plan.json").read_text())
    assert "plan.mcap" in PLAN_FILES and doc["foxglove"] == str(planned / "plan.mcap")
    fox = _read_mcap(planned / "plan.mcap")
    assert fox["schemas"] == {
        "/camera/color": ("foxglove.RawImage", "protobuf", "protobuf"),
        "/camera/depth": ("foxglove.RawImage", "protobuf", "protobuf"),
        "/camera/calibration": ("foxglove.CameraCalibration", "protobuf", "protobuf"),
        "/laco/points": ("foxglove.PointCloud", "protobuf", "protobuf"),
        "/tf": ("foxglove.FrameTransforms", "protobuf", "protobuf"),
        "/plan/collision": ("lapp.PlanCollision", "jsonschema", "json")}
    frame = computed["frame"]
    (_, colour), = fox["messages"]["/camera/color"]
    assert colour.encoding == "rgb8" and (colour.height, colour.width) == frame.colour.shape[:2]
    np.testing.assert_array_equal(np.frombuffer(colour.data, np.uint8).reshape(frame.colour.shape), frame.colour)
    (_, depth), = fox["messages"]["/camera/depth"]
    assert depth.encoding == "16UC1" and depth.frame_id == CAMERA_FRAME
    np.testing.assert_array_equal(np.frombuffer(depth.data, "<u2").reshape(frame.depth_mm.shape), frame.depth_mm)

    # the points: every valid scene point, p_allowed / p_obstacle what the model's predictor weighs them by
    (_, cloud), = fox["messages"]["/laco/points"]
    assert cloud.frame_id == "link_base"
    fields = {f.name: f.offset for f in cloud.fields}
    assert list(fields) == ["x", "y", "z", "p_allowed", "p_obstacle", "red", "green", "blue", "alpha"]
    n = int(computed["points"].valid.sum())
    assert n > 10 and len(cloud.data) == n * cloud.point_stride
    raw = np.frombuffer(cloud.data, np.uint8).reshape(n, cloud.point_stride)

    def column(name):
        return raw[:, fields[name]:fields[name] + 4].copy().view("<f4")[:, 0]

    xyz = np.stack([column("x"), column("y"), column("z")], axis=1)
    np.testing.assert_allclose(xyz, computed["points"].xyz[computed["points"].valid], atol=1e-6)
    p_allowed, p_obstacle = column("p_allowed"), column("p_obstacle")
    kept = p_obstacle > 1e-3  # the predictor drops the points that count for nothing, in order
    assert kept.sum() == len(computed["w_y"])
    np.testing.assert_allclose(xyz[kept], computed["xyz"], atol=1e-6)
    np.testing.assert_allclose(p_obstacle[kept], computed["w_y"], atol=1e-5)
    np.testing.assert_allclose(p_allowed[kept], 1.0 - computed["w_y_l"] / computed["w_y"], atol=1e-4)
    phrase, = doc["grounding"]["phrases"]  # one phrase: its count of allowed points is the cloud's
    assert phrase["allowed_points"] == int((p_allowed > POINT_ALLOWED).sum()) and phrase["points"] == n
    assert doc["beliefs"] == {"points": n, "allowed_points": phrase["allowed_points"], "note": ""}

    # /tf: one message per trajectory sample at its t, the URDF's links, the tool tip where the plan puts it
    t, q = np.asarray(doc["trajectory"]["t"]), np.asarray(doc["trajectory"]["q"])
    tf = fox["messages"]["/tf"]
    assert len(tf) == len(t) == doc["trajectory"]["samples"]
    assert [ns for ns, _ in tf] == [int(round(v * 1e9)) for v in t]
    urdf = ET.parse(URDF_PATH).getroot()
    pairs = {(j.find("parent").get("link"), j.find("child").get("link")) for j in urdf.iter("joint")}
    links = {link.get("name") for link in urdf.iter("link")}
    robot = RobotModel.in_base_frame()
    for k in (0, len(t) // 2, len(t) - 1):
        ns, msg = tf[k]
        got = {(x.parent_frame_id, x.child_frame_id) for x in msg.transforms}
        assert got == pairs | {("link_base", CAMERA_FRAME)} and {c for _, c in pairs} | {"link_base"} == links
        assert all(x.timestamp.ToNanoseconds() == ns for x in msg.transforms)
        tool = _compose(msg, "tool")
        np.testing.assert_allclose(tool[:3, 3] + TOOL_LENGTH * tool[:3, 2], robot.tool_tip(q[k])[0], atol=1e-6)
        np.testing.assert_allclose(tool[:3, 3], robot.arm.frames(q[k][None])[0, 7, :3, 3], atol=1e-6)
        camera = _compose(msg, CAMERA_FRAME)
        np.testing.assert_allclose(camera, frame.camera.pose.matrix(), atol=1e-9)
    collision = fox["messages"]["/plan/collision"]
    assert [ns for ns, _ in collision] == [ns for ns, _ in tf]
    assert all(c["threshold"] == float(FREE) and 0 <= c["laco_prob"] < float(FREE) for _, c in collision)
    meta = fox["metadata"]["plan"]
    assert meta["status"] == "ok" and meta["conditioned_prompt"] == "yellow bottle" and meta["base_frame"] == "link_base"
    assert fox["attachments"]["xarm7.urdf"] == URDF_PATH.read_bytes()


def _compose(msg, child: str) -> np.ndarray:
    """The base-frame pose of ``child`` from one FrameTransforms message, up the chain of parents."""
    from scipy.spatial.transform import Rotation

    by_child = {x.child_frame_id: x for x in msg.transforms}
    out = np.eye(4)
    while child in by_child:
        x = by_child[child]
        t = np.eye(4)
        t[:3, :3] = Rotation.from_quat([x.rotation.x, x.rotation.y, x.rotation.z, x.rotation.w]).as_matrix()
        t[:3, 3] = [x.translation.x, x.translation.y, x.translation.z]
        out = t @ out
        child = x.parent_frame_id
    assert child == "link_base"
    return out


def test_the_urdfs_joint_transforms_are_the_dh_chains_frames():
    """The frames ``/tf`` animates (the URDF file read as it is) and the planner's forward kinematics agree."""
    joints = urdf_joints()
    assert [j.child for j in joints] == [f"link{i}" for i in range(1, 8)] + ["tool"]
    q = np.random.default_rng(0).uniform(-2.5, 2.5, (5, 7))
    steps = joint_transforms(joints, q)
    frames = RobotModel.in_base_frame().arm.frames(q)  # B x 8: the base, then DH frames 1..7
    chain = np.broadcast_to(np.eye(4), (len(q), 4, 4))
    for i in range(7):
        chain = chain @ steps[:, i]
        np.testing.assert_allclose(chain, frames[:, i + 1], atol=1e-7)  # the URDF's angles have 9 digits


def test_plan_rrd_has_the_belief_layers_the_overlay_and_the_arm_coloured_by_its_probability(planned, computed):
    rrd = _rrd(planned / "plan.rrd")
    for entity in (*PLAN_ENTITY_PATHS, *BELIEF_ENTITY_PATHS):
        assert "/" + entity in rrd or any(e.startswith(f"/{entity}/") for e in rrd), entity
    n = int(computed["points"].valid.sum())
    colours = {}
    for which in ("p_allowed", "p_obstacle"):
        (chunk,) = rrd[f"/world/beliefs/{which}"]
        positions = np.asarray(chunk["Points3D:positions"].to_pylist()[0])
        assert positions.shape == (n, 3)
        np.testing.assert_allclose(positions, computed["points"].xyz[computed["points"].valid], atol=1e-6)
        colours[which] = np.asarray(chunk["Points3D:colors"].to_pylist()[0], dtype=np.uint32)
    fox = _read_mcap(planned / "plan.mcap")
    (_, cloud), = fox["messages"]["/laco/points"]
    offsets = {f.name: f.offset for f in cloud.fields}
    raw = np.frombuffer(cloud.data, np.uint8).reshape(n, cloud.point_stride)
    p_allowed = raw[:, offsets["p_allowed"]:offsets["p_allowed"] + 4].copy().view("<f4")[:, 0]
    expected = ramp(p_allowed, (215, 50, 45), (40, 190, 70)).astype(np.uint32)
    np.testing.assert_array_equal(colours["p_allowed"], (expected[:, 0] << 24) | (expected[:, 1] << 16)
                                  | (expected[:, 2] << 8) | expected[:, 3])
    assert not np.array_equal(colours["p_allowed"], colours["p_obstacle"])
    (overlay,) = rrd["/scene/image/allowed_points"]
    pixels = np.asarray(overlay["Points2D:positions"].to_pylist()[0]).reshape(-1, 2)
    assert len(pixels) == int((p_allowed > POINT_ALLOWED).sum())
    h, w = computed["frame"].colour.shape[:2]
    assert ((pixels >= 0) & (pixels <= [w, h])).all()
    doc = json.loads((planned / "plan.json").read_text())
    # the arm: each drawn sample's capsules in the colour of LACO's probability there (the mcap's, per sample)
    arm = {int(v) for c in rrd["/world/robot"] for row in c["Capsules3D:colors"].to_pylist() for v in row}
    probs = [c["laco_prob"] for _, c in fox["messages"]["/plan/collision"]]
    assert arm and arm <= {_packed(collision_colour(p, float(FREE))) for p in probs}
    assert _packed(ROBOT_RGBA) not in arm and doc["checks"]["max_laco_prob"] < float(FREE)


def _packed(rgba) -> int:
    r, g, b, a = (int(v) for v in rgba)
    return (r << 24) | (g << 16) | (b << 8) | a


def test_no_mcap_leaves_it_out_and_removes_an_older_one(episode, model_dir, tmp_path):  # noqa: F811
    out = tmp_path / "plan"
    out.mkdir()
    (out / "plan.mcap").write_bytes(b"an older plan's")
    assert main(["--episode", str(episode), "--model", str(model_dir), "--out", str(out), "--prompt", "mug",
                 "--goal-joints", "0.3", "-0.3", "0", "0.6", "0", "0.9", "0", "--threshold", FREE, "--no-mcap",
                 "--no-rerun"]) == 0
    doc = json.loads((out / "plan.json").read_text())
    assert not (out / "plan.mcap").exists() and "foxglove" not in doc and "beliefs" not in doc


def test_an_rgb_model_says_it_has_no_points_and_a_plan_without_a_path_shows_its_start(episode, tmp_path,  # noqa: F811
                                                                                     random_rgb_laco_export):
    """The RGB model (random weights) calls every state forbidden at plan_eval's threshold: no path."""
    model, _ = random_rgb_laco_export
    out = tmp_path / "rgb"
    code = main(["--episode", str(episode), "--model", str(model), "--out", str(out), "--prompt", "mug",
                 "--goal-joints", "0.3", "-0.3", "0", "0.6", "0", "0.9", "0"])
    assert code == NO_PATH_EXIT
    doc = json.loads((out / "plan.json").read_text())
    assert doc["model"]["kind"] == "rgb" and doc["trajectory"] is None
    assert doc["beliefs"] == {"points": None, "allowed_points": None, "note": RGB_MODEL_NOTE}
    fox = _read_mcap(out / "plan.mcap")
    assert "/laco/points" not in fox["messages"] and "/plan/collision" not in fox["messages"]
    assert fox["metadata"]["plan"]["points_note"] == RGB_MODEL_NOTE
    (ns, msg), = fox["messages"]["/tf"]
    tool = _compose(msg, "tool")
    np.testing.assert_allclose(tool[:3, 3] + TOOL_LENGTH * tool[:3, 2],
                               RobotModel.in_base_frame().tool_tip(np.asarray(doc["start"]))[0], atol=1e-6)
    rrd = _rrd(out / "plan.rrd")
    assert not any(e.startswith("/world/beliefs") or e == "/scene/image/allowed_points" for e in rrd)
    (prompt,) = rrd["/prompt"]
    assert RGB_MODEL_NOTE in prompt["TextDocument:text"].to_pylist()[0][0]
