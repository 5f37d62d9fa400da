"""The simulated D455's depth errors (stereo disparity noise, flying pixels, holes) and its published pose error.

RMS depth error = z² · subpixel / (f · baseline) (Intel D400 datasheet; "Tuning depth cameras for best
performance"): baseline 0.095 m, subpixel 0.08 px, f ≈ 447 px at 848x480, so σ_z ≈ 0.00188 · z² m. A real
stereo matcher aggregates its matching cost over a window, so neighbouring pixels' disparity errors are
correlated (``correlation_px``); at a depth edge the window mixes foreground and background and the camera
reports a depth between them (flying pixels); dark and glossy surfaces give it no texture to match (holes).
These are the generator's own choices: the estimator (semcli.pipeline) must not read them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage
from scipy.spatial.transform import Rotation

from semcli.geometry import RigidTransform
from semcli.synth.camera import BASELINE, d455_intrinsics


@dataclass(frozen=True)
class DepthNoise:
    """Stereo parameters of the simulated depth stream (the real D455 depth focal length, whatever the render
    size), the valid depth range, disparity quantisation and the realistic error sources (all off by default:
    independent per-pixel noise)."""

    baseline: float = BASELINE
    subpixel: float = 0.08
    focal_px: float = d455_intrinsics().fx
    min_depth: float = 0.4
    max_depth: float = 10.0
    disparity_step: float = 1.0 / 32.0
    """Disparity resolution (px): the D4 stereo ASIC reports 1/32 px steps; 0 keeps it continuous."""
    correlation_px: float = 0.0
    """σ (px) of the Gaussian that smooths the disparity noise field (rescaled to keep ``subpixel`` RMS per pixel);
    0 = independent pixels."""
    flying_fraction: float = 0.0
    """Share of the pixels beside a depth jump that report a depth between the two surfaces."""
    flying_jump: float = 0.05
    """Relative depth difference between 4-neighbours that counts as a depth jump."""
    hole_dark_level: float = 0.0
    """Pixels darker than this (color luminance, 0-1) lose their depth in blobs; 0 = none."""
    hole_glossy_deg: float = 0.0
    """Tiled surfaces lose their depth where the mirror reflection of the light is within this angle of the view
    ray (a saturated highlight); 0 = none."""

    def sigma(self, z: np.ndarray) -> np.ndarray:
        """RMS depth error (m) at depth z (m)."""
        return np.asarray(z) ** 2 * self.subpixel / (self.focal_px * self.baseline)


STEREO_NOISE = DepthNoise(
    correlation_px=1.5, flying_fraction=0.5, flying_jump=0.05, hole_dark_level=0.12, hole_glossy_deg=6.0
)
"""`semcli synth --depth-noise stereo`: correlated disparity noise, flying pixels and holes."""


@dataclass(frozen=True)
class PoseError:
    """Error of the published /tf pose: a Gauss-Markov random walk (AR(1)) per axis with stationary std
    ``rotation_deg`` (about map axes, at the camera) and ``translation_m`` and correlation time ``drift_s``
    (0 = a fresh error every frame), as a SLAM pose drifts and is pulled back by its corrections."""

    rotation_deg: float = 0.0
    translation_m: float = 0.0
    drift_s: float = 0.0

    @property
    def enabled(self) -> bool:
        """Whether the published poses differ from the true ones."""
        return self.rotation_deg > 0 or self.translation_m > 0


def pose_errors(error: PoseError, frames: int, fps: float, rng: np.random.Generator) -> np.ndarray:
    """(frames, 6) rotation vector (rad, map frame) and translation (m) errors of the published poses."""
    rho = float(np.exp(-1.0 / (fps * error.drift_s))) if error.drift_s > 0 else 0.0
    scale = np.r_[np.full(3, np.radians(error.rotation_deg)), np.full(3, error.translation_m)]
    out = np.empty((frames, 6))
    state = rng.standard_normal(6)
    for i in range(frames):
        out[i] = state * scale
        state = rho * state + np.sqrt(1.0 - rho * rho) * rng.standard_normal(6)
    return out


def perturbed(pose: RigidTransform, err: np.ndarray) -> RigidTransform:
    """``pose`` rotated by the rotation vector err[:3] about its own origin (map axes) and shifted by err[3:]."""
    rot = Rotation.from_rotvec(err[:3]).as_matrix() @ np.asarray(pose.rotation, float)
    return RigidTransform(rot, np.asarray(pose.translation, float) + err[3:])


def _smooth_field(shape: tuple[int, int], sigma_px: float, rng: np.random.Generator) -> np.ndarray:
    """Unit-variance Gaussian noise, smoothed by a Gaussian of ``sigma_px`` pixels (white when 0)."""
    white = rng.standard_normal(shape)
    if sigma_px <= 0:
        return white
    impulse = np.zeros((int(8 * sigma_px) + 1,) * 2)
    impulse[impulse.shape[0] // 2, impulse.shape[1] // 2] = 1.0
    gain = np.sqrt((ndimage.gaussian_filter(impulse, sigma_px) ** 2).sum())  # std of smoothed unit white noise
    return ndimage.gaussian_filter(white, sigma_px, mode="reflect") / gain


def flying_pixels(exact: np.ndarray, noise: DepthNoise, rng: np.random.Generator) -> np.ndarray:
    """Depth with a share of the pixels beside depth jumps moved to a random depth between the two surfaces."""
    if noise.flying_fraction <= 0:
        return exact
    out = exact.copy()
    padded = np.pad(exact, 1, mode="edge")  # the image border has no neighbour beyond it
    h, w = exact.shape
    for other in (padded[:-2, 1:-1], padded[2:, 1:-1], padded[1:-1, :-2], padded[1:-1, 2:]):
        jump = (exact > 0) & (other > 0) & (np.abs(other - exact) > noise.flying_jump * np.minimum(exact, other))
        pick = jump & (rng.random((h, w)) < noise.flying_fraction / 4)
        mix = rng.random((h, w)).astype(exact.dtype)
        out = np.where(pick, (1 - mix) * exact + mix * other, out)
    return out


def depth_holes(color: np.ndarray, glossy: np.ndarray, noise: DepthNoise, rng: np.random.Generator) -> np.ndarray:
    """(H, W) bool: pixels without depth on dark surfaces (in blobs of a few pixels) and on glossy highlights.

    ``glossy``: the pixels of a glossy highlight (from the renderer's geometry)."""
    holes = np.zeros(color.shape[:2], bool)
    if noise.hole_dark_level > 0:
        lum = (color.astype(np.float64) / 255.0) @ np.array([0.2126, 0.7152, 0.0722])
        blobs = _smooth_field(lum.shape, 2.0, rng) > 0.0
        holes |= (lum < noise.hole_dark_level) & blobs
    return holes | glossy


def noisy_depth(
    depth: np.ndarray,
    measurable: np.ndarray,
    noise: DepthNoise,
    rng: np.random.Generator,
    holes: np.ndarray | None = None,
) -> np.ndarray:
    """(H, W) float32 depth (m) as the D455 reports it: disparity noise, 0 where unmeasurable or out of range.

    ``measurable``: pixels whose surface point both imagers see (no occlusion shadow, inside both views);
    ``holes``: further pixels without depth (depth_holes)."""
    fb = noise.focal_px * noise.baseline
    ok = measurable & (depth > 0)
    if holes is not None:
        ok &= ~holes
    surface = flying_pixels(depth, noise, rng)
    field = _smooth_field(depth.shape, noise.correlation_px, rng) if noise.correlation_px > 0 else None
    white = rng.normal(0.0, noise.subpixel, depth.shape) if field is None else noise.subpixel * field
    disparity = np.where(ok, fb / np.where(ok, surface, 1.0), 0.0) + white
    if noise.disparity_step > 0:
        disparity = np.rint(disparity / noise.disparity_step) * noise.disparity_step
    ok &= disparity > 0
    z = np.where(ok, fb / np.where(ok, disparity, 1.0), 0.0)
    ok &= (z >= noise.min_depth) & (z <= noise.max_depth)
    return np.where(ok, z, 0.0).astype(np.float32)
