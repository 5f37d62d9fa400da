"""The staged mapping runner shared by build-map and the benchmarks: segment → cloud → height → fusion per frame.

Each stage's wall time is measured per frame (``time.perf_counter_ns``). Frames without a pose (no /tf
for them, a non-finite one, or no IMU sample yet with ``pose: imu``) are skipped and counted; a run in which
no frame had a pose is an InputError. The map grid is placed at the first posed frame (``map.center: auto``); the map is
tiled (tiles.py), unbounded unless ``map.size`` bounds it.
Every depth pixel read (at the cloud stride) is either fused into a cell or counted as dropped by reason
(DROP_REASONS), so the counts add up to the pixels read.
"""

from __future__ import annotations

import math
import time
from collections import Counter
from collections.abc import Callable, Iterable
from contextlib import nullcontext
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    ProgressColumn,
    Task,
    TextColumn,
    TimeRemainingColumn,
)
from rich.text import Text

from semcli.classes import NUM_CLASSES
from semcli.config import BuildMapConfig, FusionConfig, MapConfig, PoseConfig, SensorConfig
from semcli.errors import InputError
from semcli.frame import Frame
from semcli.geometry import RigidTransform
from semcli.pipeline.cloud import SemanticCloud, semantic_cloud
from semcli.pipeline.fusion import add_map_offset_variance, dynamic_lookup, fuse, refit_map_offset
from semcli.pipeline.grid import ElevationMap, GridGeometry
from semcli.pipeline.height import HeightMeasurements, compute_heights
from semcli.pipeline.pose import gravity_pose, static_pose
from semcli.pipeline.segment import RecordedSegmenter, Segmenter
from semcli.pipeline.tiles import TiledMap
from semcli.pipeline.timing import STAGES
from semcli.pipeline.workspace import Workspace
from semcli.segmentation.semantic import confusion

SKIP_NO_POSE = "no pose on /tf"
SKIP_NO_IMU = "no IMU sample yet"
SKIP_NO_COLOR = "no color image for the model segmenter"
SKIP_NO_LABELS = "no recorded labels"
SKIP_BAD_POSE = "non-finite pose"
DROP_DEPTH = "invalid_depth"
DROP_OUTSIDE = "outside_map"
DROP_NO_POSE = "no_valid_pose"
DROP_SKIPPED = "frame_skipped"
DROP_REASONS = {
    DROP_DEPTH: "depth 0, nan or outside [cloud.min_depth, cloud.max_depth] (unaligned: outside the color image)",
    DROP_OUTSIDE: "outside the map's bound (or a non-finite height)",
    DROP_NO_POSE: "valid depth in frames without a usable pose",
    DROP_SKIPPED: "valid depth in frames skipped for a missing color image or missing labels",
}
"""Why depth pixels did not reach the map: the keys of RunResult.dropped."""


def rotation_covariance(cfg: PoseConfig) -> np.ndarray:
    """Isotropic 3x3 covariance (rad²) of the pose rotation from ``pose.rotation_std_deg``."""
    return np.eye(3) * math.radians(cfg.rotation_std_deg) ** 2


def horizontal_view(pose: RigidTransform) -> np.ndarray:
    """Unit xy direction of the camera's optical axis in the map frame ((1, 0) when looking straight down)."""
    f = np.asarray(pose.rotation, float)[:2, 2]
    n = float(np.linalg.norm(f))
    return f / n if n > 1e-6 else np.array([1.0, 0.0])


PLACEMENT_SIZE = (12.0, 12.0)
"""The extent ``center: auto`` places an unbounded map's cell grid for (its cells are those of this box)."""


def map_geometry(cfg: MapConfig, first_pose: RigidTransform) -> GridGeometry:
    """The grid of ``cfg`` (``map.size``, or PLACEMENT_SIZE for an unbounded map: its cell (0, 0)); ``center: auto``
    puts the centre a quarter of the smaller side ahead of the first camera along its view. The origin is snapped
    to a multiple of the resolution."""
    res = cfg.resolution
    size = cfg.size if cfg.size is not None else PLACEMENT_SIZE
    cols, rows = (round(s / res) for s in size)
    if cfg.center == "auto":
        ahead = min(size) / 4
        centre = np.asarray(first_pose.translation, float)[:2] + ahead * horizontal_view(first_pose)
    else:
        centre = np.asarray(cfg.center, float)
    origin = np.round((centre - 0.5 * res * np.array([cols, rows])) / res) * res
    return GridGeometry(rows=rows, cols=cols, resolution=res, origin_xy=(float(origin[0]), float(origin[1])))


def new_map(cfg: MapConfig, first_pose: RigidTransform) -> TiledMap:
    """The run's tiled map: bounded to map_geometry's box when ``map.size`` is set, else unbounded on its cells."""
    geo = map_geometry(cfg, first_pose)
    return TiledMap.within(geo) if cfg.size is not None else TiledMap(geo.resolution, geo.origin_xy)


def depth_in_range(depth: np.ndarray, stride: int, min_depth: float, max_depth: float) -> int:
    """How many of every ``stride``-th depth pixel lie in [min_depth, max_depth] (the cloud stage's rule, nan
    excluded): the points a skipped frame would have given."""
    d = depth[::stride, ::stride]
    return int(np.count_nonzero((d >= np.float32(min_depth)) & (d <= np.float32(max_depth))))


def finite_pose(pose: RigidTransform) -> bool:
    """True when the pose's rotation and translation are finite (a nan pose would put nan heights in cells)."""
    return bool(np.isfinite(pose.rotation).all() and np.isfinite(pose.translation).all())


class PoseSource:
    """T_map_color per frame from the configured source (tf, static or imu)."""

    def __init__(self, cfg: PoseConfig) -> None:
        self.cfg = cfg
        self._static = static_pose(cfg.height, math.radians(cfg.pitch_deg), math.radians(cfg.roll_deg))
        self._last_imu_pose: RigidTransform | None = None

    def __call__(self, frame: Frame) -> tuple[RigidTransform | None, str]:
        """The frame's pose, or None and the reason it has none."""
        if self.cfg.source == "static":
            return self._static, ""
        if self.cfg.source == "tf":
            return frame.pose, SKIP_NO_POSE
        if frame.imu:
            self._last_imu_pose = gravity_pose(frame.imu, self.cfg.height)
        return self._last_imu_pose, SKIP_NO_IMU


@dataclass
class RunResult:
    """The fused map, per-frame stage durations and what happened to the frames."""

    tiles: TiledMap
    fusion: FusionConfig
    noise: SensorConfig
    durations_ns: np.ndarray
    """(frames through the stages, len(STAGES)) int64 wall time of each stage per frame."""
    read_ns: np.ndarray
    """(frames through the stages,) int64 time spent reading and decoding each of those frames (not a stage)."""
    frames_read: int
    frames_mapped: int
    """Frames that put at least one point into a cell (a frame may pass the stages and land wholly outside)."""
    skipped: dict[str, int]
    points: int
    """Height measurements that reached a cell over the run."""
    trajectory: np.ndarray
    """(frames through the stages, 3) camera positions in the map frame."""
    view_xy: np.ndarray
    """(frames through the stages, 2) horizontal viewing directions."""
    dropped: dict[str, int]
    """Depth pixels (at the cloud stride) that did not reach a cell, by reason (every key of DROP_REASONS)."""
    stamps_ns: np.ndarray
    """(frames through the stages,) stamp of each of those frames."""
    rotations: np.ndarray
    """(frames through the stages, 3, 3) R_map_color of each (with ``trajectory``, the camera poses)."""
    segmenter_confusion: np.ndarray = field(default_factory=lambda: np.zeros((NUM_CLASSES, NUM_CLASSES), np.int64))
    """(true, predicted) SemanticClass pixel counts of a model segmenter's class images against the recorded labels,
    over the mapped frames that have labels (all 0 with the recorded segmenter or without labels)."""
    frame_points: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    """(frames through the stages,) points each of those frames put into a cell (they sum to ``points``)."""

    @cached_property
    def emap(self) -> ElevationMap:
        """The map's dense view (tiles.TiledMap.dense), made when first asked for."""
        return self.tiles.dense()

    def classes(self) -> np.ndarray:
        """The class layer by this run's fusion rules (dominance, walkable merge, dynamic share and closing): the one
        build-map writes."""
        return self.emap.classes(
            self.fusion.class_dominance,
            merge_walkable=self.fusion.merge_walkable,
            dynamic=np.flatnonzero(dynamic_lookup(self.fusion.dynamic_classes, NUM_CLASSES)).tolist(),
            dynamic_share=self.fusion.dynamic_share,
            dynamic_closing=self.fusion.dynamic_closing,
        )


class _RateColumn(ProgressColumn):
    """Frames per second of the progress task."""

    def render(self, task: Task) -> Text:
        speed = task.finished_speed or task.speed
        return Text(f"{speed:5.1f} Hz" if speed else "  -- Hz", style="progress.data.speed")


def progress_bar(console: Console) -> Progress:
    """The run's progress bar: frames done / total, rate in Hz and time left."""
    return Progress(
        TextColumn("[bold]mapping"),
        BarColumn(),
        MofNCompleteColumn(),
        _RateColumn(),
        TextColumn("eta"),
        TimeRemainingColumn(),
        console=console,
        transient=False,
    )


def _expected(total_frames: int | None, cfg: BuildMapConfig) -> int | None:
    """How many frames the run will read (for the progress bar), when the source's length is known."""
    if total_frames is None:
        return None
    n = -(-total_frames // cfg.frames.step)
    return n if cfg.frames.max is None else min(n, cfg.frames.max)


def _unmappable(frame: Frame, segmenter: Segmenter, needs_color: bool) -> str:
    """Why a posed frame cannot go through the stages, "" when it can."""
    if needs_color and frame.color is None:
        return SKIP_NO_COLOR
    if isinstance(segmenter, RecordedSegmenter) and frame.ground_truth is None:
        return SKIP_NO_LABELS  # e.g. the last frame of a cut-off recording: its labels were lost
    return ""


def _selected(frames: Iterable[Frame], step: int, limit: int | None) -> Iterable[Frame]:
    taken = 0
    for k, frame in enumerate(frames):
        if limit is not None and taken >= limit:
            return
        if k % step == 0:
            taken += 1
            yield frame


def run_pipeline(
    frames: Iterable[Frame],
    cfg: BuildMapConfig,
    segmenter: Segmenter,
    *,
    total_frames: int | None = None,
    session: str = "the session",
    console: Console | None = None,
    on_cloud: Callable[[Frame, SemanticCloud], None] | None = None,
    needs_color: bool = False,
    on_frame: Callable[[Frame, RigidTransform, HeightMeasurements], None] | None = None,
) -> RunResult:
    """Map ``frames`` with ``cfg``: every selected frame through the four timed stages into one ElevationMap.

    ``console`` shows a progress bar; ``on_cloud`` receives each frame's cloud outside the timed stages (its
    arrays live in the run's workspace: copy what must outlive the call);
    ``needs_color`` (a model segmenter) skips and counts depth frames that came without a color image; the
    recorded segmenter skips and counts frames without recorded labels; ``on_frame`` receives each mapped
    frame with its pose and height measurements (workspace views, like the cloud), e.g. for the run's checks.
    """
    noise, fusion = cfg.sensor, cfg.fusion
    rot_cov = rotation_covariance(cfg.pose)
    trans_var = cfg.pose.translation_std_m**2
    poses = PoseSource(cfg.pose)
    c = cfg.cloud
    emap: TiledMap | None = None
    workspace = Workspace()  # the stages' per-frame arrays, allocated once for the run
    rows: list[list[int]] = []
    read_ns: list[int] = []
    frame_points: list[int] = []
    skipped: Counter[str] = Counter()
    trajectory: list[np.ndarray] = []
    views: list[np.ndarray] = []
    stamps: list[int] = []
    rotations: list[np.ndarray] = []
    read = points = contributed = 0
    segmenter_confusion = np.zeros((NUM_CLASSES, NUM_CLASSES), np.int64)
    dropped = dict.fromkeys(DROP_REASONS, 0)
    progress = progress_bar(console) if console is not None else None
    task = progress.add_task("map", total=_expected(total_frames, cfg)) if progress is not None else None
    clock = time.perf_counter_ns
    selected = iter(_selected(frames, cfg.frames.step, cfg.frames.max))
    with progress if progress is not None else nullcontext():
        while True:
            t_read = clock()
            frame = next(selected, None)
            t_read = clock() - t_read
            if frame is None:
                break
            read += 1
            if progress is not None and task is not None:
                progress.advance(task)
            pose, reason = poses(frame)
            if pose is not None and not finite_pose(pose):
                pose, reason = None, SKIP_BAD_POSE
            if pose is not None:
                reason = _unmappable(frame, segmenter, needs_color)
            if reason:
                pixels = frame.depth[:: c.stride, :: c.stride].size
                valid = depth_in_range(frame.depth, c.stride, c.min_depth, c.max_depth)
                skipped[reason] += 1
                dropped[DROP_NO_POSE if pose is None else DROP_SKIPPED] += valid
                dropped[DROP_DEPTH] += pixels - valid
                continue
            assert pose is not None
            if emap is None:
                emap = new_map(cfg.map, pose)
            t0 = clock()
            class_image = segmenter(frame, pose)
            t1 = clock()
            cloud = semantic_cloud(
                frame,
                class_image,
                stride=c.stride,
                min_depth=c.min_depth,
                max_depth=c.max_depth,
                min_incidence_deg=c.min_incidence_deg,
                workspace=workspace,
            )
            t2 = clock()
            meas = compute_heights(cloud, pose, rot_cov, noise, frame.depth_to_color, workspace, trans_var)
            t3 = clock()
            reached = fuse(emap, meas, fusion, workspace=workspace)
            t4 = clock()
            rows.append([t1 - t0, t2 - t1, t3 - t2, t4 - t3])
            read_ns.append(t_read)
            points += reached
            frame_points.append(reached)
            contributed += reached > 0
            truth = frame.ground_truth.class_image if frame.ground_truth is not None else None
            if reached and truth is not None and not isinstance(segmenter, RecordedSegmenter):
                segmenter_confusion += confusion(truth, class_image, NUM_CLASSES)
            dropped[DROP_DEPTH] += frame.depth[:: c.stride, :: c.stride].size - len(cloud)
            dropped[DROP_OUTSIDE] += len(meas) - reached
            trajectory.append(np.asarray(pose.translation, float))
            views.append(horizontal_view(pose))
            stamps.append(frame.stamp_ns)
            rotations.append(np.asarray(pose.rotation, float))
            if on_cloud is not None:
                on_cloud(frame, cloud)
            if on_frame is not None:
                on_frame(frame, pose, meas)
    if emap is None:
        if read == 0:
            raise InputError(f"{session}: no frames to map")
        hint = " (use --pose static or --pose imu)" if SKIP_NO_POSE in skipped else ""
        hint += " (use --segmenter model --model CKPT)" if SKIP_NO_LABELS in skipped else ""
        raise InputError(f"{session}: none of its {read} frames could be mapped ({', '.join(skipped)}){hint}")
    refit_map_offset(emap, fusion, workspace)
    add_map_offset_variance(emap, fusion, workspace)
    return RunResult(
        tiles=emap,
        fusion=fusion,
        noise=noise,
        durations_ns=np.asarray(rows, np.int64).reshape(-1, len(STAGES)),
        read_ns=np.asarray(read_ns, np.int64),
        frames_read=read,
        frames_mapped=contributed,
        skipped=dict(skipped),
        points=points,
        trajectory=np.asarray(trajectory, float).reshape(-1, 3),
        view_xy=np.asarray(views, float).reshape(-1, 2),
        stamps_ns=np.asarray(stamps, np.int64),
        rotations=np.asarray(rotations, float).reshape(-1, 3, 3),
        dropped=dropped,
        segmenter_confusion=segmenter_confusion,
        frame_points=np.asarray(frame_points, np.int64),
    )
