"""Ingest speed of a librealsense ``.db3`` recording against the legacy ROS 1 Viewer ``.bag`` path.

The same 30 framesets (half a D435's resolution: depth 424 x 240, colour 320 x 240, a centimetre
and a degree between them; ``tests.support.realsense``) are recorded twice: by librealsense itself
(``rs.software_device`` + ``rs.recorder``: a ``.db3`` with PNG colour and ``compressedDepth``),
and as a RealSense Viewer ROS 1 bag (raw ``rgb8`` and ``mono16``, the layout ``make_proxy_real``
writes; ``tests.support.bags``). Each is made into an episode by
``lapp_sim.real_episodes.make_real_episode`` (what ``ingest_real`` runs per recording) in this
process, after a warm-up; the fastest of ``--repeat`` runs counts (the machine may be shared). It
prints frames per second of both and their ratio. Needs pyrealsense2.

    python benchmarks/ingest_db3.py [--frames 30] [--repeat 3]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # tests.support (the recording writers)


def _labels(folder: Path, name: str) -> Path:
    (folder / f"{name}.joints.csv").write_text("0,0,0,0,0,0,0\n")
    path = folder / f"{name}.labels.yaml"
    path.write_text(f"robot: xarm7\nobjects: [{{category: spam, colour: blue}}]\n"
                    f"joint_states: {{csv: {name}.joints.csv}}\ncontacts: [[false]]\n")
    return path


def _legacy_bag(path: Path, written) -> None:
    """The same frames as a RealSense Viewer ROS 1 bag (what make_proxy_real writes)."""
    from tests.support.bags import VIEWER_COLOR, VIEWER_INFO, Msgs, viewer_depth_topics, write_bag

    g = written.geometry
    m = Msgs(ros2=False)
    topics = viewer_depth_topics(m, written.depth, g.depth_k, g.depth_to_colour(), units=g.units)
    topics[VIEWER_COLOR] = [m.librealsense_image(c, "rgb8", i=i) for i, c in enumerate(written.colour)]
    topics[VIEWER_INFO] = [m.camera_info(width=g.colour_size[0], height=g.colour_size[1], k=g.colour_k,
                                         d=(0.0,) * 5)]
    write_bag(path, topics)


def _time(recording, out: Path, repeat: int) -> tuple[float, int]:
    from lapp_sim.real_episodes import RealEpisodeConfig, make_real_episode

    best, frames = float("inf"), 0
    for k in range(repeat + 1):  # the first run warms the imports and caches
        path = out / f"{recording.name}-{k}.mcap"
        start = time.perf_counter()
        result = make_real_episode(recording, path, RealEpisodeConfig(), {"stage": "benchmark", "version": "0", "config_hash": "0"})
        elapsed = time.perf_counter() - start
        frames = result.n_frames
        if k:
            best = min(best, elapsed)
    return best, frames


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--frames", type=int, default=30)
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args(argv)

    from lapp_sim.real_episodes import Recording
    from tests.support.realsense import GEOMETRIES, write_recording

    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        written = write_recording(folder / "db3.db3", GEOMETRIES["d435_like"], n_frames=args.frames)
        _legacy_bag(folder / "legacy.bag", written)
        rows = {}
        for name, suffix in (("db3", ".db3"), ("legacy", ".bag")):
            recording = Recording(name=name, bag=folder / f"{name}{suffix}", labels=_labels(folder, name))
            seconds, frames = _time(recording, folder, args.repeat)
            rows[name] = frames / seconds
            print(f"{name + suffix:>12}: {frames} frames in {seconds:.3f} s = {frames / seconds:.1f} frames/s")
        print(f"{'ratio':>12}: .db3 / legacy .bag = {rows['db3'] / rows['legacy']:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
