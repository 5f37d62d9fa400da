"""numba kernels for the per-point loops of the map stages (cloud, height, fusion).

Compiled in nopython mode with ``cache=True`` (once per machine) and without fastmath, so results follow
IEEE arithmetic; ``error_model="numpy"`` only drops Python's division-by-zero check (x/0 gives inf/nan as
in NumPy), which is what lets LLVM vectorise the loops. Points are passed as separate x/y/z rows (structure
of arrays) and each height loop writes one output, so those are plain SIMD loops; the cloud and fusion
passes are scalar (compaction, scatter into cells). The wrappers in cloud.py / height.py / fusion.py own the
API; these functions only do arithmetic on arrays.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

POLICY_INFLATE = 0
POLICY_KEEP_HIGHER = 1
EVIDENCE_FLOOR = 1e-20
"""Decayed class evidence below this is set to 0, so it never reaches float32 subnormals (slow arithmetic)."""

_JIT = {"cache": True, "error_model": "numpy"}


@njit(**_JIT)
def cloud_kernel(
    depth: np.ndarray,
    kd: np.ndarray,
    rotation: np.ndarray,
    translation: np.ndarray,
    kc: np.ndarray,
    class_image: np.ndarray,
    color: np.ndarray,
    stride: int,
    min_depth: float,
    max_depth: float,
    aligned: bool,
    want_color: bool,
    points: np.ndarray,
    depth_points: np.ndarray,
    labels: np.ndarray,
    colors: np.ndarray,
) -> int:
    """Back-project valid depth pixels, move them into the color frame and label them; returns the point count.

    ``kd``/``kc`` are (fx, fy, cx, cy) of depth / color; ``points``/``depth_points`` are (3, capacity) rows.
    Aligned: the class pixel is the depth pixel and ``depth_points`` is not written (the caller aliases it).
    """
    fx, fy, cx, cy = kd[0], kd[1], kd[2], kd[3]
    fxc, fyc, cxc, cyc = kc[0], kc[1], kc[2], kc[3]
    hc, wc = class_image.shape
    ray_x = ((np.arange(depth.shape[1]) - cx) / fx).astype(np.float32)  # X = ray_x[u]·Z, Y = ray_y[v]·Z
    ray_y = ((np.arange(depth.shape[0]) - cy) / fy).astype(np.float32)
    lo, hi = np.float32(min_depth), np.float32(max_depth)
    xs, ys, zs = points[0], points[1], points[2]
    n = 0
    if aligned:  # every pixel is written at n and kept by advancing n: no branch per pixel
        for v in range(0, depth.shape[0], stride):
            drow, crow, ry = depth[v], class_image[v], ray_y[v]
            for u in range(0, depth.shape[1], stride):
                z = drow[u]
                xs[n] = ray_x[u] * z
                ys[n] = ry * z
                zs[n] = z
                labels[n] = crow[u]
                if want_color:
                    colors[n, 0] = color[v, u, 0]
                    colors[n, 1] = color[v, u, 1]
                    colors[n, 2] = color[v, u, 2]
                n += (z >= lo) & (z <= hi)  # false for nan
        return n
    for v in range(0, depth.shape[0], stride):
        for u in range(0, depth.shape[1], stride):
            z = depth[v, u]
            if not (z >= lo and z <= hi):  # also rejects nan
                continue
            x = ray_x[u] * z
            y = ray_y[v] * z
            xc = rotation[0, 0] * x + rotation[0, 1] * y + rotation[0, 2] * z + translation[0]
            yc = rotation[1, 0] * x + rotation[1, 1] * y + rotation[1, 2] * z + translation[1]
            zc = rotation[2, 0] * x + rotation[2, 1] * y + rotation[2, 2] * z + translation[2]
            if zc <= 0.0:
                continue
            fu = fxc * xc / zc + cxc
            fv = fyc * yc / zc + cyc
            if not (fu >= -0.5 and fu < wc - 0.5 and fv >= -0.5 and fv < hc - 0.5):
                continue
            uc = math.floor(fu + 0.5)
            vc = math.floor(fv + 0.5)
            depth_points[0, n] = x
            depth_points[1, n] = y
            depth_points[2, n] = z
            xs[n] = xc
            ys[n] = yc
            zs[n] = zc
            labels[n] = class_image[vc, uc]
            if want_color:
                colors[n, 0] = color[vc, uc, 0]
                colors[n, 1] = color[vc, uc, 1]
                colors[n, 2] = color[vc, uc, 2]
            n += 1
    return n


@njit(**_JIT)
def affine_row(x: np.ndarray, y: np.ndarray, z: np.ndarray, r: np.ndarray, t: float, out: np.ndarray) -> None:
    """out = r·(x, y, z) + t per point: one row of a rigid transform."""
    r0, r1, r2 = r[0], r[1], r[2]
    for i in range(x.shape[0]):
        out[i] = r0 * x[i] + r1 * y[i] + r2 * z[i] + t


@njit(**_JIT)
def sensor_variance(
    xd: np.ndarray, yd: np.ndarray, zd: np.ndarray, noise: np.ndarray, g: np.ndarray, out: np.ndarray
) -> None:
    """out = J_S Σ_S J_Sᵀ = σ_ax²·(g·r)² + σ_lat²·(g_x² + g_y²), r = (x/z, y/z, 1), g = J_S in the depth frame."""
    f = np.float32
    a, b, c, d, e, lat = f(noise[0]), f(noise[1]), f(noise[2]), f(noise[3]), f(noise[4]), f(noise[5])
    g0, g1, g2 = f(g[0]), f(g[1]), f(g[2])
    lat_gain = g0 * g0 + g1 * g1
    if d == 0.0:
        for i in range(zd.shape[0]):
            z = zd[i]
            sa = a + b * (z - c) * (z - c)
            along = (g0 * xd[i] + g1 * yd[i]) / z + g2
            out[i] = sa * sa * along * along + lat * lat * z * z * lat_gain
    else:
        for i in range(zd.shape[0]):
            z = zd[i]
            sa = a + b * (z - c) * (z - c) + d * z**e
            along = (g0 * xd[i] + g1 * yd[i]) / z + g2
            out[i] = sa * sa * along * along + lat * lat * z * z * lat_gain


@njit(**_JIT)
def add_pose_variance(
    x: np.ndarray, y: np.ndarray, z: np.ndarray, m: np.ndarray, cov: np.ndarray, out: np.ndarray
) -> None:
    """out += J_Φ Σ_Φ J_Φᵀ with J_Φ = m·[p]× (m the height row of R_map_color), i.e. the vector p × m."""
    f = np.float32
    m0, m1, m2 = f(m[0]), f(m[1]), f(m[2])
    c00, c11, c22 = f(cov[0, 0]), f(cov[1, 1]), f(cov[2, 2])
    c01, c02, c12 = f(2.0 * cov[0, 1]), f(2.0 * cov[0, 2]), f(2.0 * cov[1, 2])
    for i in range(x.shape[0]):
        px, py, pz = x[i], y[i], z[i]
        j0 = py * m2 - pz * m1
        j1 = pz * m0 - px * m2
        j2 = px * m1 - py * m0
        out[i] += c00 * j0 * j0 + c11 * j1 * j1 + c22 * j2 * j2 + c01 * j0 * j1 + c02 * j0 * j2 + c12 * j1 * j2


@njit(**_JIT)
def cell_index(
    x: np.ndarray,
    y: np.ndarray,
    h: np.ndarray,
    var: np.ndarray,
    origin_x: float,
    origin_y: float,
    resolution: float,
    rows: int,
    cols: int,
    out: np.ndarray,
) -> None:
    """out = row·cols + col of each point's grid cell, −1 outside the grid or for a non-finite/non-positive
    measurement. float32 arithmetic, as grid.GridGeometry.cell_of does on float32 coordinates."""
    ox, oy, res = np.float32(origin_x), np.float32(origin_y), np.float32(resolution)
    fr, fc = np.float32(rows), np.float32(cols)
    for i in range(x.shape[0]):
        col = np.floor((x[i] - ox) / res)
        row = np.floor((y[i] - oy) / res)
        ok = (row >= 0) & (row < fr) & (col >= 0) & (col < fc) & (var[i] > 0) & (np.abs(h[i]) < np.inf)
        out[i] = np.int32(row) * cols + np.int32(col) if ok else -1


@njit(**_JIT)
def fuse_cells(
    flat: np.ndarray,
    h: np.ndarray,
    var: np.ndarray,
    labels: np.ndarray,
    height: np.ndarray,
    variance: np.ndarray,
    count: np.ndarray,
    evidence: np.ndarray,
    slot: np.ndarray,
    initial_variance: float,
    min_variance: float,
    max_variance: float,
    gate: float,
    policy: int,
    multi_height_noise: float,
    class_decay: float,
) -> int:
    """Fuse one frame of measurements (``flat``: cell per point, see cell_index) into the layers in place.

    ``slot`` is a scratch int32 array of rows·cols entries whose content does not matter on entry: the first
    pass marks the touched cells, the second numbers them, the third accumulates each cell's inverse-variance
    sums and class votes, then every touched cell gets one Kalman update with the frame's combined measurement.
    Returns the number of cells touched.
    """
    nclass = evidence.shape[2]
    n = flat.shape[0]
    for i in range(n):
        if flat[i] >= 0:
            slot[flat[i]] = -1
    touched = 0
    for i in range(n):
        cell = flat[i]
        if cell >= 0 and slot[cell] < 0:
            slot[cell] = touched
            touched += 1
    cells = np.empty(touched, np.int64)
    weight = np.zeros(touched)
    weighted = np.zeros(touched)
    npts = np.zeros(touched, np.int64)
    votes = np.zeros((touched, nclass), np.int32)
    # runs of consecutive points in one cell (neighbouring pixels) are summed in registers first
    run_cell, run_w, run_wh, run_n = -1, 0.0, 0.0, 0
    run_votes = np.zeros(nclass, np.int32)
    for i in range(n + 1):
        cell = flat[i] if i < n else -2  # -2: a sentinel that flushes the last run
        if cell == -1:
            continue
        if cell != run_cell:
            if run_cell >= 0:  # a run is summed in registers, then added to its cell
                k = slot[run_cell]
                cells[k] = run_cell
                weight[k] += run_w
                weighted[k] += run_wh
                npts[k] += run_n
                for j in range(nclass):
                    votes[k, j] += run_votes[j]
                    run_votes[j] = 0
            run_cell, run_w, run_wh, run_n = cell, 0.0, 0.0, 0
        if cell >= 0:
            w = float(np.float32(1.0) / var[i])
            run_w += w
            run_wh += w * float(h[i])
            run_n += 1
            lab = labels[i]
            run_votes[lab if lab < nclass else 0] += 1
    update_cells(
        cells, weight, weighted, npts, votes, height.reshape(-1), variance.reshape(-1), count.reshape(-1),
        evidence.reshape(-1, nclass),
        initial_variance, min_variance, max_variance, gate, policy, multi_height_noise, class_decay,
    )  # fmt: skip
    return touched


@njit(**_JIT)
def update_cells(
    cells: np.ndarray,
    weight: np.ndarray,
    weighted: np.ndarray,
    npts: np.ndarray,
    votes: np.ndarray,
    height: np.ndarray,
    variance: np.ndarray,
    count: np.ndarray,
    evidence: np.ndarray,
    initial_variance: float,
    min_variance: float,
    max_variance: float,
    gate: float,
    policy: int,
    multi_height_noise: float,
    class_decay: float,
) -> None:
    """One gated, clamped Kalman update and one decayed evidence update per touched cell (see fusion.py).

    The layers come flattened (cell = row·cols + col), which spares two integer divisions per cell."""
    nclass = evidence.shape[1]
    for k in range(cells.shape[0]):
        c = cells[k]
        mvar = 1.0 / weight[k]
        meas = weighted[k] * mvar
        prior = float(height[c])
        pvar = float(variance[c])
        accept = True
        if math.isnan(prior):
            prior, pvar = meas, initial_variance
        elif (meas - prior) * (meas - prior) > gate * gate * (pvar + mvar):
            accept = False
            if policy == POLICY_KEEP_HIGHER:
                if meas > prior:
                    prior, pvar, accept = meas, initial_variance, True
            elif pvar >= max_variance:
                prior, pvar, accept = meas, initial_variance, True
            else:
                variance[c] = min(pvar + multi_height_noise, max_variance)
        if accept:
            gain = pvar / (pvar + mvar)  # Kalman gain: ĥ⁺ = ĥ + K(p̃ − ĥ), σh²⁺ = (1 − K)σh² = σh²σp²/(σh² + σp²)
            new_var = (1.0 - gain) * pvar
            height[c] = prior + gain * (meas - prior)
            variance[c] = min(max(new_var, min_variance), max_variance)
            count[c] += npts[k]
        inv = 1.0 / npts[k]
        for j in range(nclass):
            ev = class_decay * evidence[c, j] + float(votes[k, j]) * inv
            evidence[c, j] = ev if ev > EVIDENCE_FLOOR else 0.0
