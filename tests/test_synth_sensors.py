"""The D455 depth noise and IMU models against the datasheet formula and analytic motion."""

from __future__ import annotations

import numpy as np
import pytest

from semcli.geometry import RigidTransform
from semcli.session.images import depth_millimetres
from semcli.synth.camera import Trajectory, make_trajectory
from semcli.synth.imu import GRAVITY, ImuNoise, ideal_imu, imu_samples
from semcli.synth.noise import (
    DepthNoise,
    PoseError,
    flying_pixels,
    noisy_depth,
    perturbed,
    pose_errors,
)
from semcli.synth.scene import StairsParams

F_848 = 424.0 / np.tan(np.radians(43.5))


@pytest.mark.parametrize("z", [1.0, 2.5, 4.0])
def test_depth_noise_rms_follows_the_stereo_formula(z: float) -> None:
    depth = np.full((300, 400), z, np.float32)
    out = noisy_depth(depth, np.ones(depth.shape, bool), DepthNoise(), np.random.default_rng(1))
    expected = z**2 * 0.08 / (F_848 * 0.095)  # Intel D400 RMS error, 0.08 px subpixel, 95 mm baseline
    assert np.all(out > 0)
    assert out.mean() == pytest.approx(z, abs=3 * expected / np.sqrt(out.size) + 2e-4)
    assert out.std() == pytest.approx(expected, rel=0.03)


def test_disparity_is_quantised_to_one_32nd_pixel() -> None:
    out = noisy_depth(
        np.full((50, 50), 2.0, np.float32), np.ones((50, 50), bool), DepthNoise(), np.random.default_rng(2)
    )
    disparity_steps = F_848 * 0.095 / out.astype(float) * 32
    np.testing.assert_allclose(disparity_steps, np.rint(disparity_steps), atol=1e-3)


def test_invalid_depth_where_unmeasurable_too_near_or_too_far() -> None:
    depth = np.array([[0.3, 1.0, 1.0, 12.0, 0.0]], np.float32)
    measurable = np.array([[True, True, False, True, True]])
    out = noisy_depth(depth, measurable, DepthNoise(), np.random.default_rng(3))
    assert out[0, 1] > 0
    assert out[0, [0, 2, 3, 4]].tolist() == [0, 0, 0, 0]
    assert depth_millimetres(np.array([1.2344, 0.0, 70.0])).tolist() == [1234, 0, 65535]


def _still(pitch: float, bob: float = 0.0) -> Trajectory:
    return Trajectory(StairsParams(), 10.0, height=1.0, pitch=pitch, speed=0.0, bob=bob, sway=0.0, step_rate=1.5)


def test_imu_at_rest_measures_gravity_in_the_optical_frame() -> None:
    """Camera pitched down by θ: optical y (image down) = (−sinθ, 0, −cosθ), z = (cosθ, 0, −sinθ) in the map,
    so the specific force +g·up reads (0, −g cosθ, −g sinθ)."""
    theta = np.radians(30)
    link_optical = RigidTransform(np.array([[0.0, 0, 1], [-1, 0, 0], [0, -1, 0]]), np.zeros(3))
    f, w = ideal_imu(lambda t: _still(theta).pose(t).compose(link_optical), 1.0)
    np.testing.assert_allclose(f, [0.0, -GRAVITY * np.cos(theta), -GRAVITY * np.sin(theta)], atol=1e-4)
    np.testing.assert_allclose(w, 0.0, atol=1e-9)


def test_imu_specific_force_follows_the_vertical_bob() -> None:
    """Level camera bobbing z = h + b sin(ωt + φ): the optical y axis points down, so f_y = −(g + z̈)."""
    traj = _still(0.0, bob=0.02)
    link_optical = RigidTransform(np.array([[0.0, 0, 1], [-1, 0, 0], [0, -1, 0]]), np.zeros(3))
    omega = 2 * np.pi * traj.step_rate
    for t in (0.1, 0.37, 0.8):
        f, _ = ideal_imu(lambda s: traj.pose(s).compose(link_optical), t)
        z_acc = -0.02 * omega**2 * np.sin(omega * t)
        assert f[1] == pytest.approx(-(GRAVITY + z_acc), abs=1e-3)


def test_imu_samples_run_at_200_hz_with_the_configured_noise() -> None:
    traj = _still(np.radians(20))
    noise = ImuNoise(accel_bias_sigma=0.0, gyro_bias_sigma=0.0)
    samples = imu_samples(traj.pose, 0.0, 2.0, 1000, noise, np.random.default_rng(4))
    assert len(samples) == 400
    assert np.diff([s.stamp_ns for s in samples]).tolist() == [5_000_000] * 399
    gyro = np.array([s.angular_velocity for s in samples])
    assert gyro.std(axis=0) == pytest.approx([noise.gyro_sigma] * 3, rel=0.2)


@pytest.mark.parametrize(("mount", "low", "high"), [("handheld", 1.2, 1.45), ("robot", 0.5, 0.7)])
def test_trajectories_approach_and_climb_the_stairs(mount: str, low: float, high: float) -> None:
    """Start 2 m before the first riser at rest, end on the stairs: the height gain is the rise of the treads
    underfoot (feet 0.25 m behind the camera; gait bob ≤ 1.2 cm, smoothing ≤ half a riser)."""
    st = StairsParams()
    traj = make_trajectory(np.random.default_rng(0), st, 8.0, mount)
    start, end = traj.pose(0.0).translation, traj.pose(8.0).translation
    assert start[0] == pytest.approx(st.x0 - 2.0) and low - 0.02 <= start[2] <= high + 0.02
    treads_underfoot = np.floor((end[0] - 0.25 - st.x0) / st.tread) + 1
    assert treads_underfoot >= 4
    assert end[2] - start[2] == pytest.approx(treads_underfoot * st.riser, abs=0.5 * st.riser + 0.025)
    forward = traj.pose(4.0).rotation[:, 0]  # camera_link x: ahead and 20-45 degrees down
    assert forward[0] > 0.7 and -np.sin(np.radians(45)) < forward[2] < -np.sin(np.radians(20))


def test_correlated_disparity_noise_keeps_its_rms_and_correlates_neighbours() -> None:
    """Smoothed disparity noise: the per-pixel RMS of the stereo formula, strongly correlated 1 px apart and not
    20 px apart (white noise: uncorrelated at 1 px)."""
    z = np.full((300, 400), 2.0, np.float32)
    ok = np.ones(z.shape, bool)
    noise = DepthNoise(disparity_step=0.0, correlation_px=1.5)
    err = noisy_depth(z, ok, noise, np.random.default_rng(0)).astype(np.float64) - 2.0
    assert err.std() == pytest.approx(float(noise.sigma(2.0)), rel=0.05)

    def corr(e: np.ndarray, lag: int) -> float:
        return float(np.corrcoef(e[:, :-lag].ravel(), e[:, lag:].ravel())[0, 1])

    assert corr(err, 1) > 0.7 and abs(corr(err, 20)) < 0.05
    white = noisy_depth(z, ok, DepthNoise(disparity_step=0.0), np.random.default_rng(0)).astype(np.float64) - 2.0
    assert abs(corr(white, 1)) < 0.05


def test_flying_pixels_lie_between_the_surfaces_of_a_depth_edge() -> None:
    exact = np.where(np.arange(100)[None, :] < 50, 1.0, 3.0) * np.ones((60, 1), np.float32)
    out = flying_pixels(exact.astype(np.float32), DepthNoise(flying_fraction=1.0), np.random.default_rng(1))
    moved = out != exact
    assert moved.any() and set(np.nonzero(moved)[1]) <= {49, 50}  # only the pixels beside the edge
    assert np.all((out[moved] > 1.0) & (out[moved] < 3.0))


def test_pose_error_is_a_random_walk_with_the_given_std() -> None:
    err = pose_errors(PoseError(0.2, 0.01, drift_s=1.0), 20000, 10.0, np.random.default_rng(2))
    np.testing.assert_allclose(np.degrees(err[:, :3].std(axis=0)), 0.2, rtol=0.1)
    np.testing.assert_allclose(err[:, 3:].std(axis=0), 0.01, rtol=0.1)
    lag1 = np.corrcoef(err[:-1, 5], err[1:, 5])[0, 1]
    assert lag1 == pytest.approx(np.exp(-0.1), abs=0.03)  # 10 fps, 1 s correlation time
    white = pose_errors(PoseError(0.2, 0.01), 20000, 10.0, np.random.default_rng(2))
    assert abs(np.corrcoef(white[:-1, 5], white[1:, 5])[0, 1]) < 0.03
    pose = RigidTransform(np.eye(3), np.array([1.0, 2.0, 3.0]))
    moved = perturbed(pose, np.array([0.0, 0.0, np.pi / 2, 0.1, 0.0, -0.2]))
    np.testing.assert_allclose(moved.translation, [1.1, 2.0, 2.8])
    np.testing.assert_allclose(moved.rotation @ [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], atol=1e-12)
