"""`build-map A B ... --merge`: several sessions in one map frame fused into one map, as one run of the pipeline.

The sessions' frames, in the order given, stream through one run_pipeline call as if they were one recording:
one TiledMap placed at the first posed frame (the first session's, as a single run places it), one workspace
(the registration's knowledge of the map's offset), one visibility frame counter, one IMU pose; ``frames.step``
and ``frames.max`` select from the joined stream. Merging the halves of a recording therefore gives the map of
the whole recording bit for bit (tests/test_merge.py).

- One map frame. With ``pose.source: tf`` every session's poses must be in the same frame: /tf's ``map``, turned
  the same way (a session imported from an image folder records the rotation that took its world's up axis onto
  +z as ``import.map_from_world``). A session whose /tf does not reach the camera from ``map``, or whose world was
  turned differently, is an InputError naming both files and frames. Merging estimates and applies no rotation:
  the shared frame, z up, is the merged map's. With ``static`` or ``imu`` the pose source defines the frame (the
  camera at ``pose.height``, yaw 0), the same for every session: the sessions overlay where their cameras stood.
- Gravity: each session's first frames are checked as a single run checks its own (a map-not-gravity-aligned
  warning names the session; report.json's ``checks.gravity`` is the first session's); the run's other checks
  (frames without points, implausible heights) judge the merged run.
- Ground truth: the first session's grid (the scene the map is placed in) scores the merged map; a later session
  with a different grid is a warning, its grid is not used.
- report.json's ``merged`` lists each session with its frames (in the session, read, through the stages, mapped),
  points fused and the warnings raised while it was opened and mapped, and the totals; warnings of the run's own
  checks count in the totals only.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterator, Sequence
from contextlib import ExitStack
from dataclasses import dataclass, field
from itertools import islice
from pathlib import Path
from typing import Any

import numpy as np
from rich import box
from rich.console import Console
from rich.table import Table

from semcli import notices
from semcli.atomic import output_set
from semcli.config import BuildMapConfig, FramesConfig
from semcli.errors import InputError
from semcli.frame import Frame, GridGroundTruth
from semcli.geometry import RigidTransform
from semcli.pipeline.build import OUTPUT_NAMES, BuiltMap, ply_writer, segmenter_of, write_map
from semcli.pipeline.checks import RunChecks
from semcli.pipeline.height import HeightMeasurements
from semcli.pipeline.report import score
from semcli.pipeline.run import run_pipeline
from semcli.pipeline.timing import machine_info, summarize
from semcli.session import topics
from semcli.session.checks import FrameChecks
from semcli.session.frames import Source, open_source


@dataclass(frozen=True)
class MapFrame:
    """The frame a session's poses are in: its name on /tf and the world rotation an import applied (JSON)."""

    name: str
    rotation: str | None = None

    def __str__(self) -> str:
        if self.rotation is None:
            return self.name
        r = np.asarray(json.loads(self.rotation), float)
        angle = math.degrees(math.acos(float(np.clip((np.trace(r) - 1) / 2, -1.0, 1.0))))
        return f"{self.name} (imported world turned {angle:.4g}° to z-up)"


def map_frame(source: Source) -> MapFrame:
    """The map frame of ``source``'s /tf poses: ``map`` (where /tf reaches the camera from it) with the rotation
    ``record --from`` applied to an imported folder's world, else a name saying that /tf has none."""
    if not source.has_poses:
        return MapFrame(f"none (/tf does not connect {topics.MAP_FRAME} to {source.color_frame})")
    return MapFrame(topics.MAP_FRAME, source.metadata.get("import", {}).get("map_from_world"))


def check_map_frames(sessions: Sequence[Path], sources: Sequence[Source]) -> list[MapFrame]:
    """Each session's map frame; an InputError naming both files and frames at the first that differs from the
    first session's."""
    frames = [map_frame(s) for s in sources]
    for path, frame in zip(sessions[1:], frames[1:], strict=True):
        if frame != frames[0]:
            raise InputError(
                f"{path}: map frame {frame} differs from {sessions[0]}'s map frame {frames[0]}; "
                "--merge needs sessions in one map frame"
            )
    return frames


def same_grid(a: GridGroundTruth, b: GridGroundTruth) -> bool:
    """True when two ground-truth grids are the same scene: equal arrays, resolution and origin."""
    return (
        a.resolution == b.resolution
        and tuple(a.origin_xy) == tuple(b.origin_xy)
        and np.array_equal(a.height, b.height, equal_nan=True)
        and np.array_equal(a.classes, b.classes)
    )


@dataclass
class _Tally:
    """Per-session counts gathered while the joined stream runs (session k of ``n``)."""

    notes: notices.Notices
    n: int
    current: int = -1
    """The session of the frame the run is at."""
    read: list[int] = field(init=False)
    warnings: list[int] = field(init=False)
    processed_by: list[int] = field(default_factory=list)
    """The session of each frame that went through the stages, in order."""
    _mark: int = 0
    _open: int = -1

    def __post_init__(self) -> None:
        self.read, self.warnings = [0] * self.n, [0] * self.n

    def raised(self) -> int:
        """Warnings raised so far in the run."""
        return sum(self.notes.counts.values())

    def begin(self, k: int) -> None:
        """Session ``k``'s frames start: the warnings since the last mark belong to the session open until now."""
        self.end()
        self._open, self._mark = k, self.raised()

    def end(self) -> None:
        """Close the open session's warning count."""
        if self._open >= 0:
            self.warnings[self._open] += self.raised() - self._mark
        self._open = -1


def _session_frames(k: int, source: Source, tally: _Tally) -> Iterator[Frame]:
    """Session ``k``'s checked frames; the warnings raised from its first frame on are counted as its own."""
    tally.begin(k)
    yield from map(FrameChecks(source), source.frames())


def _joined(sources: Sequence[Source], frames: FramesConfig, tally: _Tally) -> Iterator[Frame]:
    """Every ``step``-th frame of the sessions one after the other, at most ``max`` (run.py's selection applied to
    the joined stream), noting the session of each."""
    tagged = ((k, f) for k, source in enumerate(sources) for f in _session_frames(k, source, tally))
    stop = None if frames.max is None else frames.max * frames.step
    for k, frame in islice(tagged, 0, stop, frames.step):
        tally.current = k
        tally.read[k] += 1
        yield frame


def merge_sessions(
    sessions: Sequence[Path],
    cfg: BuildMapConfig,
    out: Path,
    *,
    config_file: Path | None = None,
    ply: bool = False,
    console: Console | None = None,
) -> BuiltMap:
    """Fuse ``sessions`` (in this order, one map frame) into one map and write its outputs into ``out``, as
    build.map_session does for one session (a staging folder that replaces ``out`` at the end)."""
    with (
        notices.collecting(strict=cfg.checks.strict) as notes,
        output_set(out, OUTPUT_NAMES) as stage,
        ExitStack() as stack,
    ):
        sources = [stack.enter_context(open_source(s)) for s in sessions]
        frames = check_map_frames(sessions, sources) if cfg.pose.source == "tf" else None
        return _merge_into(
            sessions, sources, frames, cfg, stage, notes, config_file=config_file, ply=ply, console=console
        )


def _merge_into(
    sessions: Sequence[Path],
    sources: Sequence[Source],
    frames: list[MapFrame] | None,
    cfg: BuildMapConfig,
    out: Path,
    notes: notices.Notices,
    *,
    config_file: Path | None,
    ply: bool,
    console: Console | None,
) -> BuiltMap:
    """The run of :func:`merge_sessions`, writing into the staging folder ``out``."""
    label = " + ".join(str(s) for s in sessions)
    tally = _Tally(notes, len(sessions))
    for k, source in enumerate(sources):
        tally.begin(k)
        for code, message in source.notices:
            notices.warn(code, message)
    tally.end()
    ckpt, seg = segmenter_of(cfg, label)
    checks = RunChecks(cfg, label, gravity=False)
    each = [RunChecks(cfg, str(s)) for s in sessions]  # the gravity check, on each session's first frames
    on_cloud = None
    if ply:  # frame numbers restart in each session: the file names say which
        on_cloud = ply_writer(
            cfg, out, lambda frame: f"{tally.current}_{sessions[tally.current].stem}_frame_{frame.index:06d}.ply"
        )

    def on_frame(frame: Frame, pose: RigidTransform, meas: HeightMeasurements) -> None:
        checks.frame(frame, pose, meas)
        each[tally.current].frame(frame, pose, meas)
        tally.processed_by.append(tally.current)

    total = sum(len(s) for s in sources)
    step, limit = cfg.frames.step, cfg.frames.max
    expected = min(-(-total // step), limit or total)
    result = run_pipeline(
        _joined(sources, cfg.frames, tally),
        cfg.model_copy(update={"frames": FramesConfig()}),  # the joined stream is selected already
        seg,
        total_frames=expected,
        session=label,
        console=console,
        on_cloud=on_cloud,
        needs_color=ckpt is not None,
        on_frame=on_frame,
    )
    tally.end()
    checked = checks.finish(result.emap, len(result.durations_ns), result.points)
    gravity = []
    for k, c in enumerate(each):
        tally.begin(k)
        found = c.check_gravity()
        gravity.append(None if found is None else {"from": found[0], "angle_deg": found[1]})
        tally.end()
    checked["gravity"] = gravity[0]  # the map frame is placed by the first session
    truth = sources[0].ground_truth_grid
    for k, source in enumerate(sources[1:], start=1):
        grid = source.ground_truth_grid
        if truth is not None and grid is not None and not same_grid(truth, grid):
            tally.begin(k)
            notices.warn(
                "merge-ground-truth-differs",
                f"{sessions[k]}: its ground-truth grid differs from {sessions[0]}'s; the merged map is scored "
                "against the first session's only",
            )
            tally.end()
    classes = result.classes()
    timing = summarize(result.durations_ns, machine_info(), read_ns=result.read_ns)
    accuracy, gt_grids = score(result, cfg, classes, truth, sources[0].metadata)
    per_session = _per_session(sessions, sources, frames, tally, result.frame_points, gravity)
    inputs = {"session": label, "sessions": [str(s) for s in sessions], "session_metadata": sources[0].metadata}
    inputs |= {"map_frame": None if frames is None else str(frames[0]), "ground_truth_from": str(sessions[0])}
    inputs |= {"frames_in_session": total, "config_file": str(config_file) if config_file else None}
    inputs |= {"segmenter": cfg.segmenter.kind, "model": str(ckpt) if ckpt else None}
    if truth is None:
        inputs["ground_truth_from"] = None
    totals = {
        "frames_in_sessions": total,
        "frames_read": result.frames_read,
        "frames_processed": len(result.durations_ns),
        "frames_mapped": result.frames_mapped,
        "points_fused": result.points,
        "warnings": tally.raised(),
        "run_warnings": tally.raised() - sum(tally.warnings),
    }
    merged = {"merged": {"sessions": per_session, "totals": totals}}
    return write_map(out, cfg, notes, result, classes, inputs, checked, accuracy, gt_grids, timing, merged)


def _per_session(
    sessions: Sequence[Path],
    sources: Sequence[Source],
    frames: list[MapFrame] | None,
    tally: _Tally,
    frame_points: np.ndarray,
    gravity: list[dict[str, Any] | None],
) -> list[dict[str, Any]]:
    """report.json's entry of each merged session: what it is and what it gave."""
    by = np.asarray(tally.processed_by, np.int64)
    out = []
    for k, (path, source) in enumerate(zip(sessions, sources, strict=True)):
        points = frame_points[by == k]
        out.append(
            {
                "session": str(path),
                "map_frame": None if frames is None else str(frames[k]),
                "frames": {
                    "in_session": len(source),
                    "read": tally.read[k],
                    "processed": len(points),
                    "mapped": int(np.count_nonzero(points)),
                },
                "points_fused": int(points.sum()),
                "warnings": tally.warnings[k],
                "recording_warnings": source.warnings,
                "recovered": source.recovered,
                "gravity": gravity[k],
                "has_ground_truth_grid": source.ground_truth_grid is not None,
            }
        )
    return out


def merged_table(report: dict[str, Any]) -> Table:
    """One row per merged session (frames mapped / read, points fused, warnings) and the totals."""
    table = Table(title="Merged sessions", title_justify="left", box=box.SIMPLE_HEAD)
    table.add_column("session", overflow="fold", min_width=8)
    for name in ("frames", "points fused", "warnings"):
        table.add_column(name, justify="right", no_wrap=True)
    merged = report["merged"]
    for s in merged["sessions"]:
        fr = s["frames"]
        table.add_row(
            Path(s["session"]).name, f"{fr['mapped']}/{fr['read']}", f"{s['points_fused']:,}", str(s["warnings"])
        )
    t = merged["totals"]
    table.add_section()
    table.add_row("all", f"{t['frames_mapped']}/{t['frames_read']}", f"{t['points_fused']:,}", str(t["warnings"]))
    return table
