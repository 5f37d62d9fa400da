"""Which topics of a recording hold depth, color, their camera infos, IMU and ground truth.

Found by message type and by the realsense-ros / RealSense SDK naming, and overridable by the user.
"""

from __future__ import annotations

import re
from dataclasses import asdict, dataclass
from pathlib import Path

from semcli.errors import InputError
from semcli.session import messages as m
from semcli.session import realsense_sdk as rs
from semcli.session import topics as names


@dataclass(frozen=True)
class TopicOverrides:
    """Topic names to use instead of the ones found by message type."""

    color: str | None = None
    depth: str | None = None
    color_info: str | None = None
    depth_info: str | None = None
    imu: str | None = None


@dataclass(frozen=True)
class Streams:
    """The topics a source reads its frames from."""

    depth: str
    depth_info: str | None
    color: str | None
    color_info: str | None
    imu: str | None
    """A combined sensor_msgs/Imu topic, or None when only separate accel and gyro topics exist."""
    accel: str | None
    gyro: str | None
    gt_class: str | None
    gt_instance: str | None


def camera_info_topic(image_topic: str, infos: set[str]) -> str | None:
    """The CameraInfo topic beside an image topic: ``<ancestor>/camera_info`` (realsense-ros),
    ``<ancestor>/info/camera_info`` (SDK .bag) or ``<ancestor>/image/camera_info`` (SDK .db3)."""
    parts = image_topic.rstrip("/").split("/")
    for up in range(1, min(4, len(parts) - 1)):
        base = "/".join(parts[:-up])
        for suffix in ("camera_info", "info/camera_info", "image/camera_info"):
            if f"{base}/{suffix}" in infos:
                return f"{base}/{suffix}"
    return None


def _suffix(topic: str) -> str:
    """A session topic without its ``/camera`` namespace (realsense-ros 4 adds another, /camera/camera/...)."""
    return topic.removeprefix("/camera")


def _pick(candidates: list[str], preferred: tuple[str, ...]) -> str | None:
    """The first candidate ending like a preferred topic (in order, any namespace), else the first one."""
    for p in preferred:
        found = next((c for c in candidates if c.endswith(_suffix(p))), None)
        if found:
            return found
    return candidates[0] if candidates else None


def _is_motion(topic: str, kind: str) -> bool:
    """realsense-ros ``.../accel/sample`` or RealSense SDK ``.../Accel_0/imu/data`` (and the gyro ones)."""
    return topic.endswith(f"/{kind}/sample") or re.search(rf"/{kind.capitalize()}_\d+/imu/data$", topic) is not None


def select_streams(path: Path, types: dict[str, str], overrides: TopicOverrides) -> Streams:
    """Choose the depth, color, camera-info, IMU and ground-truth topics by message type and name."""
    for name, topic in asdict(overrides).items():
        if topic is not None and topic not in types:
            raise InputError(f"{path}: topic {topic} (given for {name}) is not in the recording")
    imgs = sorted(t for t, ty in types.items() if ty in (m.IMAGE, m.COMPRESSED_IMAGE) and "/ground_truth" not in t)
    depth_like = [t for t in imgs if "depth" in t.lower()]
    color_like = [t for t in imgs if "depth" not in t.lower() and ("color" in t.lower() or "rgb" in t.lower())]
    sdk = rs.is_sdk_recording(types)
    depth = overrides.depth or (
        rs.stream_topic(types, "Depth") if sdk else _pick(depth_like, (names.ALIGNED_DEPTH, names.DEPTH))
    )
    if depth is None:
        raise InputError(f"{path}: no depth topic (a sensor_msgs/Image such as {names.ALIGNED_DEPTH})")
    color = overrides.color or (
        rs.stream_topic(types, "Color") if sdk else _pick(color_like, (names.COLOR, names.COLOR_COMPRESSED))
    )
    infos = {t for t, ty in types.items() if ty == m.CAMERA_INFO}
    imus = sorted(t for t, ty in types.items() if ty == m.IMU_MSG)
    accel = next((t for t in imus if _is_motion(t, "accel")), None)
    gyro = next((t for t in imus if _is_motion(t, "gyro")), None)
    imu = overrides.imu or _pick([t for t in imus if t not in (accel, gyro)], (names.IMU,))
    split = imu is None and accel is not None and gyro is not None
    return Streams(
        depth=depth,
        depth_info=overrides.depth_info or camera_info_topic(depth, infos),
        color=color,
        color_info=overrides.color_info or (camera_info_topic(color, infos) if color else None),
        imu=imu,
        accel=accel if split else None,
        gyro=gyro if split else None,
        gt_class=names.GT_CLASS_IMAGE if types.get(names.GT_CLASS_IMAGE) == m.IMAGE else None,
        gt_instance=names.GT_INSTANCE_IMAGE if types.get(names.GT_INSTANCE_IMAGE) == m.IMAGE else None,
    )
