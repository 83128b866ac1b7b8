"""Every frame of a recording, from librealsense's playback sensors: what an ingest needs.

``rs.pipeline`` plays a recording through its frame syncer, which learns the streams from the first
frames and may drop the first one to three framesets, differently from run to run (a frame source
for a planner does not mind; an episode must hold the same frames every time). ``played_framesets``
plays the recording with its sensors opened directly (``rs.context().load_device``, paused until
every sensor is started, never in real time), keeps every colour and depth frame, and pairs each
colour frame, in recording order, with the depth frame nearest in timestamp (within a tolerance, as
``lapp_data.rosbag``'s reader pairs stamps). Each pair becomes one librealsense frameset (a composite
frame from a processing block), so ``rs.align`` and the rest of ``RealSenseFrames`` treat it exactly
as a frameset the pipeline delivers. The frames are held until the recording has played out: a
recording's length in memory (about 1.5 MB a 640 x 480 frame pair).
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from typing import Any

from lapp_data.cli import UserInputError

PLAYBACK_POLL_S = 0.01
"""How often the playback is asked whether it has played out."""


class PlaybackError(UserInputError):
    """A recording librealsense cannot play, or whose streams cannot be paired; one line naming it."""


def _stream(profile: Any) -> str:
    return str(profile.stream_type()).split(".")[-1]


class PlayedRecording:
    """A recording played out through its sensors; ``framesets()`` gives the paired framesets."""

    def __init__(self, rs: Any, path: str, name: str, tolerance_ms: float, wait_ms: int):
        self.rs, self.path, self.name, self.tolerance_ms, self.wait_ms = rs, path, name, tolerance_ms, wait_ms
        self.device: Any = None
        self.frames: dict[str, list[Any]] = {"color": [], "depth": []}
        self._sensors: list[Any] = []

    def play(self) -> PlayedRecording:
        rs = self.rs
        try:
            device = rs.context().load_device(self.path)
        except RuntimeError as exc:
            raise PlaybackError(f"{self.name}: librealsense cannot open it ({exc})") from None
        self.device = device
        playback = device.as_playback()
        playback.set_real_time(False)  # every frame, as fast as it is read, none dropped for time
        playback.pause()  # no frame plays before every sensor's callback is there
        seen: dict[str, set[int]] = {"color": set(), "depth": set()}

        def keep(frame: Any) -> None:
            stream = _stream(frame.get_profile())
            if stream in self.frames:
                frame.keep()
                self.frames[stream].append(frame)
                seen[stream].add(int(frame.get_profile().stream_index()))

        for sensor in device.query_sensors():
            profiles = [p for p in sensor.get_stream_profiles() if _stream(p) in self.frames]
            if profiles:
                sensor.open(profiles)
                sensor.start(keep)
                self._sensors.append(sensor)
        playback.resume()
        start = time.monotonic()
        while playback.current_status() != rs.playback_status.stopped:
            if (time.monotonic() - start) * 1000 > self.wait_ms + 10 * len(self.frames["color"]):
                raise PlaybackError(f"{self.name}: the playback did not finish ({len(self.frames['color'])} colour "
                                    f"frames after {time.monotonic() - start:.1f} s)")
            time.sleep(PLAYBACK_POLL_S)
        self.stop()
        for stream, indices in seen.items():
            if len(indices) > 1:
                raise PlaybackError(f"{self.name}: several {stream} streams ({sorted(indices)}); expected one")
        return self

    def stop(self) -> None:
        sensors, self._sensors = self._sensors, []
        for sensor in sensors:
            sensor.stop()
            sensor.close()

    def framesets(self) -> Iterator[Any]:
        """One frameset per colour frame, in recording order: the colour frame and, when the recording
        has depth, the depth frame nearest in timestamp (a ``PlaybackError`` when none is within the
        tolerance: a recording is RGB-D throughout or RGB only)."""
        rs = self.rs
        colour, depth = self.frames["color"], self.frames["depth"]
        depth_times = [float(f.get_timestamp()) for f in depth]
        pair: list[Any] = []
        queue = rs.frame_queue(1, keep_frames=True)
        block = rs.processing_block(lambda _frame, source: source.frame_ready(source.allocate_composite_frame(pair)))
        block.start(queue)
        for index, frame in enumerate(colour):
            pair[:] = [frame]
            if depth:
                stamp = float(frame.get_timestamp())
                nearest = min(range(len(depth)), key=lambda k: (abs(depth_times[k] - stamp), k))
                offset = depth_times[nearest] - stamp
                if abs(offset) > self.tolerance_ms:
                    raise PlaybackError(f"{self.name}: colour frame {index} (librealsense frame "
                                        f"{frame.get_frame_number()}): no depth frame within {self.tolerance_ms:g} "
                                        f"ms (the nearest is {offset:+.1f} ms away)")
                pair.insert(0, depth[nearest])
            block.invoke(frame)
            yield queue.wait_for_frame().as_frameset()


def play_recording(rs: Any, path: str, name: str, tolerance_ms: float, wait_ms: int) -> PlayedRecording:
    """``path`` played out: its device (``device``), its frames (``frames``) and ``framesets()``."""
    played = PlayedRecording(rs, path, name, tolerance_ms, wait_ms)
    try:
        played.play()
    finally:
        played.stop()
    return played


__all__ = ["PLAYBACK_POLL_S", "PlaybackError", "PlayedRecording", "play_recording"]
