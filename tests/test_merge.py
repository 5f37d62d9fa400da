"""`build-map A B --merge`: the halves of one synthetic session, merged, give the whole session's map bit for bit;
sessions in different map frames and --merge with --jobs are one-line errors; the report and the table list each
session with its counts and the totals."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.writer import Writer
from scipy.spatial.transform import Rotation
from source_fixtures import semcli_run
from synth_sessions import small_session

from semcli.session import messages, topics

ARGS = ("--segmenter", "recorded", "--set", "map.resolution=0.04")
SHARED = {topics.TF_STATIC, topics.GT_GRID_INFO, topics.GT_HEIGHT_GRID, topics.GT_CLASS_GRID}
"""Topics written once at the start that each part of a split recording keeps (the camera rig, the scene)."""
TILT_DEG = 20.0
Y_UP = json.dumps([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])


def split_recording(
    src: Path,
    first: Path,
    second: Path,
    frames_in_first: int,
    second_metadata: dict[str, dict[str, str]] | None = None,
    second_tf: Callable[[bytes], bytes] | None = None,
) -> None:
    """Cut ``src`` after its ``frames_in_first``-th depth image with the mcap library: messages logged up to that
    image go to ``first``, later ones to ``second``, SHARED topics to both, and so does /tf's message at the cut:
    the second part's pose stream is already running at its first image (as a recorder's is), so that image's pose
    is interpolated between the same two samples as in ``src`` (scipy's Slerp gives a sample's time as the end of
    the interval before it, which differs from the sample in the last bits). ``second_metadata`` is added to the
    second part's metadata, ``second_tf`` rewrites each of its /tf messages (CDR bytes)."""
    with open(src, "rb") as f:
        reader = make_reader(f)
        messages = list(reader.iter_messages(log_time_order=True))
        metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
    depth = [msg.log_time for _, ch, msg in messages if ch.topic == topics.ALIGNED_DEPTH]
    cut = depth[frames_in_first - 1]
    last_tf = max(msg.log_time for _, ch, msg in messages if ch.topic == topics.TF and msg.log_time <= cut)
    for path, part in ((first, 0), (second, 1)):
        with open(path, "wb") as f:
            w = Writer(f)
            w.start(profile="ros2", library="test split")
            for name, data in {**metadata, **((second_metadata or {}) if part else {})}.items():
                w.add_metadata(name, data)
            schemas: dict[int, int] = {}
            channels: dict[int, int] = {}
            for schema, ch, msg in messages:
                keep = ch.topic in SHARED or (msg.log_time > cut) == bool(part)
                keep |= part == 1 and ch.topic == topics.TF and msg.log_time == last_tf
                if not keep:
                    continue
                if schema is not None and schema.id not in schemas:
                    schemas[schema.id] = w.register_schema(schema.name, schema.encoding, schema.data)
                if ch.id not in channels:
                    sid = schemas[schema.id] if schema is not None else 0
                    channels[ch.id] = w.register_channel(ch.topic, ch.message_encoding, sid, dict(ch.metadata))
                data = second_tf(msg.data) if part and second_tf is not None and ch.topic == topics.TF else msg.data
                w.add_message(channels[ch.id], msg.log_time, data, msg.publish_time, msg.sequence)
            w.finish()


@pytest.fixture(scope="module")
def halves(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path, Path]:
    """A six-frame synthetic session and its first and second three frames as two recordings."""
    folder = tmp_path_factory.mktemp("merge")
    whole = small_session(folder, "whole", seed=7, frames=6)
    split_recording(whole, folder / "first.mcap", folder / "second.mcap", 3)
    return whole, folder / "first.mcap", folder / "second.mcap"


def test_the_merged_halves_of_a_session_are_its_map_bit_for_bit(
    halves: tuple[Path, Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    whole, first, second = halves
    code, _, err = semcli_run(capsys, "build-map", str(whole), "--out", str(tmp_path / "whole"), *ARGS, "-q")
    assert code == 0, err
    code, out, err = semcli_run(
        capsys, "build-map", str(first), str(second), "--merge", "--out", str(tmp_path / "merged"), *ARGS
    )
    assert code == 0, err
    a, b = np.load(tmp_path / "merged" / "map.npz"), np.load(tmp_path / "whole" / "map.npz")
    assert sorted(a.files) == sorted(b.files)
    for key in ("height", "variance", "count", "class_evidence", *a.files):
        if key != "metadata_json":
            assert a[key].dtype == b[key].dtype and a[key].tobytes() == b[key].tobytes(), key
    assert np.count_nonzero(a["count"]) > 1000

    merged = json.loads((tmp_path / "merged" / "report.json").read_text())
    single = json.loads((tmp_path / "whole" / "report.json").read_text())
    rows = merged["merged"]["sessions"]
    assert [r["session"] for r in rows] == [str(first), str(second)]
    assert [r["frames"]["in_session"] for r in rows] == [r["frames"]["read"] for r in rows] == [3, 3]
    assert all(r["frames"]["mapped"] == 3 and r["points_fused"] > 0 for r in rows)
    assert sum(r["points_fused"] for r in rows) == merged["points"]["fused"] == single["points"]["fused"]
    assert merged["frames"] == single["frames"] and merged["coverage"] == single["coverage"]
    totals = merged["merged"]["totals"]
    assert totals["frames_read"] == totals["frames_mapped"] == 6 and totals["points_fused"] == single["points"]["fused"]
    assert (
        totals["warnings"]
        == sum(merged["warnings"].values())
        == sum(r["warnings"] for r in rows) + totals["run_warnings"]
    )
    assert merged["inputs"]["sessions"] == [str(first), str(second)] and merged["inputs"]["map_frame"] == "map"
    assert merged["accuracy"] == single["accuracy"]  # scored against the first session's grid, the same scene

    table = " ".join(out[out.index("Merged sessions") :].split())
    points = [f"{r['points_fused']:,}" for r in rows]
    assert f"first.mcap 3/3 {points[0]} 0" in table and f"second.mcap 3/3 {points[1]} 0" in table
    assert f"all 6/6 {totals['points_fused']:,} 0" in table
    assert "one map of 2 sessions" in " ".join(out.split())  # rich wraps the line where the temp path ends


def test_sessions_in_different_map_frames_are_refused_naming_both(
    halves: tuple[Path, Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    whole, first, _ = halves
    turned = tmp_path / "turned.mcap"
    split_recording(whole, tmp_path / "unused.mcap", turned, 3, {"import": {"up": "y", "map_from_world": Y_UP}})
    code, _, err = semcli_run(capsys, "build-map", str(first), str(turned), "--merge", "--out", str(tmp_path / "o"))
    assert code == 1
    want = (
        f"error: {turned}: map frame map (imported world turned 90° to z-up) differs from {first}'s map frame map; "
        "--merge needs sessions in one map frame"
    )
    assert err.strip().splitlines() == [want]
    assert not (tmp_path / "o").exists()


def test_merge_with_parallel_workers_is_refused(
    halves: tuple[Path, Path, Path], capsys: pytest.CaptureFixture[str]
) -> None:
    _, first, second = halves
    code, _, err = semcli_run(capsys, "build-map", str(first), str(second), "--merge", "--jobs", "2")
    assert code == 1
    assert err.strip().splitlines() == [
        "error: --merge fuses the sessions frame by frame in one process, in order: drop --jobs 2"
    ]


def tilted(data: bytes) -> bytes:
    """A /tf message (CDR) with its parent frame turned TILT_DEG about x: T' = R_x T, a map frame that is not z-up."""
    store = messages.typestore()
    msg = store.deserialize_cdr(data, messages.TF_MESSAGE)
    turn = Rotation.from_euler("x", TILT_DEG, degrees=True)
    for tr in msg.transforms:
        ro, t = tr.transform.rotation, tr.transform.translation
        q = (turn * Rotation.from_quat([ro.x, ro.y, ro.z, ro.w])).as_quat()
        ro.x, ro.y, ro.z, ro.w = (float(v) for v in q)
        t.x, t.y, t.z = (float(v) for v in turn.apply([t.x, t.y, t.z]))
    return bytes(store.serialize_cdr(msg, messages.TF_MESSAGE))


def test_each_sessions_map_frame_is_checked_for_gravity_and_its_warnings_are_its_own(
    halves: tuple[Path, Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    whole, first, _ = halves
    turned = tmp_path / "turned.mcap"
    split_recording(whole, tmp_path / "unused.mcap", turned, 3, second_tf=tilted)
    out = tmp_path / "o"
    code, _, err = semcli_run(capsys, "build-map", str(first), str(turned), "--merge", "--out", str(out), *ARGS, "-q")
    assert code == 0, err
    assert f"warning: {turned}: the map frame's z axis is" in err and f"warning: {first}:" not in err
    rows = json.loads((out / "report.json").read_text())["merged"]["sessions"]
    # three frames of a handheld walk average its accelerations out to a few degrees, well within the 10° tolerance
    assert rows[0]["gravity"]["angle_deg"] < 6.0 and rows[0]["warnings"] == 0
    assert rows[1]["gravity"]["from"] == "IMU" and abs(rows[1]["gravity"]["angle_deg"] - TILT_DEG) < 3.0
    assert rows[1]["warnings"] == 1


def test_frames_step_selects_from_the_joined_stream_as_from_the_whole_recording(
    halves: tuple[Path, Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    whole, first, second = halves
    step = ("--set", "frames.step=2")
    code, _, err = semcli_run(capsys, "build-map", str(whole), "--out", str(tmp_path / "w"), *ARGS, *step, "-q")
    assert code == 0, err
    code, _, err = semcli_run(
        capsys, "build-map", str(first), str(second), "--merge", "--out", str(tmp_path / "m"), *ARGS, *step, "-q"
    )
    assert code == 0, err
    a, b = np.load(tmp_path / "m" / "map.npz"), np.load(tmp_path / "w" / "map.npz")
    for key in ("height", "variance", "count", "class_evidence"):
        assert a[key].tobytes() == b[key].tobytes(), key
    rows = json.loads((tmp_path / "m" / "report.json").read_text())["merged"]["sessions"]
    assert [r["frames"]["read"] for r in rows] == [2, 1]  # frames 0, 2 of the first part and 4 (its 1) of the second


def test_with_a_static_pose_the_pose_source_is_the_map_frame_of_every_session(
    halves: tuple[Path, Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    whole, first, _ = halves
    turned = tmp_path / "turned.mcap"
    split_recording(whole, tmp_path / "unused.mcap", turned, 3, {"import": {"up": "y", "map_from_world": Y_UP}})
    out = tmp_path / "o"
    args = ("--merge", "--pose", "static", "--max-frames", "4", "--out", str(out), *ARGS, "-q")
    code, _, err = semcli_run(capsys, "build-map", str(first), str(turned), *args)
    assert code == 0, err
    report = json.loads((out / "report.json").read_text())
    assert report["inputs"]["map_frame"] is None
    assert [r["frames"]["read"] for r in report["merged"]["sessions"]] == [3, 1]
