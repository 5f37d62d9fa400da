"""Small recordings for the source/info tests: a session written by SessionWriter, the exact data that
went into it (the independent expectation), and the same messages re-written into rosbag2 / ROS 1 bags."""

from __future__ import annotations

import re
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from rosbags.rosbag1 import Writer as Ros1Writer
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Ros2Writer
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from semcli.cli import main
from semcli.frame import ImuSample
from semcli.geometry import CameraIntrinsics, RigidTransform
from semcli.session import messages as m
from semcli.session import topics
from semcli.session.writer import SessionWriter

W, H = 64, 48
PERIOD_NS = 33_333_333
T0 = 1_700_000_000_000_000_000
COLOR_K = CameraIntrinsics(W, H, 55.0, 56.0, 31.5, 23.5)
DEPTH_K = CameraIntrinsics(W, H, 50.0, 50.5, 32.0, 24.0)
# optical frame (z forward, x right, y down) in camera_link (x forward, y left, z up)
OPTICAL = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
LINK_COLOR = RigidTransform(OPTICAL, np.array([0.0, 0.015, 0.0]))
LINK_DEPTH = RigidTransform(OPTICAL, np.array([0.0, -0.045, 0.0]))
LINK_IMU = RigidTransform(OPTICAL @ np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]), np.zeros(3))


def rot_z(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


@dataclass
class Written:
    """What a test session holds, frame by frame."""

    stamps: list[int] = field(default_factory=list)
    color: list[np.ndarray] = field(default_factory=list)
    depth_mm: list[np.ndarray] = field(default_factory=list)
    map_link: list[np.ndarray] = field(default_factory=list)
    imu: list[ImuSample] = field(default_factory=list)
    gt_class: list[np.ndarray] = field(default_factory=list)
    gt_instance: list[np.ndarray] = field(default_factory=list)
    grid_height: np.ndarray | None = None
    grid_classes: np.ndarray | None = None
    messages: list[tuple[str, str, Any, int]] = field(default_factory=list)
    """(topic, type, message, log time) in write order, for re-writing into other containers."""


class CapturingWriter(SessionWriter):
    """A SessionWriter that also keeps every message it writes."""

    def __init__(self, path: Path, log: list[tuple[str, str, Any, int]], **kw: Any) -> None:
        super().__init__(path, **kw)
        self._log = log

    def write(self, topic: str, typename: str, msg: Any, log_time_ns: int) -> None:
        self._log.append((topic, typename, msg, log_time_ns))
        super().write(topic, typename, msg, log_time_ns)


def write_session(
    path: Path,
    n: int = 5,
    *,
    aligned: bool = True,
    compressed: str | None = None,
    chunk_size: int = 4 * 1024 * 1024,
    seed: int = 0,
    stamps: list[int] | None = None,
    raw_tf: dict[int, tuple[tuple[float, float, float, float], tuple[float, float, float]]] | None = None,
) -> Written:
    """A small session: color, depth (mm, some zeros), camera infos, /tf poses, static tf, IMU, ground truth.

    ``stamps`` replaces frame i's stamp T0 + i * PERIOD_NS (header stamps and log times alike); ``raw_tf``
    writes frame i's /tf as the given quaternion (x, y, z, w) and translation instead of its pose."""
    from io import BytesIO

    from PIL import Image

    rng = np.random.default_rng(seed)
    out = Written()
    with CapturingWriter(path, out.messages, chunk_size=chunk_size, metadata={"device": {"name": "test"}}) as w:
        w.write_tf(T0, topics.BASE_FRAME, topics.COLOR_OPTICAL_FRAME, LINK_COLOR, static=True)
        w.write_tf(T0, topics.BASE_FRAME, topics.DEPTH_OPTICAL_FRAME, LINK_DEPTH, static=True)
        w.write_tf(T0, topics.BASE_FRAME, topics.IMU_OPTICAL_FRAME, LINK_IMU, static=True)
        out.grid_height = rng.uniform(-0.2, 1.0, (10, 12)).astype(np.float32)
        out.grid_classes = rng.integers(0, 5, (10, 12), dtype=np.uint8)
        w.write_ground_truth_grid(T0, out.grid_height, out.grid_classes, 0.05, (-0.25, -0.3))
        for i in range(n):
            ns = stamps[i] if stamps is not None else T0 + i * PERIOD_NS
            rgb = rng.integers(0, 256, (H, W, 3), dtype=np.uint8)
            mm = rng.integers(300, 5000, (H, W), dtype=np.uint16)
            mm[rng.random((H, W)) < 0.1] = 0
            pose = RigidTransform(rot_z(0.1 * i), np.array([0.2 * i, -0.1 * i, 0.5]))
            for k in range(3):
                s = ImuSample(ns - PERIOD_NS + (k + 1) * PERIOD_NS // 3, rng.normal(size=3), rng.normal(size=3))
                w.write_imu(s)
                out.imu.append(s)
            if raw_tf is not None and i in raw_tf:
                tr = m.transform_stamped_msg(ns, topics.MAP_FRAME, topics.BASE_FRAME, pose)
                q, xyz = raw_tf[i]
                tr.transform.rotation.x, tr.transform.rotation.y, tr.transform.rotation.z, tr.transform.rotation.w = q
                tr.transform.translation.x, tr.transform.translation.y, tr.transform.translation.z = xyz
                w.write(topics.TF, m.TF_MESSAGE, m.tf_message([tr]), ns)
            else:
                w.write_tf(ns, topics.MAP_FRAME, topics.BASE_FRAME, pose)
            w.write_camera_info(topics.COLOR_INFO, ns, topics.COLOR_OPTICAL_FRAME, COLOR_K)
            if compressed:
                buf = BytesIO()
                Image.fromarray(rgb).save(buf, format=compressed.upper())
                w.write_color_compressed(ns, buf.getvalue(), compressed)
            else:
                w.write_color(ns, rgb)
            info = topics.ALIGNED_DEPTH_INFO if aligned else topics.DEPTH_INFO
            frame = topics.COLOR_OPTICAL_FRAME if aligned else topics.DEPTH_OPTICAL_FRAME
            w.write_camera_info(info, ns, frame, COLOR_K if aligned else DEPTH_K)
            w.write_depth(ns, mm, aligned=aligned)
            cls = rng.integers(0, 5, (H, W), dtype=np.uint8)
            inst = rng.integers(0, 7, (H, W), dtype=np.uint16)
            w.write_ground_truth_frame(ns, cls, inst)
            w.flush()
            out.stamps.append(ns)
            out.color.append(rgb)
            out.depth_mm.append(mm)
            out.map_link.append(pose.matrix)
            out.gt_class.append(cls)
            out.gt_instance.append(inst)
    return out


def semcli_exit(*args: str) -> int:
    """Run the console script's entry point in-process with ``args``; its exit status."""
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(sys, "argv", ["semcli", *args])
        try:
            main()
        except SystemExit as exc:
            return int(exc.code or 0)
    return 0


def semcli_run(capsys: pytest.CaptureFixture[str], *args: str) -> tuple[int, str, str]:
    """(exit status, stdout, stderr) of the console script run in-process with ``args``."""
    capsys.readouterr()
    code = semcli_exit(*args)
    out = capsys.readouterr()
    return code, out.out, out.err


def write_rosbag2(path: Path, messages: list[tuple[str, str, Any, int]], storage: StoragePlugin) -> None:
    """Messages (e.g. a session's) as a rosbag2 folder (CDR), in sqlite3 or mcap storage."""
    store = m.typestore()
    with Ros2Writer(path, version=9, storage_plugin=storage) as w:
        conns: dict[str, Any] = {}
        for topic, typ, msg, t in messages:
            if topic not in conns:
                conns[topic] = w.add_connection(topic, typ, typestore=store)
            w.write(conns[topic], t, store.serialize_cdr(msg, typ))


def write_ros1(path: Path, written: Written, *, stray_bytes: bytes = b"") -> None:
    """The session's messages as a ROS 1 bag; ``stray_bytes`` are appended to every Image (librealsense quirk)."""
    store, noetic = m.typestore(), get_typestore(Stores.ROS1_NOETIC)
    noetic.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms", m.TF_MESSAGE))
    with Ros1Writer(path) as w:
        conns: dict[str, Any] = {}
        for topic, typ, msg, t in written.messages:
            if topic not in conns:
                conns[topic] = w.add_connection(topic, typ, typestore=noetic)
            data = bytes(store.cdr_to_ros1(store.serialize_cdr(msg, typ), typ))
            w.write(conns[topic], t, data + (stray_bytes if typ == m.IMAGE else b""))


def readme_bag_pose(repo_root: Path) -> dict[str, float]:
    """The static pose (height, pitch_deg, roll_deg) of the README's build-map command for the shared D435 bag."""
    text = (repo_root / "README.md").read_text()
    command = re.search(r"build-map \.\./shared/data/realsense/single_depth_color_640x480\.bag[^\n]*\n[^\n]*", text)
    assert command is not None, "the README's bag example is missing"
    return {k: float(v) for k, v in re.findall(r"pose\.(\w+)=(-?[\d.]+)", command.group(0))}
