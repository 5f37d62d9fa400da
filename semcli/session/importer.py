"""`record --from FILE`: convert a recording made elsewhere into the session format, frame-synchronised.

RealSense SDK .bag/.db3 files and realsense-ros ROS 1 / rosbag2 recordings are read through the source
stage (:func:`semcli.session.frames.open_source`, which pairs depth with color by frame number or nearest
timestamp); each pair is written like a live recording (same topics, camera infos, /tf_static), atomically,
with the IMU samples the source gives in the color optical frame (the session's IMU frame is then the color
frame; how its rotation was known is kept in the ``import`` metadata as ``imu_extrinsics``).

RGB-D image folders (TUM RGB-D, 3DMatch / 7-Scenes; :mod:`semcli.session.folders`) become the same session:
color, depth in millimetres aligned to color, camera infos and each frame's pose on /tf as map -> camera_link,
the world turned z-up first where ``up`` asks (:mod:`semcli.session.gravity`).
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

import semcli
from semcli.errors import InputError
from semcli.geometry import RigidTransform
from semcli.session import folders, gravity
from semcli.session.frames import Pairing, open_source
from semcli.session.images import depth_millimetres
from semcli.session.recorder import SessionFrameWriter
from semcli.session.writer import SessionWriter

UP_AUTO_FRAMES = 5
"""``--up auto`` fits the floor to the depth of this many first posed frames."""


@dataclass(frozen=True)
class ImportReport:
    """What an import wrote, and how the source's depth and color frames were paired."""

    source: Path
    out: Path
    frames: int
    imu_samples: int
    pairing: Pairing
    aligned: bool

    def line(self) -> str:
        """The one-line summary printed after an import."""
        p = self.pairing
        return (
            f"{self.source} -> {self.out}: {self.frames} frames ({p.pairs} pairs by {p.method}; dropped "
            f"{p.depth_without_color} depth without color, {p.color_unused} unused color), {self.imu_samples} IMU "
            f"samples, {'aligned' if self.aligned else 'raw'} depth"
        )


def import_recording(src: Path, out: Path, *, compress: str = "none") -> ImportReport:
    """Convert ``src`` into the session ``out`` (written beside it and renamed into place when complete)."""
    frames = imu = 0
    with open_source(src) as source:
        if source.streams.color is None:
            raise InputError(f"{src}: no color stream (a session needs color and depth)")
        pairing = json.dumps(asdict(source.pairing))
        note = {"source": str(src), "pairing": pairing}
        if source.imu_extrinsics is not None:
            note["imu_extrinsics"] = source.imu_extrinsics
        metadata = {**source.metadata, "import": note}
        with SessionWriter(out, metadata=metadata, atomic=True) as writer:
            fw: SessionFrameWriter | None = None
            for frame in source.frames():
                if frame.color is None:
                    continue  # a depth frame without a color partner: reported as dropped
                if fw is None:
                    fw = SessionFrameWriter(
                        writer,
                        frame.color_intrinsics,
                        frame.depth_intrinsics,
                        frame.depth_to_color,
                        None,  # the source yields IMU samples in the color optical frame
                        aligned=frame.aligned,
                        compress=compress,
                    )
                    fw.write_static(frame.stamp_ns)
                if frame.pose is not None:
                    fw.write_pose(frame.stamp_ns, frame.pose)
                fw.write_imu(frame.imu)
                fw.write_pair(frame.stamp_ns, frame.color, frame.stamp_ns, depth_millimetres(frame.depth))
                frames += 1
                imu += len(frame.imu)
            if frames == 0:
                raise InputError(f"{src}: no depth frame has a color frame to pair with")
        return ImportReport(src, out, frames, imu, source.pairing, source.aligned)


@dataclass(frozen=True)
class FolderImportReport:
    """What a folder import wrote: the folder as read, the frames written and the world rotation applied."""

    out: Path
    folder: folders.FolderRecording
    frames: int
    up: str
    floor: gravity.FloorEstimate | None

    def line(self) -> str:
        """The one-line summary printed after an import."""
        f = self.folder
        k = f.intrinsics
        poses = "poses on /tf" if f.has_poses else "no poses (map with --pose static)"
        return (
            f"{f.path} -> {self.out}: {f.layout} folder, {self.frames} frames, {poses}, "
            f"intrinsics {f.intrinsics_source} (fx {k.fx:g} fy {k.fy:g} cx {k.cx:g} cy {k.cy:g}), "
            f"depth {f.depth_scale:g} per metre, up {self.up}"
        )

    def warnings(self) -> list[str]:
        """Frames or stamps left out, one line each (empty when nothing was)."""
        return [f"{n} {what} left out" for what, n in self.folder.dropped.items() if n]

    def up_line(self) -> str | None:
        """What ``--up auto`` found, or None for a named axis."""
        e = self.floor
        if e is None:
            return None
        n = ", ".join(f"{x:+.4f}" for x in e.normal)
        return (
            f"--up auto: floor normal ({n}) in the world from {e.inliers} of {e.points} depth points of the first "
            f"{min(UP_AUTO_FRAMES, self.frames)} frames, {e.tilt_deg:.2f}° from +z; the world is rotated by "
            f"{e.tilt_deg:.2f}° to make it +z"
        )


def _world_rotation(rec: folders.FolderRecording, up: str) -> tuple[np.ndarray, gravity.FloorEstimate | None]:
    """R_map_world for ``up`` (and the floor fit behind ``auto``)."""
    if up == "z":
        return np.eye(3), None
    if not rec.has_poses:
        raise InputError(f"{rec.path}: --up {up} needs camera poses, and the folder has none")
    if up != "auto":
        return gravity.up_rotation(up), None
    posed = [(f, f.pose) for f in rec.frames[:UP_AUTO_FRAMES] if f.pose is not None]
    depths = [folders.load_frame(rec, f)[1].astype(np.float32) / 1000.0 for f, _ in posed]
    floor = gravity.estimate_floor(depths, [pose for _, pose in posed], rec.intrinsics)
    return gravity.rotation_onto_z(floor.normal), floor


def import_folder(
    src: Path,
    out: Path,
    *,
    intrinsics: str | None = None,
    up: str = "z",
    max_dt_s: float = folders.DEFAULT_MAX_DT_S,
    depth_scale: float | None = None,
    fps: float = 30.0,
    compress: str = "none",
) -> FolderImportReport:
    """Convert the RGB-D image folder ``src`` into the session ``out`` (written atomically)."""
    if up not in gravity.UP_AXES:
        raise InputError(f"--up: expected one of {', '.join(gravity.UP_AXES)}, got {up!r}")
    rec = folders.open_folder(src, intrinsics=intrinsics, max_dt_s=max_dt_s, depth_scale=depth_scale, fps=fps)
    rotation, floor = _world_rotation(rec, up)
    map_from_world = RigidTransform(rotation, np.zeros(3))
    metadata = {
        "recording": {"recorder": f"semcli {semcli.__version__}", "aligned": "true", "color_compression": compress},
        "import": {**rec.metadata(), "up": up, "map_from_world": json.dumps(rotation.tolist())},
    }
    with SessionWriter(out, metadata=metadata, atomic=True) as writer:
        k = rec.intrinsics
        fw = SessionFrameWriter(writer, k, k, RigidTransform.identity(), None, aligned=True, compress=compress)
        fw.write_static(rec.frames[0].stamp_ns)
        for frame in rec.frames:
            rgb, depth_mm = folders.load_frame(rec, frame)
            if frame.pose is not None:
                fw.write_pose(frame.stamp_ns, map_from_world.compose(frame.pose))
            fw.write_pair(frame.stamp_ns, rgb, frame.stamp_ns, depth_mm)
    return FolderImportReport(out, rec, len(rec.frames), up, floor)
