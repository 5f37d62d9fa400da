"""The D455 stereo depth error model: Gaussian disparity noise and the pixels a stereo camera cannot measure.

RMS depth error = z² · subpixel / (f · baseline) (Intel D400 datasheet; "Tuning depth cameras for best
performance"): baseline 0.095 m, subpixel 0.08 px, f ≈ 447 px at 848x480, so σ_z ≈ 0.00188 · z² m.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from semcli.synth.camera import BASELINE, d455_intrinsics


@dataclass(frozen=True)
class DepthNoise:
    """Stereo parameters of the simulated depth stream (the real D455 depth focal length, whatever the render
    size), the valid depth range and an optional disparity quantisation step (px)."""

    baseline: float = BASELINE
    subpixel: float = 0.08
    focal_px: float = d455_intrinsics().fx
    min_depth: float = 0.4
    max_depth: float = 10.0
    disparity_step: float = 1.0 / 32.0
    """Disparity resolution (px): the D4 stereo ASIC reports 1/32 px steps; 0 keeps it continuous."""

    def sigma(self, z: np.ndarray) -> np.ndarray:
        """RMS depth error (m) at depth z (m)."""
        return np.asarray(z) ** 2 * self.subpixel / (self.focal_px * self.baseline)


def noisy_depth(depth: np.ndarray, measurable: np.ndarray, noise: DepthNoise, rng: np.random.Generator) -> np.ndarray:
    """(H, W) float32 depth (m) as the D455 reports it: disparity noise, 0 where unmeasurable or out of range.

    ``measurable``: pixels whose surface point both imagers see (no occlusion shadow, inside both views)."""
    fb = noise.focal_px * noise.baseline
    ok = measurable & (depth > 0)
    disparity = np.where(ok, fb / np.where(ok, depth, 1.0), 0.0) + rng.normal(0.0, noise.subpixel, depth.shape)
    if noise.disparity_step > 0:
        disparity = np.rint(disparity / noise.disparity_step) * noise.disparity_step
    ok &= disparity > 0
    z = np.where(ok, fb / np.where(ok, disparity, 1.0), 0.0)
    ok &= (z >= noise.min_depth) & (z <= noise.max_depth)
    return np.where(ok, z, 0.0).astype(np.float32)


def depth_millimetres(depth: np.ndarray) -> np.ndarray:
    """16UC1 depth (mm, 0 invalid) from metres, as the RealSense driver publishes it."""
    return np.clip(np.rint(np.asarray(depth, float) * 1000.0), 0, 65535).astype(np.uint16)
