"""librealsense's own playback of a recording: the independent reference the importer and the bag source are
checked against. Every sensor opens before any starts (so the reader has every stream), the player is paused while
they start and rewound before it plays: on CI the first sensor's start had played the file before the color
sensor opened, and the color frame was lost. At the end of the file librealsense delivers each sensor's pending
frames before it reports "stopped"."""

from __future__ import annotations

import datetime
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pyrealsense2 as rs


@dataclass
class Playback:
    """What librealsense plays from a file: intrinsics by stream name, the depth->color extrinsics, the depth
    scale (m per unit) and every video frame as (stream name, timestamp in ms, pixels), in arrival order."""

    intrinsics: dict[str, Any]
    depth_to_color: Any
    depth_scale: float
    frames: list[tuple[str, float, np.ndarray]]

    def of(self, stream: str) -> list[tuple[str, float, np.ndarray]]:
        """The frames of one stream ("depth", "color"), in arrival order."""
        return [f for f in self.frames if f[0] == stream]

    @property
    def rotation(self) -> np.ndarray:
        """R_color_depth (3x3): rs2_extrinsics stores the rotation column-major."""
        return np.array(self.depth_to_color.rotation).reshape(3, 3).T


def play(path: Path, timeout_s: float = 60.0) -> Playback:
    """Play ``path`` once, as fast as it reads, through librealsense's sensor API."""
    dev = rs.context().load_device(str(path))
    player = dev.as_playback()
    player.set_real_time(False)
    sensors = list(dev.query_sensors())
    profiles = {p.stream_type().name: p for s in sensors for p in s.get_stream_profiles()}
    intrinsics = {
        k: p.as_video_stream_profile().get_intrinsics() for k, p in profiles.items() if p.is_video_stream_profile()
    }
    depth_scale = next(s.as_depth_sensor().get_depth_scale() for s in sensors if s.is_depth_sensor())
    queue = rs.frame_queue(64, True)
    for s in sensors:  # every stream enabled in the reader before the first sensor starts it
        s.open(s.get_stream_profiles())
    player.pause()
    for s in sensors:
        s.start(queue)
    player.seek(datetime.timedelta(0))
    player.resume()
    frames: list[tuple[str, float, np.ndarray]] = []
    seen: set[tuple[str, int]] = set()

    def keep(f: Any) -> None:
        """A video frame, once: the paused player reads one item on the first start, which the rewind replays."""
        name = f.get_profile().stream_type().name
        if f.is_video_frame() and (name, f.get_frame_number()) not in seen:
            seen.add((name, f.get_frame_number()))
            frames.append((name, f.get_timestamp(), np.asanyarray(f.get_data()).copy()))

    deadline = time.monotonic() + timeout_s
    while player.current_status() != rs.playback_status.stopped:  # it stops at the end of the file
        if time.monotonic() > deadline:
            raise AssertionError(f"{path}: librealsense's playback did not stop within {timeout_s:.0f} s")
        got, f = queue.try_wait_for_frame(100)
        if got:
            keep(f)
    for s in sensors:
        s.stop()
        s.close()
    while f := queue.poll_for_frame():
        keep(f)
    return Playback(intrinsics, profiles["depth"].get_extrinsics_to(profiles["color"]), depth_scale, frames)
