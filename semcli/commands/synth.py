"""`semcli synth`: a synthetic D455 session (--out) or a COCO instance segmentation data set (--dataset)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console

from semcli.errors import InputError

SCENES = ("stairs", "random", "walk")
MOUNTS = ("handheld", "robot")
COLOR_FORMATS = ("jpeg", "raw")
DEPTH_NOISES = ("ideal", "stereo")
DEPTH_STREAMS = ("aligned", "raw")
DEFAULT_SPLIT = (500, 150, 150)


def parse_split(text: str | None, frames: int | None) -> tuple[int, int, int]:
    """Image counts per split from "train,val,test"; without one, ``frames`` shared 500:150:150 (default 800)."""
    if text is None:
        if frames is None:
            return DEFAULT_SPLIT
        val = test = round(frames * DEFAULT_SPLIT[1] / sum(DEFAULT_SPLIT))
        return frames - val - test, val, test
    try:
        parts = tuple(int(p) for p in text.split(","))
    except ValueError:
        parts = ()
    if len(parts) != 3 or min(parts) < 0 or sum(parts) == 0:
        raise typer.BadParameter(f"expected three counts 'train,val,test', got {text!r}", param_hint="--split")
    if frames is not None and sum(parts) != frames:
        raise typer.BadParameter(f"split {text} sums to {sum(parts)}, not --frames {frames}", param_hint="--split")
    return parts  # type: ignore[return-value]


def _choice(value: str, allowed: tuple[str, ...], option: str) -> str:
    if value not in allowed:
        raise typer.BadParameter(f"{value!r} is not one of {', '.join(allowed)}", param_hint=option)
    return value


def command(
    out: Annotated[Path | None, typer.Option("--out", "-o", help="Write a session (MCAP) here.")] = None,
    dataset: Annotated[Path | None, typer.Option("--dataset", help="Write a COCO data set into this folder.")] = None,
    seed: Annotated[int, typer.Option("--seed", help="Random seed: the same seed gives the same bytes.")] = 0,
    frames: Annotated[
        int | None,
        typer.Option("--frames", help="Frames (session, default 60; walk: the whole walk) or images (data set)."),
    ] = None,
    fps: Annotated[float, typer.Option("--fps", help="Session frame rate.")] = 15.0,
    scene: Annotated[
        str,
        typer.Option("--scene", help="stairs (fixed staircase ahead), random, or walk (a 100 m walk through rooms)."),
    ] = "stairs",
    mount: Annotated[str, typer.Option("--mount", help="handheld (about 1.3 m) or robot (about 0.6 m).")] = "handheld",
    split: Annotated[str | None, typer.Option("--split", help="Data set images per split: train,val,test.")] = None,
    width: Annotated[int, typer.Option("--width", help="Image width (87 degree HFOV at any size).")] = 848,
    height: Annotated[int, typer.Option("--height", help="Image height.")] = 480,
    riser: Annotated[float, typer.Option("--riser", help="Stair riser height (m), --scene stairs.")] = 0.15,
    tread: Annotated[float, typer.Option("--tread", help="Stair tread depth (m), --scene stairs.")] = 0.30,
    steps: Annotated[int, typer.Option("--steps", help="Number of steps, --scene stairs.")] = 8,
    grid_resolution: Annotated[
        float, typer.Option("--grid-resolution", help="Cell size (m) of the ground-truth grids.")
    ] = 0.02,
    color: Annotated[
        str, typer.Option("--color", help="Session color: jpeg (CompressedImage) or raw (rgb8).")
    ] = "jpeg",
    domain: Annotated[
        str,
        typer.Option(
            "--domain",
            help="Data set randomisation: wide (shape, material, light, camera and sensor), close (its scenes seen "
            "from close beside doors and staircase sides) or basic (the first generator, the smoke-test "
            "checkpoint's data).",
        ),
    ] = "wide",
    depth_noise: Annotated[
        str,
        typer.Option(
            "--depth-noise",
            help="ideal (independent per-pixel disparity noise) or stereo (correlated noise, flying pixels, holes).",
        ),
    ] = "ideal",
    depth_stream: Annotated[
        str,
        typer.Option(
            "--depth-stream",
            help="aligned (depth registered to color) or raw (the depth camera's own view, registered by the map).",
        ),
    ] = "aligned",
    pose_rotation_std: Annotated[
        float, typer.Option("--pose-rotation-std", help="Std (degrees) of the published /tf rotation error.")
    ] = 0.0,
    pose_translation_std: Annotated[
        float, typer.Option("--pose-translation-std", help="Std (m) of the published /tf translation error.")
    ] = 0.0,
    pose_drift: Annotated[
        float, typer.Option("--pose-drift", help="Correlation time (s) of the pose error random walk; 0: per frame.")
    ] = 0.0,
) -> None:
    """Render synthetic D455 sessions or COCO data sets with exact ground truth (open3d ray casting)."""
    from semcli.synth.dataset import DOMAINS, DatasetSpec, write_dataset
    from semcli.synth.noise import STEREO_NOISE, DepthNoise, PoseError
    from semcli.synth.session import SessionSpec, write_session

    if (out is None) == (dataset is None):
        raise typer.BadParameter("give exactly one of --out SESSION.mcap or --dataset DIR")
    if frames is not None and frames < 1:
        raise typer.BadParameter("must be at least 1", param_hint="--frames")
    if width < 16 or height < 16:
        raise typer.BadParameter("image size must be at least 16x16", param_hint="--width/--height")
    if out is not None and out.is_dir():
        raise InputError(f"{out}: is a folder; --out takes the session file to write (e.g. {out / 'session.mcap'})")
    if dataset is not None and dataset.exists() and not dataset.is_dir():
        raise InputError(f"{dataset}: exists and is not a folder; --dataset takes the folder to write")
    console = Console(stderr=True)
    if dataset is not None:
        spec = DatasetSpec(
            seed=seed,
            split=parse_split(split, frames),
            width=width,
            height=height,
            domain=_choice(domain, DOMAINS, "--domain"),
        )
        counts = write_dataset(dataset, spec)
        console.print(f"wrote {dataset}: " + ", ".join(f"{n} {k}" for k, n in counts.items()) + " images")
        return
    assert out is not None
    if min(fps, riser, tread, grid_resolution) <= 0 or steps < 1:
        raise typer.BadParameter("--fps, --riser, --tread, --steps and --grid-resolution must be positive")
    if min(pose_rotation_std, pose_translation_std, pose_drift) < 0:
        raise typer.BadParameter("--pose-rotation-std, --pose-translation-std and --pose-drift must be >= 0")
    spec = SessionSpec(
        seed=seed,
        frames=frames or 60,
        fps=fps,
        scene=_choice(scene, SCENES, "--scene"),
        mount=_choice(mount, MOUNTS, "--mount"),
        width=width,
        height=height,
        riser=riser,
        tread=tread,
        steps=steps,
        color_format=_choice(color, COLOR_FORMATS, "--color"),
        grid_resolution=grid_resolution,
        depth_stream=_choice(depth_stream, DEPTH_STREAMS, "--depth-stream"),
        depth_noise=STEREO_NOISE if _choice(depth_noise, DEPTH_NOISES, "--depth-noise") == "stereo" else DepthNoise(),
        pose_error=PoseError(pose_rotation_std, pose_translation_std, pose_drift),
    )
    if spec.scene == "walk":
        from semcli.synth.walk import write_walk

        summary = write_walk(out, spec, frames)
        console.print(f"walk of {summary['path_m']:.1f} m", highlight=False)
    else:
        summary = write_session(out, spec)
    console.print(f"wrote {out}: {summary['frames']} frames, {summary['duration_s']:.1f} s, {summary['bytes']} bytes")
