"""RealSense SDK recordings: the real librealsense .bag (checked against pyrealsense2's own playback of the
same file), a .db3 recorded in the test by pyrealsense2 from an emulated camera, and the "4 stray bytes
per image" quirk of librealsense's ROS 1 writer."""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import pyrealsense2 as rs
import pytest
from librealsense_playback import play
from rosbags.highlevel import AnyReader
from rosbags.rosbag1 import Writer as Ros1Writer
from rosbags.typesys import Stores, get_typestore
from source_fixtures import COLOR_K, DEPTH_K, Written, write_ros1, write_session
from typer.testing import CliRunner

from semcli.cli import app
from semcli.frame import ImuSample
from semcli.geometry import RigidTransform
from semcli.session import messages as m
from semcli.session.frames import open_source


def _assert_intrinsics(k, ref) -> None:
    assert (k.width, k.height) == (ref.width, ref.height)
    assert (k.fx, k.fy, k.cx, k.cy) == pytest.approx((ref.fx, ref.fy, ref.ppx, ref.ppy), abs=1e-4)
    assert k.distortion == pytest.approx(tuple(ref.coeffs))


def test_real_bag_frames_and_intrinsics(realsense_bag: Path) -> None:
    ref = play(realsense_bag)
    with open_source(realsense_bag) as src:
        s = src.summary()
        assert s["depth"]["messages"] == 2 and s["color"]["messages"] == 1
        assert (s["depth"]["width"], s["depth"]["height"]) == (640, 480) == (s["color"]["width"], s["color"]["height"])
        assert src.depth_units_m == pytest.approx(ref.depth_scale)
        frames = list(src.frames())
    assert len(frames) == 2 and [f.color is not None for f in frames].count(True) == 1
    for f in frames:
        _assert_intrinsics(f.depth_intrinsics, ref.intrinsics["depth"])
        _assert_intrinsics(f.color_intrinsics, ref.intrinsics["color"])
        assert not f.aligned and f.pose is None and f.imu == []
        np.testing.assert_allclose(f.depth_to_color.rotation, ref.rotation, atol=1e-6)
        np.testing.assert_allclose(f.depth_to_color.translation, ref.depth_to_color.translation, atol=1e-6)
        assert f.depth.shape == (480, 640) and f.depth.dtype == np.float32
    # the pixels librealsense plays back for the same timestamps
    depth_by_ms = {round(t, 3): px for _, t, px in ref.of("depth")}
    assert sorted(depth_by_ms) == sorted(round(f.stamp_ns / 1e6, 3) for f in frames)
    for f in frames:
        z16 = depth_by_ms[round(f.stamp_ns / 1e6, 3)]
        np.testing.assert_array_equal(np.rint(f.depth / ref.depth_scale).astype(np.uint16), z16)
    ((_, _, color),) = ref.of("color")
    np.testing.assert_array_equal(frames[0].color, color)


W, H = 64, 48


def rot(axis: int, a: float) -> np.ndarray:
    r = np.eye(3)
    i, j = [k for k in range(3) if k != axis]
    r[i, i], r[i, j], r[j, i], r[j, j] = np.cos(a), -np.sin(a), np.sin(a), np.cos(a)
    return r


def _extrinsics(r: np.ndarray, t: list[float]):
    ext = rs.extrinsics()
    ext.rotation, ext.translation = list(r.T.reshape(-1)), t  # column-major
    return ext


def _intrinsics(fx: float, fy: float, cx: float, cy: float):
    k = rs.intrinsics()
    k.width, k.height, k.fx, k.fy, k.ppx, k.ppy = W, H, fx, fy, cx, cy
    k.model, k.coeffs = rs.distortion.brown_conrady, [0.0] * 5
    return k


def _video(kind, uid: int, fmt, bpp: int, k):
    v = rs.video_stream()
    v.type, v.index, v.uid, v.width, v.height, v.fps, v.bpp, v.fmt, v.intrinsics = kind, 0, uid, W, H, 30, bpp, fmt, k
    return v


def _motion(kind, uid: int):
    mi = rs.motion_device_intrinsic()
    mi.data, mi.noise_variances, mi.bias_variances = [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0]], [0] * 3, [0] * 3
    v = rs.motion_stream()
    v.type, v.index, v.uid, v.fps, v.fmt, v.intrinsics = kind, 0, uid, 200, rs.format.motion_xyz32f, mi
    return v


DEPTH_TO_COLOR = (rot(2, 0.3), [0.05, 0.01, 0.0])
TRANSFORM = "geometry_msgs/msg/Transform"
DEPTH_TO_IMU = (rot(0, 0.2), [-0.01, 0.0, 0.02])


def _record_db3(path: Path, n: int) -> dict[str, object]:
    """Record n depth + color frames and an accel and a gyro sample per frame from a pyrealsense2
    software_device (an emulated D455-like camera) to a .db3, as SDK >= 2.58 writes them."""
    dev = rs.software_device()
    depth_s, color_s, motion_s = dev.add_sensor("Depth"), dev.add_sensor("Color"), dev.add_sensor("Motion")
    dk, ck = _intrinsics(50.0, 51.0, 31.5, 23.5), _intrinsics(60.0, 61.0, 32.0, 24.0)
    dp = depth_s.add_video_stream(_video(rs.stream.depth, 0, rs.format.z16, 2, dk))
    cp = color_s.add_video_stream(_video(rs.stream.color, 1, rs.format.rgb8, 3, ck))
    ap, gp = (
        motion_s.add_motion_stream(_motion(rs.stream.accel, 2)),
        motion_s.add_motion_stream(_motion(rs.stream.gyro, 3)),
    )
    depth_s.add_read_only_option(rs.option.depth_units, 0.001)
    dp.register_extrinsics_to(cp, _extrinsics(*DEPTH_TO_COLOR))
    for p in (ap, gp):
        dp.register_extrinsics_to(p, _extrinsics(*DEPTH_TO_IMU))
    recorder = rs.recorder(str(path), dev)
    queue = rs.frame_queue(50)
    for sensor, profiles in ((depth_s, dp), (color_s, cp), (motion_s, [ap, gp])):
        sensor.open(profiles)
        sensor.start(queue)
    rng = np.random.default_rng(7)
    pushed: dict[str, list[np.ndarray]] = {"depth": [], "color": [], "accel": [], "gyro": []}
    for i in range(n):
        stamp = 1000.0 + 33.0 * i
        for sensor, prof, img, bpp in (
            (depth_s, dp, rng.integers(0, 6000, (H, W), dtype=np.uint16), 2),
            (color_s, cp, rng.integers(0, 256, (H, W, 3), dtype=np.uint8), 3),
        ):
            f = rs.software_video_frame()
            f.pixels, f.bpp, f.stride, f.timestamp = img, bpp, W * bpp, stamp
            f.domain, f.frame_number, f.profile = rs.timestamp_domain.hardware_clock, i, prof.as_video_stream_profile()
            sensor.on_video_frame(f)
            pushed["depth" if bpp == 2 else "color"].append(img)
        for name, prof, value in (("accel", ap, [0.1, -9.8, 0.3 + i]), ("gyro", gp, [0.01, 0.02, 0.5 * i])):
            f, v = rs.software_motion_frame(), rs.vector()
            v.x, v.y, v.z = value
            f.data, f.timestamp, f.domain = v, stamp, rs.timestamp_domain.hardware_clock
            f.frame_number, f.profile = i, prof.as_motion_stream_profile()
            motion_s.on_motion_frame(f)
            pushed[name].append(np.array(value, np.float32).astype(float))
        time.sleep(0.03)
    for sensor in (depth_s, color_s, motion_s):
        sensor.stop()
        sensor.close()
    del recorder
    return {"pushed": pushed, "depth_k": dk, "color_k": ck}


def test_realsense_db3_from_emulated_camera(tmp_path: Path) -> None:
    path = tmp_path / "rec.db3"
    expected = _record_db3(path, n=3)
    pushed = expected["pushed"]
    with open_source(path) as src:
        assert src.recording.format == "rosbag2 (sqlite3)"
        assert src.streams.imu is None and "Accel_0" in src.streams.accel and "Gyro_0" in src.streams.gyro
        frames = list(src.frames())
    assert len(frames) == 3 and src.pairing.pairs == 3
    for i, f in enumerate(frames):
        np.testing.assert_array_equal(np.rint(f.depth * 1000).astype(np.uint16), pushed["depth"][i])
        np.testing.assert_array_equal(f.color, pushed["color"][i])
        _assert_intrinsics(f.depth_intrinsics, expected["depth_k"])
        _assert_intrinsics(f.color_intrinsics, expected["color_k"])
        np.testing.assert_allclose(f.depth_to_color.rotation, DEPTH_TO_COLOR[0], atol=1e-6)
        np.testing.assert_allclose(f.depth_to_color.translation, DEPTH_TO_COLOR[1], atol=1e-6)
    assert src.pairing.method == "frame number" and src.summary()["clock"] == "device timestamp"
    assert [f.stamp_ns for f in frames] == [(1000 + 33 * i) * 1_000_000 for i in range(3)]  # device clock, ms
    # librealsense 2.59 records no extrinsics for the motion streams (pyrealsense2's own playback of the file
    # cannot give depth -> accel either); librealsense reports motion data in the depth sensor's axes, so the
    # samples reach the color frame through the depth -> color rotation, and the summary says so
    r = DEPTH_TO_COLOR[0]
    for i, f in enumerate(frames):  # one gyro reading per frame, at the stamp of an accel reading
        assert [s.stamp_ns for s in f.imu] == [f.stamp_ns]
        np.testing.assert_allclose(f.imu[0].linear_acceleration, r @ pushed["accel"][i], atol=1e-9)
        np.testing.assert_allclose(f.imu[0].angular_velocity, r @ pushed["gyro"][i], atol=1e-9)
    # `semcli info` reports the united samples, their rate (3 samples over 66 ms) and the assumption
    result = CliRunner().invoke(app, ["info", str(path), "--json"])
    assert result.exit_code == 0, result.output
    imu = json.loads(result.stdout)["imu"]
    assert imu["recorded"] == 6 and imu["samples"] == 3 and imu["in_color_frame"] is True
    assert imu["rate_hz"] == pytest.approx(2 / 0.066) and "no motion extrinsics" in imu["extrinsics"]
    table = CliRunner().invoke(app, ["info", str(path)], env={"COLUMNS": "200"}).stdout
    assert "3 samples, 30 Hz" in table and "by frame number" in table and "no motion extrinsics" in table


def _sdk_bag(path: Path, messages: list[tuple[str, str, object, int]]) -> None:
    """ROS 2 message objects written as a ROS 1 bag, as librealsense's rosbag v3 writer lays them out."""
    store, noetic = m.typestore(), get_typestore(Stores.ROS1_NOETIC)
    with Ros1Writer(path) as w:
        conns: dict[str, object] = {}
        for topic, typ, msg, t in messages:
            if topic not in conns:
                conns[topic] = w.add_connection(topic, typ, typestore=noetic)
            w.write(conns[topic], t, bytes(store.cdr_to_ros1(store.serialize_cdr(msg, typ), typ)))


def _transform(t: RigidTransform) -> object:
    return m.transform_stamped_msg(0, "", "", t).transform


def test_sdk_bag_imu_reaches_the_color_frame_through_its_motion_extrinsics(tmp_path: Path) -> None:
    """A .bag with Accel/Gyro extrinsics (``<Type>_0/tf/0`` holds T_stream_ref, here ref = depth)."""
    color_depth = RigidTransform(rot(2, 0.3), np.array([0.05, 0.01, 0.0]))
    accel_depth = RigidTransform(rot(0, 0.2) @ rot(1, -0.4), np.array([-0.01, 0.0, 0.02]))
    dev = "/device_0/sensor_"
    ns = 1_000_000_000
    zero = np.zeros(3)
    accel = {5: [1.0, -9.0, 0.5], 25: [3.0, -9.4, 0.1]}  # ms -> m/s²
    gyro = {10: [0.1, 0.2, 0.3], 20: [-0.3, 0.0, 0.6]}  # ms -> rad/s
    depth_mm = np.arange(W * H, dtype=np.uint16).reshape(H, W)
    rgb = np.full((H, W, 3), 7, np.uint8)
    msgs = [
        (f"{dev}0/Depth_0/info/camera_info", m.CAMERA_INFO, m.camera_info_msg(0, "", DEPTH_K), ns),
        (f"{dev}1/Color_0/info/camera_info", m.CAMERA_INFO, m.camera_info_msg(0, "", COLOR_K), ns),
        (f"{dev}0/Depth_0/tf/0", TRANSFORM, _transform(RigidTransform.identity()), ns),
        (f"{dev}1/Color_0/tf/0", TRANSFORM, _transform(color_depth), ns),
        (f"{dev}2/Accel_0/tf/0", TRANSFORM, _transform(accel_depth), ns),
        (f"{dev}2/Gyro_0/tf/0", TRANSFORM, _transform(accel_depth), ns),
    ]
    for t, a in accel.items():
        sample = ImuSample(t * 1_000_000, np.array(a), zero)
        msgs.append((f"{dev}2/Accel_0/imu/data", m.IMU_MSG, m.imu_msg("", sample, 0, 0), ns + t * 1_000_000))
    for t, w in gyro.items():
        sample = ImuSample(t * 1_000_000, zero, np.array(w))
        msgs.append((f"{dev}2/Gyro_0/imu/data", m.IMU_MSG, m.imu_msg("", sample, 0, 0), ns + t * 1_000_000))
    msgs += [
        (f"{dev}0/Depth_0/image/data", m.IMAGE, m.image_msg(30_000_000, "", depth_mm, "16UC1"), ns + 30_000_000),
        (f"{dev}1/Color_0/image/data", m.IMAGE, m.image_msg(30_000_000, "", rgb, "rgb8"), ns + 30_000_000),
    ]
    path = tmp_path / "imu.bag"
    _sdk_bag(path, sorted(msgs, key=lambda x: x[3]))
    with open_source(path) as src:
        (frame,) = list(src.frames())
        imu = src.summary()["imu"]
    np.testing.assert_allclose(frame.depth_to_color.matrix, color_depth.matrix, atol=1e-12)
    r_color_accel = color_depth.rotation @ accel_depth.rotation.T
    assert [s.stamp_ns for s in frame.imu] == [10_000_000, 20_000_000]  # one per gyro reading
    for s, t in zip(frame.imu, gyro, strict=True):
        a = np.array(accel[5]) + (t - 5) / 20 * (np.array(accel[25]) - np.array(accel[5]))  # linear in time
        np.testing.assert_allclose(s.linear_acceleration, r_color_accel @ a, atol=1e-12)
        np.testing.assert_allclose(s.angular_velocity, r_color_accel @ np.array(gyro[t]), atol=1e-12)
    assert imu["samples"] == 2 and imu["recorded"] == 4 and imu["extrinsics"] == "motion extrinsics from the file"


def test_stray_trailing_bytes_are_dropped(tmp_path: Path) -> None:
    w: Written = write_session(tmp_path / "s.mcap", n=2)
    bag = tmp_path / "stray.bag"
    write_ros1(bag, w, stray_bytes=b"\x01\x02\x03\x04")
    with AnyReader([bag]) as reader:  # the quirk is real: a strict deserialiser refuses these messages
        conn = next(c for c in reader.connections if c.msgtype == m.IMAGE)
        raw = next(reader.messages(connections=[conn]))[2]
        with pytest.raises(Exception, match="size mismatch"):
            reader.deserialize(raw, conn.msgtype)
    with open_source(bag) as src:
        frames = list(src.frames())
        assert src.recording.trimmed_messages > 0
    for f, rgb, mm in zip(frames, w.color, w.depth_mm, strict=True):
        np.testing.assert_array_equal(f.color, rgb)
        np.testing.assert_array_equal(np.rint(f.depth * 1000).astype(np.uint16), mm)
