"""librealsense's own playback of a recording: the independent reference the importer and the bag source are
checked against. The player is paused while the sensors start and rewound before it plays, so a busy machine
cannot play part of the file to a sensor that has not started yet (CI lost the color frame that way)."""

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
        return [f for f in self.frames if f[0] == stream]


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

    def keep(f: Any) -> None:
        if f.is_video_frame():
            frames.append((f.get_profile().stream_type().name, f.get_timestamp(), np.asanyarray(f.get_data()).copy()))

    deadline = time.monotonic() + timeout_s
    while player.current_status() != rs.playback_status.stopped:  # it stops at the end of the file
        if time.monotonic() > deadline:
            raise AssertionError(f"{path}: librealsense's playback did not stop within {timeout_s:.0f} s")
        got, f = queue.try_wait_for_frame(100)
        if got:
            keep(f)
    for s in sensors:
        s.stop()
        s.close()  # waits for the frames its threads still deliver
    while f := queue.poll_for_frame():
        keep(f)
    return Playback(intrinsics, profiles["depth"].get_extrinsics_to(profiles["color"]), depth_scale, frames)
