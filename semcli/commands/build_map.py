"""`semcli build-map`: a recorded session → the semantic elevation map, its pictures, timing and accuracy reports;
several sessions (or folders of them) → one map folder each, mapped in parallel, and one summary table, or
with --merge one map of them all."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import typer
from rich.console import Console

from semcli.atomic import output_folder
from semcli.config import REPO_ROOT, BuildMapConfig, load_build_map_config, merge, parse_override
from semcli.errors import InputError

SAMPLE_SESSION = REPO_ROOT / "sample_data" / "session.mcap"

SESSIONS = typer.Argument(
    None,
    help="Sessions (MCAP, rosbag2 folder, ROS 1 / RealSense .bag) or folders of them; default: the sample.",
    show_default=False,
    metavar="SESSION",
)
SEGMENTER = typer.Option(None, "--segmenter", help="recorded (the session's labels) or model (default: config).")
MODEL = typer.Option(None, "--model", help="Checkpoint for --segmenter model (default: sample_data/segmenter.pt).")
CONFIG = typer.Option(None, "--config", help="YAML overriding configs/build_map.yaml (only the keys it names).")
OUT = typer.Option(None, "--out", help="Output folder (default: out/<session name>; several sessions: out/).")
PLY = typer.Option(False, "--ply", help="Also write each frame's semantic point cloud to OUT/clouds/*.ply.")
POSE = typer.Option(None, "--pose", help="Pose source: tf, static (pose.height/pitch_deg/roll_deg) or imu.")
MAX_FRAMES = typer.Option(None, "--max-frames", min=1, help="Map at most this many frames.")
SET = typer.Option(None, "--set", help="Override one config value, e.g. --set pose.height=0.8 (repeatable).")
QUIET = typer.Option(False, "--quiet", "-q", help="No progress bar or tables.")
STRICT = typer.Option(False, "--strict", help="Warnings are errors: stop at the first one with exit status 1.")
JOBS = typer.Option(1, "--jobs", "-j", min=1, help="Map several sessions in this many worker processes.")
RAY = typer.Option(None, "--ray", help="Map the sessions as tasks on the Ray cluster at ADDRESS (semcli[ray]).")
MERGE = typer.Option(
    False,
    "--merge",
    help="Fuse the sessions (one map frame), in the order given, into one map in OUT (default out/merged).",
)


def _overrides(
    segmenter: str | None,
    model: Path | None,
    pose: str | None,
    max_frames: int | None,
    sets: list[str],
    strict: bool = False,
) -> dict[str, Any]:
    """The command-line options as config overrides, so they are validated like the file."""
    out: dict[str, Any] = {}
    for text in sets:
        out = merge(out, parse_override(text))
    direct = {
        ("segmenter", "kind"): segmenter,
        ("segmenter", "model"): str(model) if model is not None else None,
        ("pose", "source"): pose,
        ("frames", "max"): max_frames,
        ("checks", "strict"): True if strict else None,
    }
    for (section, key), value in direct.items():
        if value is not None:
            out = merge(out, {section: {key: value}})
    return out


def command(
    sessions: list[Path] | None = SESSIONS,
    segmenter: str | None = SEGMENTER,
    model: Path | None = MODEL,
    config: Path | None = CONFIG,
    out: Path | None = OUT,
    ply: bool = PLY,
    pose: str | None = POSE,
    max_frames: int | None = MAX_FRAMES,
    set_: list[str] | None = SET,
    quiet: bool = QUIET,
    strict: bool = STRICT,
    jobs: int = JOBS,
    ray: str | None = RAY,
    merge_: bool = MERGE,
) -> None:
    """Build the semantic elevation map of a session (default: the shipped sample session), or of several
    sessions into OUT/<session name>/ each (--jobs N worker processes or --ray ADDRESS), with one summary table,
    or (--merge) of several sessions in one map frame fused into one map in OUT."""
    # The pipeline (numba kernels, rasterio, matplotlib) is imported here so that `semcli --help` stays fast.
    from semcli.pipeline.batch import expand_sessions, is_session
    from semcli.pipeline.build import map_session
    from semcli.pipeline.report import summary_table
    from semcli.pipeline.timing import timing_table

    console = Console()
    if not sessions:
        if not SAMPLE_SESSION.exists():
            raise InputError(f"{SAMPLE_SESSION}: the sample session is missing (make sample-data creates it)")
        sessions = [SAMPLE_SESSION]
    cfg = load_build_map_config(config, _overrides(segmenter, model, pose, max_frames, set_ or [], strict))
    if merge_:
        _merged(expand_sessions(sessions), cfg, out or Path("out") / "merged", config, ply, jobs, ray, console, quiet)
        return
    if len(sessions) > 1 or ray is not None or (sessions[0].is_dir() and not is_session(sessions[0])):
        _batch(expand_sessions(sessions), cfg, out or Path("out"), config, ply, jobs, ray, console, quiet)
        return
    session = sessions[0]
    if not session.exists():
        raise InputError(f"{session}: session not found")
    out = output_folder(out if out is not None else Path("out") / session.stem, create=False)
    built = map_session(session, cfg, out, config_file=config, ply=ply, console=None if quiet else console)
    if not quiet:
        console.print(timing_table(built.timing))
        console.print(summary_table(built.report))
    console.print(
        f"wrote {out}/ (map.tif, classes.tif, traversability.tif, {built.report['map_file']['name']}, map.mcap, "
        "navigation.pgm/.yaml, pictures, timing.json, report.json)"
    )


def _batch(
    sessions: list[Path],
    cfg: BuildMapConfig,
    out: Path,
    config: Path | None,
    ply: bool,
    jobs: int,
    ray: str | None,
    console: Console,
    quiet: bool,
) -> None:
    """Map every session into OUT/<stem>/, print one table and write OUT/batch.json; exit 1 if any failed."""
    from semcli.atomic import write_json
    from semcli.pipeline.batch import SessionJob, SessionOutcome, batch_summary, batch_table, run_local, run_ray

    root = output_folder(out)
    tasks = [SessionJob(s, output_folder(root / s.stem, create=False), cfg, config, ply) for s in sessions]

    def done(o: SessionOutcome) -> None:
        if not quiet:
            console.print(f"{'mapped' if o.ok else 'FAILED'} {o.session} ({o.seconds:.1f} s)", highlight=False)

    outcomes = run_ray(tasks, ray, done) if ray is not None else run_local(tasks, jobs, done)
    write_json(root / "batch.json", batch_summary(outcomes))
    if not quiet:
        console.print(batch_table(outcomes))
    failed = sum(not o.ok for o in outcomes)
    console.print(f"wrote {root}/ ({len(outcomes) - failed} of {len(outcomes)} sessions mapped, batch.json)")
    if failed:
        raise typer.Exit(1)


def _merged(
    sessions: list[Path],
    cfg: BuildMapConfig,
    out: Path,
    config: Path | None,
    ply: bool,
    jobs: int,
    ray: str | None,
    console: Console,
    quiet: bool,
) -> None:
    """Fuse the sessions into one map in OUT and print its tables; --jobs N / --ray are refused (one run, in order)."""
    from semcli.pipeline.merge import merge_sessions, merged_table
    from semcli.pipeline.report import summary_table
    from semcli.pipeline.timing import timing_table

    if jobs > 1 or ray is not None:
        given = f"--jobs {jobs}" if jobs > 1 else "--ray"
        raise InputError(f"--merge fuses the sessions frame by frame in one process, in order: drop {given}")
    out = output_folder(out, create=False)
    built = merge_sessions(sessions, cfg, out, config_file=config, ply=ply, console=None if quiet else console)
    if not quiet:
        console.print(timing_table(built.timing))
        console.print(summary_table(built.report))
        console.print(merged_table(built.report))
    console.print(
        f"wrote {out}/ (one map of {len(sessions)} sessions: map.tif, classes.tif, map.npz, ..., report.json)"
    )
