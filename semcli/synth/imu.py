"""IMU readings consistent with a trajectory: specific force (incl. gravity) and angular rate in the IMU frame.

Derivatives come from central differences of the smooth pose function (step 1 ms, errors ~1e-6 m/s²);
noise and constant biases follow the D455's BMI055 (accel ~150 µg/√Hz, gyro ~0.014 °/s/√Hz).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from semcli.frame import GRAVITY, ImuSample
from semcli.geometry import RigidTransform, rotation_vector

RATE_HZ = 200.0
_H = 1e-3


@dataclass(frozen=True)
class ImuNoise:
    """White noise σ per sample and the σ of the constant biases drawn once per session."""

    accel_sigma: float = 150e-6 * GRAVITY * np.sqrt(RATE_HZ / 2.0)
    gyro_sigma: float = np.radians(0.014) * np.sqrt(RATE_HZ / 2.0)
    accel_bias_sigma: float = 0.02
    gyro_bias_sigma: float = 1e-3


def ideal_imu(pose_map_imu: Callable[[float], RigidTransform], t: float) -> tuple[np.ndarray, np.ndarray]:
    """Noise-free (specific force, angular rate) in the IMU frame at time t: f = Rᵀ(a − g), ω from Rᵀ(t−h)R(t+h)."""
    before, now, after = pose_map_imu(t - _H), pose_map_imu(t), pose_map_imu(t + _H)
    accel = (after.translation - 2.0 * now.translation + before.translation) / _H**2
    specific_force = now.rotation.T @ (accel - np.array([0.0, 0.0, -GRAVITY]))
    rate = rotation_vector(before.rotation.T @ after.rotation) / (2.0 * _H)
    return specific_force, rate


def imu_samples(
    pose_map_imu: Callable[[float], RigidTransform],
    t0: float,
    t1: float,
    start_ns: int,
    noise: ImuNoise,
    rng: np.random.Generator,
) -> list[ImuSample]:
    """Samples at RATE_HZ over [t0, t1) with white noise and a per-session bias; stamps = start_ns + t."""
    accel_bias = rng.normal(0.0, noise.accel_bias_sigma, 3)
    gyro_bias = rng.normal(0.0, noise.gyro_bias_sigma, 3)
    out = []
    for i in range(int(np.ceil((t1 - t0) * RATE_HZ))):
        t = t0 + i / RATE_HZ
        f, w = ideal_imu(pose_map_imu, t)
        out.append(
            ImuSample(
                stamp_ns=start_ns + round(t * 1e9),
                linear_acceleration=f + accel_bias + rng.normal(0.0, noise.accel_sigma, 3),
                angular_velocity=w + gyro_bias + rng.normal(0.0, noise.gyro_sigma, 3),
            )
        )
    return out
