"""A tiny synthetic session: determinism, readable by the mcap library and rosbags, topics/types as specified."""

from __future__ import annotations

import hashlib
import io
import json
import re
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from PIL import Image
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore
from typer.testing import CliRunner

from semcli.cli import app
from semcli.commands.synth import command
from semcli.errors import InputError
from semcli.synth.session import SessionSpec, write_session

SPEC = SessionSpec(seed=3, frames=6, fps=10.0, width=160, height=90)
EXPECTED_TYPES = {
    "/camera/color/image_raw/compressed": "sensor_msgs/msg/CompressedImage",
    "/camera/color/camera_info": "sensor_msgs/msg/CameraInfo",
    "/camera/aligned_depth_to_color/image_raw": "sensor_msgs/msg/Image",
    "/camera/aligned_depth_to_color/camera_info": "sensor_msgs/msg/CameraInfo",
    "/camera/imu": "sensor_msgs/msg/Imu",
    "/tf": "tf2_msgs/msg/TFMessage",
    "/tf_static": "tf2_msgs/msg/TFMessage",
    "/ground_truth/class_image": "sensor_msgs/msg/Image",
    "/ground_truth/instance_image": "sensor_msgs/msg/Image",
    "/ground_truth/height_grid": "sensor_msgs/msg/Image",
    "/ground_truth/class_grid": "sensor_msgs/msg/Image",
    "/ground_truth/grid_info": "nav_msgs/msg/MapMetaData",
}


@pytest.fixture(scope="module")
def session(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("synth") / "s.mcap"
    write_session(path, SPEC)
    return path


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_same_seed_same_bytes_other_seed_other_bytes(session: Path, tmp_path: Path) -> None:
    write_session(tmp_path / "again.mcap", SPEC)
    assert _sha(tmp_path / "again.mcap") == _sha(session)
    write_session(tmp_path / "other.mcap", SessionSpec(seed=4, frames=2, fps=10.0, width=160, height=90))
    assert _sha(tmp_path / "other.mcap") != _sha(session)
    assert not list(tmp_path.glob(".*partial"))


def test_mcap_library_reads_ros2_profile_with_schemas(session: Path) -> None:
    with session.open("rb") as f:
        reader = make_reader(f)
        header = reader.get_header()
        summary = reader.get_summary()
        assert header.profile == "ros2"
        topics = {c.topic: summary.schemas[c.schema_id] for c in summary.channels.values()}
        assert {t: s.name for t, s in topics.items()} == EXPECTED_TYPES
        assert all(s.encoding == "ros2msg" for s in topics.values())
        assert all(c.message_encoding == "cdr" for c in summary.channels.values())
        meta = {r.name: r.metadata for r in reader.iter_metadata()}
    assert meta["synth"]["seed"] == "3"
    assert json.loads(meta["synth"]["scene"])["stairs"]["riser"] == pytest.approx(0.15)
    assert json.loads(meta["synth"]["depth_noise"])["subpixel"] == pytest.approx(0.08)
    assert "D455" in meta["device"]["name"]


def test_rosbags_reads_every_message_with_the_expected_content(session: Path) -> None:
    counts: dict[str, int] = {}
    static_children = set()
    accel: list[list[float]] = []
    with AnyReader([session], default_typestore=get_typestore(Stores.ROS2_HUMBLE)) as reader:
        assert {c.topic: c.msgtype for c in reader.connections} == EXPECTED_TYPES
        for conn, _, raw in reader.messages():
            msg = reader.deserialize(raw, conn.msgtype)
            counts[conn.topic] = counts.get(conn.topic, 0) + 1
            if conn.topic == "/tf_static":
                static_children |= {(t.header.frame_id, t.child_frame_id) for t in msg.transforms}
            elif conn.topic == "/tf":
                assert (msg.transforms[0].header.frame_id, msg.transforms[0].child_frame_id) == ("map", "camera_link")
            elif conn.topic == "/camera/aligned_depth_to_color/image_raw":
                assert (msg.encoding, msg.width, msg.height, msg.header.frame_id) == (
                    "16UC1",
                    160,
                    90,
                    "camera_color_optical_frame",
                )
            elif conn.topic == "/camera/color/camera_info":
                assert msg.k[0] == pytest.approx(80.0 / np.tan(np.radians(43.5)))
            elif conn.topic == "/camera/color/image_raw/compressed":
                assert Image.open(io.BytesIO(bytes(msg.data))).size == (160, 90)
            elif conn.topic == "/camera/imu":
                assert msg.header.frame_id == "camera_imu_optical_frame"
                a = msg.linear_acceleration
                accel.append([a.x, a.y, a.z])
    assert static_children == {
        ("camera_link", c)
        for c in ("camera_color_optical_frame", "camera_depth_optical_frame", "camera_imu_optical_frame")
    }
    for topic in (
        "/tf",
        "/camera/color/image_raw/compressed",
        "/camera/aligned_depth_to_color/image_raw",
        "/ground_truth/class_image",
        "/ground_truth/instance_image",
    ):
        assert counts[topic] == SPEC.frames
    # the trajectory starts and stops at rest, so the mean specific force is gravity (the view turns < 2 deg)
    assert np.linalg.norm(np.mean(accel, axis=0)) == pytest.approx(9.81, abs=0.1)
    assert counts["/camera/imu"] == pytest.approx(200 * SPEC.frames / SPEC.fps, abs=1)


def test_ground_truth_grid_holds_floor_and_stair_heights(session: Path) -> None:
    """Default staircase: first riser at x = 2.5 m, 15 cm risers, 30 cm treads, 8 steps."""
    grids = {}
    with AnyReader([session], default_typestore=get_typestore(Stores.ROS2_HUMBLE)) as reader:
        for conn, _, raw in reader.messages():
            if conn.topic.startswith("/ground_truth/") and "grid" in conn.topic:
                grids[conn.topic] = reader.deserialize(raw, conn.msgtype)
    info = grids["/ground_truth/grid_info"]
    hmsg, cmsg = grids["/ground_truth/height_grid"], grids["/ground_truth/class_grid"]
    height = np.frombuffer(bytes(hmsg.data), "<f4").reshape(hmsg.height, hmsg.width)
    classes = np.frombuffer(bytes(cmsg.data), np.uint8).reshape(cmsg.height, cmsg.width)
    res, x0, y0 = info.resolution, info.origin.position.x, info.origin.position.y
    col = lambda x: int((x - x0) / res)  # noqa: E731
    row = int((0.0 - y0) / res)
    assert height[row, col(0.0)] == pytest.approx(0.0, abs=1e-5) and classes[row, col(0.0)] == 1
    for k in range(1, 9):
        x = 2.5 + (k - 0.5) * 0.30
        assert height[row, col(x)] == pytest.approx(0.15 * k, abs=1e-5)
        assert classes[row, col(x)] == 2
    assert classes[row, col(2.5 + 8 * 0.3 + 0.5)] == 1  # the landing
    assert height[row, col(2.5 + 8 * 0.3 + 0.5)] == pytest.approx(1.2, abs=1e-5)
    assert 5 in classes  # walls and the plank are obstacles
    with session.open("rb") as f:
        room = json.loads({r.name: r.metadata for r in make_reader(f).iter_metadata()}["synth"]["scene"])["room"]
    door_y = y0 + (np.nonzero(classes == 4)[0] + 0.5) * res
    assert door_y.size > 0  # doors sit in the side walls, just outside the room's interior
    assert np.all((np.abs(door_y - room[2]) < 0.12) | (np.abs(door_y - room[3]) < 0.12))


def test_a_raw_depth_stream_is_the_left_imagers_view_with_the_d455s_extrinsics(tmp_path: Path) -> None:
    """--depth-stream raw: the depth topic with its own camera info, read back unaligned with the color camera
    59 mm to the depth camera's right (p_color = p_depth − (0.059, 0, 0)), and its depth registered to color
    close to what the aligned twin of the same seed records where both are known."""
    from semcli.pipeline.register import color_depth
    from semcli.session.frames import Source

    spec = SessionSpec(seed=5, frames=2, width=160, height=96, depth_stream="raw")
    write_session(tmp_path / "raw.mcap", spec)
    write_session(tmp_path / "aligned.mcap", SessionSpec(seed=5, frames=2, width=160, height=96))
    raw = next(iter(Source(tmp_path / "raw.mcap").frames()))
    aligned = next(iter(Source(tmp_path / "aligned.mcap").frames()))
    assert not raw.aligned and aligned.aligned
    np.testing.assert_allclose(raw.depth_to_color.translation, [-0.059, 0.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(raw.depth_to_color.rotation, np.eye(3), atol=1e-9)
    np.testing.assert_array_equal(raw.color, aligned.color)  # the first frame draws the same color noise
    registered = color_depth(raw)
    both = (registered > 0) & (aligned.depth > 0)
    assert both.mean() > 0.85
    rel = np.abs(registered[both] - aligned.depth[both]) / aligned.depth[both]
    assert np.median(rel) < 0.01  # two independent noise draws of the same surfaces
    unregistered = (raw.depth > 0) & (aligned.depth > 0)  # the raw image is another view: pixel by pixel it differs
    off = np.abs(raw.depth[unregistered] - aligned.depth[unregistered]) / aligned.depth[unregistered]
    assert np.mean(off > 0.05) > 3 * np.mean(rel > 0.05)


@pytest.mark.parametrize(
    "args",
    [
        [],
        ["--out", "a.mcap", "--dataset", "d"],
        ["--dataset", "d", "--frames", "10", "--split", "5,5,5"],
        ["--dataset", "d", "--split", "1,2"],
        ["--out", "a.mcap", "--scene", "castle"],
        ["--out", "a.mcap", "--frames", "0"],
        ["--out", "a.mcap", "--depth-noise", "perfect"],
        ["--out", "a.mcap", "--depth-stream", "registered"],
        ["--out", "a.mcap", "--pose-translation-std", "-0.01"],
    ],
)
def test_bad_usage_exits_2(args: list[str], tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    result = CliRunner().invoke(app, ["synth", *args])
    assert result.exit_code == 2
    assert not list(tmp_path.iterdir())


def test_out_folder_or_dataset_file_is_an_input_error(tmp_path: Path) -> None:
    (tmp_path / "file.txt").write_text("x")
    with pytest.raises(InputError, match=re.escape(str(tmp_path))):
        command(out=tmp_path)
    with pytest.raises(InputError, match=r"file\.txt"):
        command(dataset=tmp_path / "file.txt")
