"""`semcli record`: a D455 (or an imported recording) to a session file.

``--emulate`` (hidden) records from the emulated D455 fed with an endless deterministic test pattern
(:func:`semcli.camera.emulated.pattern_script`) in real time: the same record loop without a camera,
used by the tests that signal or kill a running recorder.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console

from semcli.errors import InputError
from semcli.session.recorder import COMPRESSIONS


def parse_resolution(text: str) -> tuple[int, int]:
    """``"848x480"`` -> (848, 480); anything else is an InputError naming --resolution."""
    match = re.fullmatch(r"\s*(\d+)\s*[xX]\s*(\d+)\s*", text)
    if not match or min(int(match[1]), int(match[2])) <= 0:
        raise InputError(f"--resolution: expected WIDTHxHEIGHT such as 848x480, got {text!r}")
    return int(match[1]), int(match[2])


def command(
    out: Annotated[Path, typer.Option("--out", "-o", help="Session file to write (MCAP).")],
    duration: Annotated[float | None, typer.Option(min=0.0, help="Stop after S seconds (default: Ctrl-C).")] = None,
    serial: Annotated[str | None, typer.Option(help="Serial number of the camera to use (default: first).")] = None,
    preset: Annotated[Path | None, typer.Option(help="Advanced-mode JSON preset to load (RealSense Viewer).")] = None,
    resolution: Annotated[str, typer.Option(help="Depth and color resolution WIDTHxHEIGHT.")] = "848x480",
    fps: Annotated[int, typer.Option(min=1, help="Depth and color frame rate.")] = 30,
    no_imu: Annotated[bool, typer.Option("--no-imu", help="Do not record accel and gyro.")] = False,
    compress: Annotated[str, typer.Option(help="Color images: none (rgb8), png or jpeg.")] = "none",
    unaligned: Annotated[
        bool, typer.Option("--unaligned", help="Raw depth with its extrinsics, not aligned to color.")
    ] = False,
    from_file: Annotated[
        Path | None, typer.Option("--from", help="Import a RealSense .bag/.db3 or realsense-ros recording.")
    ] = None,
    emulate: Annotated[bool, typer.Option(hidden=True, help="Record from the emulated D455 test pattern.")] = False,
) -> None:
    """Record color, depth and IMU from a RealSense D455 into a session, or import a recording with --from."""
    if compress not in COMPRESSIONS:
        raise InputError(f"--compress: expected one of {', '.join(COMPRESSIONS)}, got {compress!r}")
    console = Console(stderr=True)
    if from_file is not None:
        from semcli.session.importer import import_recording

        report = import_recording(from_file, out, compress=compress)
        console.print(report.line(), highlight=False)
        return
    from semcli.camera.realsense import RealSenseCamera, RsCamera
    from semcli.session.recorder import record

    width, height = parse_resolution(resolution)
    source: RsCamera
    if emulate:
        from semcli.camera.emulated import EmulatedD455, pattern_script

        script = pattern_script(width, height, fps)
        source = EmulatedD455(
            script, width=width, height=height, fps=fps, imu=not no_imu, align=not unaligned, realtime=True
        )
    else:
        source = RealSenseCamera(
            serial=serial, preset=preset, width=width, height=height, fps=fps, imu=not no_imu, align=not unaligned
        )
    record(source, out, duration_s=duration, compress=compress, console=console)
