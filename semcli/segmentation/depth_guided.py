"""Depth-guided upsampling of the dense head's labels (joint bilateral upsampling, Kopf et al. 2007, with depth as
the guide): the head sees the image at stride 4 of its square input, so a plain resize of its logits puts every
class edge somewhere between two samples, up to ~8 px off at 640 px width. At a depth edge those pixels belong to
the far surface but take the near object's class (a stair tread painted on the floor behind it), and the point
cloud then carries the wrong class metres away from the object.

Each image pixel p combines the logits of the 4x4 head samples q around it with weights
exp(−d²/2σ_s²) · (1 + u²)⁻², u = (z_p − z_q)/(σ_r·z_p): d the distance to q in head samples (σ_s = SPATIAL_SIGMA),
z_q the depth at q's centre, σ_r the relative depth scale (``segmenter.depth_guide``; a D455's noise is ~1% at
3 m, another surface tens of per cent away). A sample on another surface than p's hardly counts, so the labels
follow the depth edges. Where p or q has no depth the depth factor is 1; where every sample is on another surface
the spatial weights alone decide. A pixel whose 16 samples all have the same argmax keeps it (any convex
combination of logit vectors that share their largest component keeps that component largest): only the band
along class edges is computed.
"""

from __future__ import annotations

import numpy as np
from numba import njit

SPATIAL_SIGMA = 0.7
"""σ of the spatial weight in head samples: about bilinear interpolation's reach, over 4x4 samples."""
TAPS = 4
"""Samples per axis around a pixel: offsets −1..+2 from the sample at or before it."""
ALL_FAR = 1e-3
"""A depth-weighted sum below this share of the spatial one means every sample is on another surface (none within
u ≈ 5.6, 28% of the pixel's depth at σ_r = 0.05): the spatial weights decide."""


def _taps(n_out: int, n_in: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per output pixel along one axis: the window's first head sample (floor of the half-pixel source coordinate,
    less 1, from −2), the TAPS clipped sample indices and their spatial weights exp(−d²/2σ_s²)."""
    src = (np.arange(n_out) + 0.5) * (n_in / n_out) - 0.5
    first = np.floor(src).astype(np.int64) - 1
    offsets = first[:, None] + np.arange(TAPS)[None, :]
    weights = np.exp(-((offsets - src[:, None]) ** 2) / (2 * SPATIAL_SIGMA**2))
    return first, np.clip(offsets, 0, n_in - 1), weights


@njit(cache=True, error_model="numpy")
def _uniform_windows(best: np.ndarray) -> np.ndarray:
    """(h + 2, w + 2) bool: whether the TAPS x TAPS window of head samples whose first sample, before clipping to
    the head, is (i − 2, j − 2) has one argmax class."""
    h, w = best.shape
    out = np.zeros((h + 2, w + 2), np.bool_)
    for i in range(h + 2):
        for j in range(w + 2):
            first = best[min(max(i - 2, 0), h - 1), min(max(j - 2, 0), w - 1)]
            same = True
            for a in range(TAPS):
                ii = min(max(i - 2 + a, 0), h - 1)
                for b in range(TAPS):
                    if best[ii, min(max(j - 2 + b, 0), w - 1)] != first:
                        same = False
            out[i, j] = same
    return out


@njit(cache=True, error_model="numpy")
def guided_labels(
    logits: np.ndarray,
    best: np.ndarray,
    depth: np.ndarray,
    sample_depth: np.ndarray,
    relative_sigma: float,
    row_first: np.ndarray,
    row_taps: np.ndarray,
    row_weights: np.ndarray,
    col_first: np.ndarray,
    col_taps: np.ndarray,
    col_weights: np.ndarray,
    out: np.ndarray,
) -> None:
    """Write the (H, W) uint8 argmax class of the depth-guided upsampling (module docstring) into ``out``.

    ``logits``: (h, w, C) float32 channels-last head output, ``best`` its argmax; ``depth``: (H, W) float32
    metres, 0 where unknown; ``sample_depth``: (h, w) float32, the depth at each head sample's centre; the row and
    column taps from _taps. The depth weight is the rational (1 + u²)⁻² of u = Δz/(σ_r·z): about exp(−2u²) near 0
    (a Gaussian of σ_r·z/2) with no exp per sample, 6.2e-6 at u = 20 (another surface 2 m behind a pixel at 2 m,
    σ_r 0.05)."""
    nclass = logits.shape[2]
    rows, cols = depth.shape
    uniform = _uniform_windows(best)
    acc = np.empty(nclass)
    for r in range(rows):
        ui = row_first[r] + 2
        for c in range(cols):
            if uniform[ui, col_first[c] + 2]:
                out[r, c] = best[row_taps[r, 0], col_taps[c, 0]]
                continue
            z = depth[r, c]
            inv = 1.0 / (relative_sigma * z) if z > 0 else 0.0
            for depth_weighted in (True, False):
                acc[:] = 0.0
                total = 0.0
                spatial_total = 0.0
                for a in range(TAPS):
                    ii = row_taps[r, a]
                    wy = row_weights[r, a]
                    for b in range(TAPS):
                        jj = col_taps[c, b]
                        weight = wy * col_weights[c, b]
                        spatial_total += weight
                        zq = sample_depth[ii, jj]
                        if depth_weighted and z > 0 and zq > 0:
                            u = (z - zq) * inv
                            q = 1.0 / (1.0 + u * u)
                            weight *= q * q
                        total += weight
                        for k in range(nclass):
                            acc[k] += weight * logits[ii, jj, k]
                if total > ALL_FAR * spatial_total:
                    break
            k0 = 0
            for k in range(1, nclass):
                if acc[k] > acc[k0]:
                    k0 = k
            out[r, c] = k0


def sample_centre_depth(depth: np.ndarray, h: int, w: int) -> np.ndarray:
    """(h, w) float32 depth at the image pixel nearest each head sample's centre (half-pixel convention)."""
    rows, cols = depth.shape
    r = np.clip(np.round((np.arange(h) + 0.5) * rows / h - 0.5).astype(np.int64), 0, rows - 1)
    c = np.clip(np.round((np.arange(w) + 0.5) * cols / w - 0.5).astype(np.int64), 0, cols - 1)
    return np.ascontiguousarray(depth[r[:, None], c[None, :]], np.float32)


def depth_guided_class_image(logits_hwc: np.ndarray, depth: np.ndarray, relative_sigma: float) -> np.ndarray:
    """(H, W) uint8 argmax class of (h, w, C) channels-last logits upsampled to ``depth``'s size, guided by it
    (``relative_sigma`` σ_r > 0)."""
    if not relative_sigma > 0:
        raise ValueError(f"depth-guided upsampling needs a relative depth scale > 0, got {relative_sigma}")
    logits = np.ascontiguousarray(logits_hwc, np.float32)
    z = np.ascontiguousarray(np.nan_to_num(depth, nan=0.0, posinf=0.0, neginf=0.0), np.float32)
    (h, w), (rows, cols) = logits.shape[:2], z.shape
    out = np.empty(z.shape, np.uint8)
    guided_labels(
        logits, np.ascontiguousarray(logits.argmax(axis=2)), z, sample_centre_depth(z, h, w), float(relative_sigma),
        *_taps(rows, h), *_taps(cols, w), out,
    )  # fmt: skip
    return out
