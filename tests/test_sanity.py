"""build-map's sanity checks on generated floor sessions: each case's exit status, first stderr line and what is
on disk (issue 11). Expectations come from the generator's analytic geometry, not from the checks' code."""

from __future__ import annotations

import json
import math
import re
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from sanity_sessions import Y_UP, Floor, K, write_floor_session
from source_fixtures import semcli_run

from semcli.pipeline.checks import dominant_planes, plane_tilt_deg
from semcli.pipeline.export import OUTPUT_FILES
from semcli.session.checks import isolated_share, likely_unit

RECORDED = ("--segmenter", "recorded", "--quiet")


def _semcli(capsys: pytest.CaptureFixture[str], *args: str) -> tuple[int, list[str]]:
    """(exit status, stderr lines) of ``semcli ARGS`` run in-process."""
    code, _, err = semcli_run(capsys, *args)
    return code, err.strip().splitlines()


def _nothing_written(out: Path) -> None:
    """No output folder and no hidden partial folder beside it."""
    assert not out.exists()
    assert [p.name for p in out.parent.iterdir() if p.name.startswith(f".{out.name}.")] == []


def _complete(out: Path) -> dict:
    assert sorted(p.name for p in out.iterdir()) == sorted(OUTPUT_FILES)
    return json.loads((out / "report.json").read_text())


@pytest.mark.parametrize(
    ("k", "needle"),
    [
        (replace(K, fx=0.0), "camera intrinsics fx = 0 (a focal length must be finite and > 0)"),
        (replace(K, fy=float("nan")), "camera intrinsics fy = nan"),
        (replace(K, cx=200.0), "camera intrinsics principal point (200, 29.5) lies outside the 80x60 image"),
    ],
)
def test_bad_intrinsics_are_one_line_naming_the_camera_info(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], k, needle: str
) -> None:
    session = write_floor_session(tmp_path / "s.mcap", info=k)
    out = tmp_path / "out"
    code, err = _semcli(capsys, "build-map", str(session), *RECORDED, "--out", str(out))
    assert code == 1 and len(err) == 1, err
    assert err[0].startswith(f"error: {session}: /camera/aligned_depth_to_color/camera_info: {needle}")
    _nothing_written(out)


@pytest.mark.parametrize(
    ("encoding", "per_metre", "declared", "likely"),
    [
        ("32FC1", 1000.0, "32FC1, in metres", "32FC1 in millimetres"),
        ("16UC1", 10000.0, "16UC1, in 0.001 m units", "16UC1 in 0.1 mm units"),
        ("16UC1", 1.0, "16UC1, in 0.001 m units", "16UC1 in metres"),
    ],
)
def test_depth_in_the_wrong_unit_is_an_error_naming_the_topic_and_the_likely_unit(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], encoding: str, per_metre: float, declared: str, likely: str
) -> None:
    """The floor seen from 1.5 m at 30° has a median depth near 3 m; written in the wrong unit it reads as 3000 m,
    30 m or 3 mm."""
    floor = Floor(1.5, 30.0)
    truth = floor.depth()
    true_median = float(np.median(truth[truth > 0]))
    session = write_floor_session(tmp_path / "s.mcap", encoding=encoding, per_metre=per_metre, floor=floor)
    out = tmp_path / "out"
    code, err = _semcli(capsys, "build-map", str(session), *RECORDED, "--out", str(out))
    assert code == 1 and len(err) == 1, err
    found = re.fullmatch(
        rf"error: {session}: /camera/aligned_depth_to_color/image_raw: depth \({declared}\) has a median of "
        rf"([\d.e+-]+) m, outside the plausible 0.1–20 m; the values fit {likely} \(median ([\d.]+) m\)",
        err[0],
    )
    assert found is not None, err[0]
    unit = 1.0 if encoding == "32FC1" else 0.001  # what the values are taken to be in
    step = 0.0 if encoding == "32FC1" else 1.0 / per_metre  # integer depth is rounded to its unit
    assert float(found.group(1)) == pytest.approx(true_median * per_metre * unit, rel=0.1, abs=step * per_metre * unit)
    assert float(found.group(2)) == pytest.approx(true_median, rel=0.1, abs=step)
    _nothing_written(out)


def test_likely_unit_names_the_scale_that_gives_a_plausible_depth() -> None:
    assert likely_unit(2500.0) == ("millimetres", 2.5)
    assert likely_unit(25000.0) == ("0.1 mm units", pytest.approx(2.5))
    assert likely_unit(1e9) is None


def test_all_zero_depth_maps_nothing_exit_1_with_the_reason(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    session = write_floor_session(tmp_path / "s.mcap", depth=lambda i, d: np.zeros_like(d))
    out = tmp_path / "out"
    code, err = _semcli(capsys, "build-map", str(session), *RECORDED, "--out", str(out))
    assert code == 1 and len(err) == 1, err
    reason = "no cell received a point (the depth of all 3 frames is zero)"
    assert err[0] == f"error: {session}: nothing was mapped: {reason}"
    _nothing_written(out)


def test_depth_beyond_the_cloud_range_maps_nothing_and_says_the_median(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """16UC1 in 0.1 mm of a near floor (median 1.24 m, 12.4 m as millimetres): plausible by the unit check, but
    beyond the cloud's range, so nothing is mapped; the reason gives the median."""
    session = write_floor_session(tmp_path / "s.mcap", per_metre=10000.0)
    out = tmp_path / "out"
    code, err = _semcli(capsys, "build-map", str(session), *RECORDED, "--out", str(out))
    assert code == 1 and len(err) == 1, err
    assert "nothing was mapped: no cell received a point (no depth pixel of its 3 frames lies within" in err[0]
    assert "cloud.min_depth…max_depth, 0.3…3.5 m; median depth 12.4 m: check its unit)" in err[0]
    _nothing_written(out)


def test_frames_without_points_are_counted_warned_and_reported(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Frame 1 all zero, frame 2 only beyond max_depth: both counted by cause; the run maps frame 0 and 3."""
    depth = {1: lambda d: np.zeros_like(d), 2: lambda d: np.where(d > 0, 9.0, 0.0)}
    session = write_floor_session(tmp_path / "s.mcap", frames=4, depth=lambda i, d: depth.get(i, lambda x: x)(d))
    out = tmp_path / "out"
    code, err = _semcli(capsys, "build-map", str(session), *RECORDED, "--out", str(out))
    assert code == 0, err
    assert err[0] == (
        f"warning: {session}: 2 of 4 frames gave no point (1 all-zero depth, 1 no depth within the cloud range)"
    )
    report = _complete(out)
    assert report["checks"]["frames_without_points"] == {"all-zero depth": 1, "no depth within the cloud range": 1}
    assert report["warnings"] == {"frames-without-points": 1}
    assert report["frames"]["processed"] == 4 and report["frames"]["mapped"] == 2
    assert report["coverage"]["observed_cells"] > 100


def test_uniform_random_depth_is_warned_about_and_strict_makes_it_an_error(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    rng = np.random.default_rng(0)
    session = write_floor_session(tmp_path / "s.mcap", depth=lambda i, d: rng.uniform(0.3, 5.0, d.shape))
    out = tmp_path / "out"
    code, err = _semcli(capsys, "build-map", str(session), *RECORDED, "--out", str(out))
    assert code == 0, err
    first = re.fullmatch(
        rf"warning: {session}: /camera/aligned_depth_to_color/image_raw: (\d+)% of the valid depth pixels of frame 0 "
        r"differ by more than 10% from all four neighbours \(real depth: a few %\); the depth looks like noise",
        err[0],
    )
    assert first is not None and 40 <= int(first.group(1)) <= 80, err
    assert "warning: depth-like-noise: 3 times in all (only the first is shown)" in err
    assert _complete(out)["warnings"]["depth-like-noise"] == 3

    strict = tmp_path / "strict"
    code, err = _semcli(capsys, "build-map", str(session), *RECORDED, "--strict", "--out", str(strict))
    assert code == 1 and len(err) == 1, err
    assert err[0].startswith(f"error: {session}: /camera/aligned_depth_to_color/image_raw: ")
    assert err[0].endswith("the depth looks like noise (warning depth-like-noise; --strict makes warnings errors)")
    _nothing_written(strict)


def test_isolated_share_separates_smooth_depth_from_noise() -> None:
    """An analytic floor has no isolated pixel; uniform noise in 0.3-5 m mostly does (P ≈ 0.6)."""
    floor = Floor().depth()
    assert isolated_share(floor) == 0.0
    noise = np.random.default_rng(1).uniform(0.3, 5.0, (120, 160))
    assert 0.5 < isolated_share(noise) < 0.75


def test_a_y_up_map_frame_is_warned_about_from_the_imu(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    session = write_floor_session(tmp_path / "s.mcap", imu=True, map_from_world=Y_UP)
    out = tmp_path / "out"
    code, err = _semcli(capsys, "build-map", str(session), *RECORDED, "--out", str(out))
    assert code == 0, err
    assert err[0] == (
        f"warning: {session}: the map frame's z axis is 90.0° from the up direction measured by the IMU "
        "(tolerance 10°): the map frame of /tf is not z-up: use --pose imu"
    )
    report = _complete(out)
    assert report["checks"]["gravity"]["from"] == "IMU"
    assert report["checks"]["gravity"]["angle_deg"] == pytest.approx(90.0, abs=1e-3)
    assert report["warnings"]["map-not-gravity-aligned"] == 1


def test_a_z_up_map_frame_passes(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    session = write_floor_session(tmp_path / "s.mcap", imu=True)
    out = tmp_path / "out"
    code, err = _semcli(capsys, "build-map", str(session), *RECORDED, "--out", str(out))
    assert code == 0 and not [line for line in err if line.startswith("warning")], err
    report = _complete(out)
    assert report["checks"]["gravity"]["angle_deg"] == pytest.approx(0.0, abs=1e-3) and report["warnings"] == {}


def test_an_imu_shock_does_not_tilt_the_gravity_check(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """One 600 m/s² sample (a knock) among 12 of 1 g: averaged with them it would read 79° off; it is left out."""
    session = write_floor_session(tmp_path / "s.mcap", imu=True, imu_shock=600.0)
    out = tmp_path / "out"
    code, err = _semcli(capsys, "build-map", str(session), *RECORDED, "--out", str(out))
    assert code == 0 and not [line for line in err if line.startswith("warning")], err
    assert _complete(out)["checks"]["gravity"]["angle_deg"] == pytest.approx(0.0, abs=1e-3)


def test_a_wrong_static_pitch_is_warned_about_from_the_floor_plane(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """The camera looks 40° down; a static pose of 25° tilts the mapped floor by 15°."""
    session = write_floor_session(tmp_path / "s.mcap", tf=False)
    out = tmp_path / "out"
    pose = ("build-map", str(session), *RECORDED, "--pose", "static", "--set", "pose.height=0.8", "--out", str(out))
    code, err = _semcli(capsys, *pose, "--set", "pose.pitch_deg=25")
    assert code == 0, err
    assert err[0] == (
        f"warning: {session}: the map frame's z axis is 15.0° from the up direction measured by the dominant planes "
        "(tolerance 10°): check pose.pitch_deg and pose.roll_deg"
    )
    assert _complete(out)["checks"]["gravity"]["angle_deg"] == pytest.approx(15.0, abs=0.1)
    code, err = _semcli(capsys, *pose, "--set", "pose.pitch_deg=40")
    assert code == 0 and err == [], err


def test_plane_tilt_of_floors_and_walls() -> None:
    """RANSAC finds a tilted floor and a wall; a floor-facing plane is judged from level, a wall from vertical."""
    rng = np.random.default_rng(2)
    tilt = math.radians(12.0)
    n_floor = np.array([math.sin(tilt), 0.0, math.cos(tilt)])
    a, b = rng.uniform(-2, 2, (2, 3000))
    floor = np.column_stack([a, b, np.zeros_like(a)])
    floor = floor - np.outer(floor @ n_floor, n_floor) + np.outer(rng.normal(0, 0.003, 3000), n_floor)
    wall = np.column_stack([np.full(1500, 2.0), a[:1500], np.abs(b[:1500])])
    planes = dominant_planes(np.vstack([floor, wall]))
    assert len(planes) == 2 and planes[0][1] == pytest.approx(2 / 3, abs=0.03)
    up = np.array([0.0, 0.0, 1.0])
    assert plane_tilt_deg(planes[0][0], up) == pytest.approx(12.0, abs=0.3)
    assert plane_tilt_deg(planes[1][0], up) == pytest.approx(0.0, abs=0.3)
    sideways = np.array([0.0, 1.0, 0.0])  # camera rolled 90°: the floor does not face its up, so it may be a wall
    assert plane_tilt_deg(planes[0][0], sideways) == pytest.approx(12.0, abs=0.3)


def test_implausible_heights_are_warned_about(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """The camera is 0.8 m above the floor; a static height of 9 m puts the floor at 8.2 m."""
    session = write_floor_session(tmp_path / "s.mcap", tf=False)
    out = tmp_path / "out"
    pose = ("--pose", "static", "--set", "pose.height=9", "--set", "pose.pitch_deg=40")
    code, err = _semcli(capsys, "build-map", str(session), *RECORDED, *pose, "--out", str(out))
    assert code == 0, err
    assert re.fullmatch(
        rf"warning: {session}: 100.0% of the mapped cells lie outside the plausible heights -3…5 m "
        r"\(checks.height_range; heights 8.2\d…8.2\d m\): check pose.height and the pose source",
        err[0],
    ), err
    assert _complete(out)["warnings"] == {"implausible-heights": 1}


@pytest.mark.parametrize(
    ("value", "needle"),
    [(".nan", "Input should be a finite number"), ("-5", "greater than 0"), ("1000", "less than or equal to 10")],
)
def test_pose_height_rejects_nan_negative_and_absurd_values(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], value: str, needle: str
) -> None:
    session = write_floor_session(tmp_path / "s.mcap", frames=1)
    out = tmp_path / "out"
    code, err = _semcli(capsys, "build-map", str(session), "--set", f"pose.height={value}", "--out", str(out))
    assert code == 1 and len(err) == 1, err
    assert err[0].startswith("error: configs/build_map.yaml + command line: pose.height: ") and needle in err[0]
    _nothing_written(out)
