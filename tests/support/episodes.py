"""Hand-made episode files: a fixed scene, plain PNG frames, small episodes, and a raw MCAP copier
that lets a test edit, drop or duplicate messages (for the episode reader's bad-input tests)."""

from __future__ import annotations

import io

import numpy as np
from PIL import Image

from lapp_data.episode import Contacts, EpisodeWriter
from lapp_data.scene import CameraSpec, FloorSpec, LightingSpec, ObjectSpec, Pose, RobotSpec, SceneSpec, TableSpec


PRODUCER = {"version": "0.1.0", "stage": "test", "config_hash": "abc123", "note": "hand-made"}


HOME = (0.0, -0.2, 0.0, 0.5, 0.0, 0.7, 0.0)


def hand_made_scene(n_objects: int = 3) -> SceneSpec:
    objects = tuple(
        ObjectSpec(category=cat, instance=i, colour=col, rgb=(0.8, 0.1, 0.1 + 0.1 * i),
                   pose=Pose((0.3 + 0.1 * i, -0.1, 0.0), (0.0, 0.0, 0.3826834323650898, 0.9238795325112867)))
        for i, (cat, col) in enumerate([("mug", "red"), ("teddy bear", "pink"), ("bowl", "blue"), ("can", "gray")])
    )[:n_objects]
    return SceneSpec(
        source="sim", seed=7,
        robot=RobotSpec(name="xarm7", urdf_sha256="0" * 64, base_pose=Pose((0.0, 0.0, 0.0)), home=HOME),
        table=TableSpec(size=(1.4, 1.6, 0.05), pose=Pose((0.35, 0.0, 0.0)), rgb=(0.6, 0.5, 0.4)),
        floor=FloorSpec(rgb=(0.3, 0.3, 0.3)),
        objects=objects,
        camera=CameraSpec.look_at((1.5, 0.0, 1.5), (0.22, 0.0, 0.0), 42.0, 64, 48),
        lighting=LightingSpec(direction=(0.3, 0.2, 1.0), colour=(1.0, 1.0, 1.0), ambient=0.5, diffuse=0.6,
                              specular=0.1),
    )


def png(colour=(200, 30, 30), size=(64, 48)) -> bytes:
    buf = io.BytesIO()
    Image.new("RGB", size, colour).save(buf, format="PNG")
    return buf.getvalue()


def contacts(rng, n: int, known: bool = True) -> Contacts:
    dist = rng.normal(0.05, 0.05, n)
    return Contacts(object_collision=tuple(bool(d < 0) for d in dist),
                    object_distance=tuple(float(d) for d in dist) if known else None,
                    table_collision=bool(rng.random() < 0.3),
                    table_distance=float(rng.normal()) if known else None)


def write_episode(path, scene=None, n_states=5, jitter=True):
    """A small episode: two frames (the second with a jittered camera) and ``n_states`` states."""
    scene = scene or hand_made_scene()
    rng = np.random.default_rng(0)
    n = len(scene.objects)
    cam2 = CameraSpec.look_at((1.45, 0.05, 1.52), (0.2, 0.0, 0.0), 40.0, 64, 48)
    states = []
    with EpisodeWriter(path, scene, PRODUCER) as writer:
        assert writer.write_image(png(), "png") == 0
        assert writer.write_image(png((10, 200, 10)), "png", camera=cam2 if jitter else None) == 1
        for s in range(n_states):
            q = rng.uniform(-2, 2, 7)
            c = contacts(rng, n, known=s % 2 == 0)
            assert writer.write_state(q, c) == s
            states.append((q, c))
    return scene, cam2, states, writer.producer


def rewrite_mcap(src, dst, message=lambda topic, msg: [msg], metadata=lambda name, m: m, **writer_options):
    """Copy an MCAP with the plain library, letting ``message`` edit/drop/duplicate each message.

    ``message(topic, msg)`` returns a list of ``(log_time, sequence, data)``-bearing records to write;
    ``writer_options`` go to ``mcap.writer.Writer`` (compression, chunking, CRCs).
    """
    from mcap.reader import make_reader
    from mcap.writer import Writer

    with open(src, "rb") as f, open(dst, "wb") as out:
        reader = make_reader(f)
        summary = reader.get_summary()
        writer = Writer(out, **writer_options)
        writer.start()
        for record in reader.iter_metadata():
            data = metadata(record.name, dict(record.metadata))
            if data is not None:
                writer.add_metadata(record.name, data)
        ids = {}
        for cid, channel in summary.channels.items():
            schema = summary.schemas[channel.schema_id]
            sid = writer.register_schema(schema.name, schema.encoding, schema.data)
            ids[cid] = writer.register_channel(channel.topic, channel.message_encoding, sid)
        for _, channel, msg in reader.iter_messages():
            for m in message(channel.topic, msg):
                writer.add_message(ids[channel.id], m.log_time, m.data, m.publish_time, m.sequence)
        writer.finish()
