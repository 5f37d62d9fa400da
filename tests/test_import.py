"""`record --from`: RealSense SDK and realsense-ros recordings converted into sessions. The expectation is
librealsense's own playback of an SDK file, the frames pushed into the emulated camera, or the messages a
recording written by rosbags alone holds."""

from __future__ import annotations

import threading
from collections.abc import Iterable
from fractions import Fraction
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from librealsense_playback import play
from rosbags.rosbag1 import Writer as Ros1Writer
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Ros2Writer
from rosbags.typesys import Stores, get_typestore
from test_record import H, W, read_mcap, stamp

from semcli.camera.emulated import EmulatedD455, MotionReading, ScriptItem, pattern_frame, pattern_script
from semcli.commands.record import command
from semcli.errors import InputError
from semcli.session import messages as m


def write_sdk_recording(path: Path, script: Iterable[ScriptItem], *, compressed: bool = True, **kwargs: Any) -> None:
    """Write ``script`` as a RealSense SDK ``.db3`` recording through the emulated D455 and ``rs.recorder``."""
    cam = EmulatedD455(script, record_to=path, record_compressed=compressed, **kwargs)
    cam.start()
    try:
        for _ in cam.framesets(threading.Event()):
            pass
    finally:
        cam.stop()


def color_from_depth(msgs: dict[str, list[Any]]) -> np.ndarray:
    """T_color_depth (4x4) from the session's /tf_static (camera_link -> both optical frames)."""
    tf = {
        t.child_frame_id: m.rigid_from_transform_msg(t.transform) for msg in msgs["/tf_static"] for t in msg.transforms
    }
    return (tf["camera_color_optical_frame"].inverse().compose(tf["camera_depth_optical_frame"])).matrix


def assert_intrinsics(info: Any, i: Any) -> None:
    assert (info.width, info.height) == (i.width, i.height)
    np.testing.assert_allclose(info.k[[0, 4, 2, 5]], [i.fx, i.fy, i.ppx, i.ppy], rtol=1e-6)


def test_import_of_the_real_sdk_bag(realsense_bag, tmp_path, capsys):
    out = tmp_path / "bag.mcap"
    command(out=out, from_file=realsense_bag)
    assert "1 pairs by header stamp; dropped 1 depth without color, 0 unused color" in capsys.readouterr().err
    ref = play(realsense_bag)
    colors, depths = ref.of("color"), ref.of("depth")
    assert len(colors) == 1 and len(depths) == 2  # as SOURCE.md says
    nearest = min(depths, key=lambda d: abs(d[1] - colors[0][1]))

    msgs, meta = read_mcap(out)
    assert not out.with_name(f".{out.name}.partial").exists()
    (color,), (depth,) = msgs["/camera/color/image_raw"], msgs["/camera/depth/image_rect_raw"]
    np.testing.assert_array_equal(np.frombuffer(bytes(color.data), np.uint8).reshape(480, 640, 3), colors[0][2])
    np.testing.assert_array_equal(np.frombuffer(bytes(depth.data), "<u2").reshape(480, 640), nearest[2])  # 1 mm
    assert_intrinsics(msgs["/camera/color/camera_info"][0], ref.intrinsics["color"])
    assert_intrinsics(msgs["/camera/depth/camera_info"][0], ref.intrinsics["depth"])
    want = np.eye(4)
    want[:3, :3] = ref.rotation
    want[:3, 3] = ref.depth_to_color.translation
    np.testing.assert_allclose(color_from_depth(msgs), want, atol=1e-6)
    assert "import" in meta


def ms_to_ns(ms: float) -> int:
    """A device timestamp (ms, a double) in ns, exactly."""
    return int(Fraction(ms) * 1_000_000)


def united_imu(script: list[Any]) -> tuple[list[int], np.ndarray, np.ndarray]:
    """What realsense-ros' linear_interpolation makes of the pushed readings: per gyro reading (stamp in ns),
    the accel linearly interpolated to it (held beyond the ends); values as float32, as librealsense keeps them."""
    motion = [x for x in script if isinstance(x, MotionReading)]
    accel = [x for x in motion if x.stream == "accel"]
    gyro = [x for x in motion if x.stream == "gyro"]
    a_ms = np.array([x.timestamp_ms for x in accel])
    a_xyz = np.array([x.xyz for x in accel], np.float32).astype(float)
    g_ms = np.array([x.timestamp_ms for x in gyro])
    interp = np.stack([np.interp(g_ms, a_ms, a_xyz[:, k]) for k in range(3)], axis=1)
    return [ms_to_ns(t) for t in g_ms], interp, np.array([x.xyz for x in gyro], np.float32).astype(float)


@pytest.mark.parametrize("compressed", [True, False], ids=["compressed", "raw"])
def test_import_of_a_db3_recorded_from_the_emulated_camera(tmp_path, capsys, compressed):
    """SDK 2.59 records .db3 (rosbag2 sqlite; with compression PNG color and compressedDepth PNG), with relative
    arrival-time header stamps: pushed unpaced, depth and color pair by frame number, and the separate accel
    and gyro topics become united IMU samples on the device clock."""
    n = 5
    src = tmp_path / "emulated.db3"
    script = list(pattern_script(W, H, 30, frames=n))
    write_sdk_recording(src, script, compressed=compressed, width=W, height=H, realtime=False)
    out = tmp_path / "db3.mcap"
    command(out=out, from_file=src)
    assert f"{n} pairs by frame number; dropped 0 depth without color, 0 unused color" in capsys.readouterr().err
    msgs, meta = read_mcap(out)
    colors, depths = msgs["/camera/color/image_raw"], msgs["/camera/depth/image_rect_raw"]
    assert len(colors) == len(depths) == n
    videos = [x for x in script if not isinstance(x, MotionReading)]
    for i, (c, d) in enumerate(zip(colors, depths, strict=True)):
        depth, color = pattern_frame(i, W, H)
        np.testing.assert_array_equal(np.frombuffer(bytes(c.data), np.uint8).reshape(H, W, 3), color)
        np.testing.assert_array_equal(np.frombuffer(bytes(d.data), "<u2").reshape(H, W), depth)
        assert stamp(c) == stamp(d) == ms_to_ns(videos[i].timestamp_ms)  # the device clock
    imu = sorted(msgs["/camera/imu"], key=stamp)
    stamps, accel, rate = united_imu(script)
    assert [stamp(x) for x in imu] == stamps and len(stamps) > 30
    # COLOR_FROM_DEPTH has no rotation and librealsense gives motion data in depth axes: the color frame = as pushed
    got_a = [[x.linear_acceleration.x, x.linear_acceleration.y, x.linear_acceleration.z] for x in imu]
    got_w = [[x.angular_velocity.x, x.angular_velocity.y, x.angular_velocity.z] for x in imu]
    np.testing.assert_allclose(got_a, accel, atol=1e-9)
    np.testing.assert_allclose(got_w, rate, atol=1e-9)
    assert "no motion extrinsics" in meta["import"]["imu_extrinsics"]
    ref = play(src)
    assert_intrinsics(msgs["/camera/color/camera_info"][0], ref.intrinsics["color"])
    assert_intrinsics(msgs["/camera/depth/camera_info"][0], ref.intrinsics["depth"])
    np.testing.assert_allclose(color_from_depth(msgs)[:3, 3], [-0.059, 0.0, 0.0], atol=1e-6)


def realsense_ros_recording(path: Path, kind: str, pairs: list[tuple[int, np.ndarray, np.ndarray]], k: np.ndarray):
    """A realsense-ros style recording (aligned depth, camera infos) written by rosbags alone, plus one depth
    frame far from any color frame; ``kind`` is ros1, sqlite3 or mcap."""
    ros1 = kind == "ros1"
    ts = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    t = ts.types

    def header(ns: int) -> Any:
        stamp_ = t["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9)
        return t["std_msgs/msg/Header"](
            stamp=stamp_, frame_id="camera_color_optical_frame", **({"seq": 0} if ros1 else {})
        )

    def image(ns: int, arr: np.ndarray, enc: str) -> Any:
        data = np.ascontiguousarray(arr).view(np.uint8).reshape(-1)
        step = data.size // arr.shape[0]
        return t["sensor_msgs/msg/Image"](
            header=header(ns), height=H, width=W, encoding=enc, is_bigendian=0, step=step, data=data
        )

    def info(ns: int) -> Any:
        mats = {
            "d": np.zeros(5),
            "k": k.reshape(-1),
            "r": np.eye(3).reshape(-1),
            "p": np.c_[k, np.zeros(3)].reshape(-1),
        }
        roi = t["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
        return t["sensor_msgs/msg/CameraInfo"](
            header=header(ns),
            height=H,
            width=W,
            distortion_model="plumb_bob",
            binning_x=0,
            binning_y=0,
            roi=roi,
            **{(key.upper() if ros1 else key): v for key, v in mats.items()},
        )

    lonely = pairs[-1][0] + 10 * (pairs[1][0] - pairs[0][0])
    msgs = []
    for ns, depth, color in pairs:
        msgs += [("/camera/color/image_raw", ns, image(ns, color, "rgb8")), ("/camera/color/camera_info", ns, info(ns))]
        msgs += [("/camera/aligned_depth_to_color/image_raw", ns, image(ns, depth, "16UC1"))]
        msgs += [("/camera/aligned_depth_to_color/camera_info", ns, info(ns))]
    msgs += [("/camera/aligned_depth_to_color/image_raw", lonely, image(lonely, pairs[0][1], "16UC1"))]
    if ros1:
        writer: Any = Ros1Writer(path)
    else:
        plugin = StoragePlugin.MCAP if kind == "mcap" else StoragePlugin.SQLITE3
        writer = Ros2Writer(path, version=9, storage_plugin=plugin)
    with writer:
        conns = {}
        for topic, ns, msg in msgs:
            if topic not in conns:
                conns[topic] = writer.add_connection(topic, msg.__msgtype__, typestore=ts)
            data = ts.serialize_ros1(msg, msg.__msgtype__) if ros1 else ts.serialize_cdr(msg, msg.__msgtype__)
            writer.write(conns[topic], ns, data)


@pytest.mark.parametrize("kind", ["ros1", "sqlite3", "mcap"])
def test_import_of_realsense_ros_recordings(tmp_path, capsys, kind):
    rng = np.random.default_rng(7)
    k = np.array([[40.0, 0.0, 31.5], [0.0, 41.0, 23.5], [0.0, 0.0, 1.0]])
    pairs = [
        (
            1_700_000_000_000_000_000 + i * 33_333_333,
            rng.integers(0, 65535, (H, W), np.uint16),
            rng.integers(0, 256, (H, W, 3), np.uint8),
        )
        for i in range(3)
    ]
    src = tmp_path / ("rs.bag" if kind == "ros1" else "rs_bag2")
    realsense_ros_recording(src, kind, pairs, k)
    out = tmp_path / "ros.mcap"
    command(out=out, from_file=src)
    assert "3 pairs by header stamp; dropped 1 depth without color" in capsys.readouterr().err
    msgs, _ = read_mcap(out)
    colors, depths = msgs["/camera/color/image_raw"], msgs["/camera/aligned_depth_to_color/image_raw"]
    assert [stamp(c) for c in colors] == [stamp(d) for d in depths] == [p[0] for p in pairs]
    for (_, depth, color), c, d in zip(pairs, colors, depths, strict=True):
        np.testing.assert_array_equal(np.frombuffer(bytes(c.data), np.uint8).reshape(H, W, 3), color)
        np.testing.assert_array_equal(np.frombuffer(bytes(d.data), "<u2").reshape(H, W), depth)
    np.testing.assert_array_equal(msgs["/camera/aligned_depth_to_color/camera_info"][0].k, k.reshape(-1))
    np.testing.assert_array_equal(msgs["/camera/color/camera_info"][0].k, k.reshape(-1))


def test_bad_import_input_is_one_line_naming_the_file(tmp_path):
    not_a_bag = tmp_path / "notes.txt"
    not_a_bag.write_text("hello")
    out = tmp_path / "x.mcap"
    for bad in (tmp_path / "missing.bag", not_a_bag):
        with pytest.raises(InputError) as err:
            command(out=out, from_file=bad)
        assert str(bad) in str(err.value) and "\n" not in str(err.value)
    with pytest.raises(InputError, match="--compress"):
        command(out=out, from_file=not_a_bag, compress="gif")
    assert list(tmp_path.iterdir()) == [not_a_bag]  # nothing written, no partial file left
