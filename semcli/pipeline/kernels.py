"""numba kernels for the per-point loops of the map stages (cloud, height, fusion) and of depth registration.

Compiled in nopython mode with ``cache=True`` (once per machine) and without fastmath, so results follow IEEE
arithmetic; ``error_model="numpy"`` only drops Python's division-by-zero check (x/0 gives inf/nan as in NumPy),
which is what lets LLVM vectorise the loops. Points are passed as separate x/y/z rows (structure of arrays) in
float32; the height kernel is one SIMD loop that reads each point once and writes x, y, height and variance; the
cloud pass compacts valid pixels and the fusion pass scatters runs of points into cells (scalar), registers the
frame against the map (one pass over the touched cells, then a few over the cells that support the fit), samples its
cells for the gauge refit after the last frame (refit_planes) and updates the cells. The wrappers in cloud.py /
height.py / fusion.py own the API and the reusable output arrays (workspace.py); these functions only do arithmetic
on arrays they are given, so they allocate nothing.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from semcli.geometry import project_point

POLICY_INFLATE = 0
POLICY_KEEP_HIGHER = 1
EVIDENCE_FLOOR = 1e-20
"""Decayed class evidence below this is set to 0, so it never reaches float32 subnormals (slow arithmetic)."""

_JIT = {"cache": True, "error_model": "numpy"}
_project = njit(inline="always", **_JIT)(project_point)
"""semcli.geometry's pinhole projection, compiled for the cloud kernel."""


@njit(**_JIT)
def cloud_kernel(
    depth: np.ndarray,
    ray_x: np.ndarray,
    ray_y: np.ndarray,
    rotation: np.ndarray,
    translation: np.ndarray,
    kc: np.ndarray,
    class_image: np.ndarray,
    min_depth: float,
    max_depth: float,
    max_jump: float,
    aligned: bool,
    xs: np.ndarray,
    ys: np.ndarray,
    zs: np.ndarray,
    depth_points: np.ndarray,
    labels: np.ndarray,
    keep: np.ndarray,
) -> int:
    """Back-project valid depth pixels, move them into the color frame and label them; returns the point count.

    Pixel (v, u) of ``depth`` has the ray (ray_x[u], ray_y[v], 1) in the depth frame; ``kc`` is the color
    (fx, fy, cx, cy). Writes the color-frame points to xs/ys/zs and, unaligned, the depth-frame points to the
    (3, capacity) ``depth_points``. Aligned: the class pixel is the depth pixel. A pixel whose depth differs from
    a valid 4-neighbour's by more than ``max_jump``·z is a mixed pixel of a depth edge and is dropped (see
    cloud.py); a border pixel is compared with the neighbours it has. ``keep``: bool scratch, one per column.
    """
    fxc, fyc, cxc, cyc = kc[0], kc[1], kc[2], kc[3]
    hc, wc = class_image.shape
    lo, hi, jump = np.float32(min_depth), np.float32(max_depth), np.float32(max_jump)
    rows, cols = depth.shape
    n = 0
    if aligned:  # each pixel of a partly kept row is written at n + m and kept by advancing m: no branch per pixel
        for v in range(rows):
            drow, crow, ry = depth[v], class_image[v], ray_y[v]
            if _keep_row(depth, v, lo, hi, jump, keep) == cols:  # the whole row is kept: one SIMD copy
                xr, yr, zr, lr = xs[n : n + cols], ys[n : n + cols], zs[n : n + cols], labels[n : n + cols]
                for u in range(cols):
                    z = drow[u]
                    xr[u] = ray_x[u] * z
                    yr[u] = ry * z
                    zr[u] = z
                    lr[u] = crow[u]
                n += cols
                continue
            m = 0  # the row's count in a register, so the stores do not wait for n
            for u in range(cols):
                z = drow[u]
                k = n + m
                xs[k] = ray_x[u] * z
                ys[k] = ry * z
                zs[k] = z
                labels[k] = crow[u]
                m += keep[u]
            n += m
        return n
    for v in range(rows):
        _keep_row(depth, v, lo, hi, jump, keep)
        for u in range(cols):
            if not keep[u]:
                continue
            z = depth[v, u]
            x = ray_x[u] * z
            y = ray_y[v] * z
            xc, yc, zc = _moved(x, y, z, rotation, translation)
            if zc <= 0.0:
                continue
            fu, fv = _project(fxc, fyc, cxc, cyc, xc, yc, zc)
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
            n += 1
    return n


@njit(**_JIT)
def register_depth_kernel(
    depth: np.ndarray, kd: np.ndarray, rotation: np.ndarray, translation: np.ndarray, kc: np.ndarray, out: np.ndarray
) -> None:
    """Depth registered to the color camera: each measured depth pixel (v, u), its four corners (u ± ½, v ± ½) at
    its depth moved by (rotation, translation) and projected with ``kc`` (fx, fy, cx, cy; ``kd`` the depth
    camera's), fills the color pixels whose centres the corners' bounding box covers with the color-frame depth of
    its centre, the nearest surface kept where footprints overlap (a z-buffer). ``out`` (color rows, cols) holds
    zeros on entry."""
    hc, wc = out.shape
    rows, cols = depth.shape
    for v in range(rows):
        for u in range(cols):
            z = depth[v, u]
            if not (z > 0.0 and z < np.inf):  # 0, nan or inf: not measured
                continue
            zc = _moved_pixel(u, v, z, kd, rotation, translation, kc)[2]
            u_lo, u_hi, v_lo, v_hi, nearest = np.inf, -np.inf, np.inf, -np.inf, zc
            for du in (-0.5, 0.5):  # the four corners: under a roll two of them alone would span too little
                for dv in (-0.5, 0.5):
                    uk, vk, zk = _moved_pixel(u + du, v + dv, z, kd, rotation, translation, kc)
                    u_lo, u_hi, v_lo, v_hi = min(u_lo, uk), max(u_hi, uk), min(v_lo, vk), max(v_hi, vk)
                    nearest = min(nearest, zk)
            if not (nearest > 0.0 and u_lo > -1e7 and u_hi < 1e7 and v_lo > -1e7 and v_hi < 1e7):
                continue  # behind the color camera, or projected to nonsense (nan, near-infinite)
            # the color pixels whose centre c has lo <= c < hi on each axis
            u0, u1 = max(math.ceil(u_lo), 0), min(math.ceil(u_hi), wc)
            v0, v1 = max(math.ceil(v_lo), 0), min(math.ceil(v_hi), hc)
            for r in range(v0, v1):
                for c in range(u0, u1):
                    held = out[r, c]
                    if held == 0.0 or zc < held:
                        out[r, c] = zc


@njit(inline="always", **_JIT)
def _moved_pixel(
    u: float, v: float, z: float, kd: np.ndarray, rotation: np.ndarray, translation: np.ndarray, kc: np.ndarray
) -> tuple[float, float, float]:
    """Depth-image point (u, v) at depth z back-projected with ``kd``, moved into the color frame and projected
    with ``kc``: its color pixel coordinates and color-frame depth (the coordinates are meaningless when z <= 0)."""
    xc, yc, zc = _moved((u - kd[2]) / kd[0] * z, (v - kd[3]) / kd[1] * z, z, rotation, translation)
    uc, vc = _project(kc[0], kc[1], kc[2], kc[3], xc, yc, zc)
    return uc, vc, zc


@njit(inline="always", **_JIT)
def _moved(x: float, y: float, z: float, rotation: np.ndarray, translation: np.ndarray) -> tuple[float, float, float]:
    """The point (x, y, z) moved by (rotation, translation): the depth-to-color extrinsics of the unaligned cloud
    and of the registration."""
    return (
        rotation[0, 0] * x + rotation[0, 1] * y + rotation[0, 2] * z + translation[0],
        rotation[1, 0] * x + rotation[1, 1] * y + rotation[1, 2] * z + translation[1],
        rotation[2, 0] * x + rotation[2, 1] * y + rotation[2, 2] * z + translation[2],
    )


@njit(inline="always", **_JIT)
def _keep_row(depth: np.ndarray, v: int, lo: float, hi: float, jump: float, keep: np.ndarray) -> int:
    """keep[u] = whether pixel (v, u) has a depth in [lo, hi] (not nan) that is _smooth with its 4-neighbours; the
    interior columns as one SIMD loop (no clamped neighbour index), the two border columns apart. Returns how many."""
    rows, cols = depth.shape
    drow, up, down = depth[v], depth[max(v - 1, 0)], depth[min(v + 1, rows - 1)]
    kept = 0
    for u in range(1, cols - 1):
        z = drow[u]
        ok = (z >= lo) & (z <= hi) & _smooth(z, drow[u - 1], drow[u + 1], up[u], down[u], jump)
        keep[u] = ok
        kept += ok
    for u in range(0, cols, max(cols - 1, 1)):
        z = drow[u]
        left, right = drow[max(u - 1, 0)], drow[min(u + 1, cols - 1)]
        ok = (z >= lo) & (z <= hi) & _smooth(z, left, right, up[u], down[u], jump)
        keep[u] = ok
        kept += ok
    return kept


@njit(inline="always", **_JIT)
def _smooth(z: float, a: float, b: float, c: float, d: float, jump: float) -> bool:
    """Whether depth ``z`` is within jump·z of each of its neighbours a-d that has a depth (> 0)."""
    t = jump * z
    return (
        ((a <= 0) | (abs(a - z) <= t))
        & ((b <= 0) | (abs(b - z) <= t))
        & ((c <= 0) | (abs(c - z) <= t))
        & ((d <= 0) | (abs(d - z) <= t))
    )


@njit(**_JIT)
def height_kernel(
    xc: np.ndarray,
    yc: np.ndarray,
    zc: np.ndarray,
    xd: np.ndarray,
    yd: np.ndarray,
    zd: np.ndarray,
    rotation: np.ndarray,
    translation: np.ndarray,
    noise: np.ndarray,
    g: np.ndarray,
    x: np.ndarray,
    y: np.ndarray,
    h: np.ndarray,
    var: np.ndarray,
) -> None:
    """x, y, height and sensor variance of every point in one pass (float32 SIMD; see _measure).

    (xc, yc, zc) / (xd, yd, zd) are the points in the color / depth frame; ``noise`` is (a, b, c, d, e, lateral).
    The pose part of the variance is one plane per frame (height.py), not a per-point quantity.
    """
    f = np.float32
    pose = (
        f(rotation[0, 0]), f(rotation[0, 1]), f(rotation[0, 2]), f(translation[0]),
        f(rotation[1, 0]), f(rotation[1, 1]), f(rotation[1, 2]), f(translation[1]),
        f(rotation[2, 0]), f(rotation[2, 1]), f(rotation[2, 2]), f(translation[2]),
    )  # fmt: skip
    a, b, c, d, e, lat = f(noise[0]), f(noise[1]), f(noise[2]), f(noise[3]), f(noise[4]), f(noise[5])
    g0, g1, g2 = f(g[0]), f(g[1]), f(g[2])
    sensor = (g0, g1, g2, lat * lat * (g0 * g0 + g1 * g1))
    if d == 0.0:  # two loops, so that the common model without the power term stays a plain SIMD loop
        for i in range(h.shape[0]):
            z = zd[i]
            sa = a + b * (z - c) * (z - c)
            x[i], y[i], h[i], var[i] = _measure(xc[i], yc[i], zc[i], xd[i], yd[i], z, sa, pose, sensor)
    else:
        for i in range(h.shape[0]):
            z = zd[i]
            sa = a + b * (z - c) * (z - c) + d * z**e
            x[i], y[i], h[i], var[i] = _measure(xc[i], yc[i], zc[i], xd[i], yd[i], z, sa, pose, sensor)


@njit(**_JIT)
def _measure(
    px: float,
    py: float,
    pz: float,
    xd: float,
    yd: float,
    zd: float,
    sa: float,
    pose: tuple[float, ...],
    sensor: tuple[float, float, float, float],
) -> tuple[float, float, float, float]:
    """Map x, y, height and sensor variance of one point p (color frame; (xd, yd, zd) in the depth frame, axial
    std ``sa``).

    (x, y, height) = R_map_color·p + t (``pose``: the rows of R, each followed by t); sensor σ² = σ_ax²·(g·r)² +
    σ_lat²·(g_x² + g_y²) (J_S Σ_S J_Sᵀ; r = (xd/zd, yd/zd, 1) the ray, g = J_S; ``sensor`` = g, σ_lat²-gain).
    """
    r00, r01, r02, t0, r10, r11, r12, t1, m0, m1, m2, t2 = pose
    g0, g1, g2, lat_gain = sensor
    along = (g0 * xd + g1 * yd) / zd + g2
    return (
        r00 * px + r01 * py + r02 * pz + t0,
        r10 * px + r11 * py + r12 * pz + t1,
        m0 * px + m1 * py + m2 * pz + t2,
        sa * sa * along * along + lat_gain * zd * zd,
    )


TILE_KEY_OFFSET = 1 << 14
"""cell_index keys a point's tile (row, col) as two 15-bit fields of an int32, so tile coordinates must lie in
±2^14: tiles.TiledMap bounds cells to that (±5 km around the map's origin with tiles of 16 cells of 2 cm)."""
MISSING_TILE = -3
"""cell_index's mark of a point whose tile is not allocated yet (tiles.TiledMap allocates it and indexes again)."""


@njit(inline="always", **_JIT)
def tile_cell(row: int, col: int, table: np.ndarray, table_row0: int, table_col0: int, shift: int) -> int:
    """Flat index slot·tile² + local of absolute cell (row, col) in the tile pool (tiles.py), −1 when its tile is not
    allocated (or lies beyond the tile table)."""
    tr, tc = (row >> shift) - table_row0, (col >> shift) - table_col0
    if tr < 0 or tr >= table.shape[0] or tc < 0 or tc >= table.shape[1]:
        return -1
    slot = table[tr, tc]
    if slot < 0:
        return -1
    t = 1 << shift
    return (slot * t + (row & (t - 1))) * t + (col & (t - 1))


@njit(**_JIT)
def cell_index(
    x: np.ndarray,
    y: np.ndarray,
    h: np.ndarray,
    var: np.ndarray,
    origin_x: float,
    origin_y: float,
    resolution: float,
    shift: int,
    bound_rows: int,
    bound_cols: int,
    table: np.ndarray,
    table_row0: int,
    table_col0: int,
    max_cell: int,
    out: np.ndarray,
    weight: np.ndarray,
    keys: np.ndarray,
) -> int:
    """out = flat cell (tile_cell) of each point, −1 outside the bound [0, bound_rows) x [0, bound_cols) (none when
    negative), beyond ±max_cell or for a non-finite/non-positive measurement, MISSING_TILE where its tile is not
    allocated; weight = 1/σ² (``keys``: int32 scratch per point, its tile). Returns how many points are MISSING_TILE.
    float32 arithmetic, as grid.GridGeometry.cell_of does on float32 coordinates."""
    ox, oy, res = np.float32(origin_x), np.float32(origin_y), np.float32(resolution)
    lim = np.float32(max_cell)
    fr = np.float32(min(bound_rows, max_cell)) if bound_rows >= 0 else lim
    fc = np.float32(min(bound_cols, max_cell)) if bound_cols >= 0 else lim
    low = np.float32(0.0) if bound_rows >= 0 else -lim
    t, m = np.int32(1 << shift), np.int32((1 << shift) - 1)
    off, sh = np.int32(TILE_KEY_OFFSET), np.int32(shift)
    for i in range(x.shape[0]):  # the float arithmetic (divisions) as one int32/float32 SIMD loop
        col = np.floor((x[i] - ox) / res)
        row = np.floor((y[i] - oy) / res)
        ok = (row >= low) & (row < fr) & (col >= low) & (col < fc) & (var[i] > 0) & (np.abs(h[i]) < np.inf)
        r, c = np.int32(row if ok else np.float32(0.0)), np.int32(col if ok else np.float32(0.0))
        keys[i] = ((((r >> sh) + off) << np.int32(15)) | ((c >> sh) + off)) if ok else np.int32(-1)
        out[i] = (r & m) * t + (c & m)
        weight[i] = np.float32(1.0) / var[i]
    missing = 0
    last, base = np.int32(-2), -1
    for i in range(x.shape[0]):  # then each point's tile, looked up once per run of points in one tile
        key = keys[i]
        if key != last:
            last = key
            tr, tc = np.int64(key >> 15) - TILE_KEY_OFFSET, np.int64(key & 0x7FFF) - TILE_KEY_OFFSET
            base = -1 if key < 0 else tile_cell(tr << shift, tc << shift, table, table_row0, table_col0, shift)
        if base >= 0:
            out[i] += base
        elif key < 0:
            out[i] = -1
        else:
            out[i] = MISSING_TILE
            missing += 1
    return missing


CLUSTER_FIELDS = 6
"""accumulate_cells' per-cell state: (Σw, Σw·p, points) of each of its two height clusters."""

HUBER = 1.345
"""Huber threshold of the registration fit in residual σ (95% efficiency on Gaussian residuals, the usual value)."""
REGISTRATION_ITERATIONS = 4
"""Passes of the registration fit: weighted least squares, then reweighted (IRLS) with the Huber loss."""
REGISTRATION_SAMPLE = 2048
"""At most about this many touched cells (every k-th, in the image order they were touched in, so spread over
the view) are tried as the fit's support: three parameters need no more, and the fit's cost stays flat."""
_SINGULAR = 1e-9
"""A normal-equation matrix whose determinant is below this share of its diagonal's product is not solved."""


@njit(**_JIT)
def accumulate_cells(
    flat: np.ndarray,
    h: np.ndarray,
    w: np.ndarray,
    labels: np.ndarray,
    dynamic: np.ndarray,
    gate: float,
    slot: np.ndarray,
    cells: np.ndarray,
    sums: np.ndarray,
    votes: np.ndarray,
    tops: np.ndarray,
) -> int:
    """Two height clusters for each cell the points fall in (``flat``: cell per point, ``w`` = 1/σ², see
    cell_index) and each class's points and highest point there (``votes``, ``tops``); returns how many cells. A
    point whose class is ``dynamic`` (bool per class) only votes: a cell touched by such points alone has empty
    clusters (_frame_measurement's points = 0).

    Points are taken in order: a point within the Mahalanobis ``gate`` of a cluster's inverse-variance mean joins
    it (the first cluster tried first), any other point replaces the cluster with fewer points, so the surfaces
    that hold many points of the cell survive while scattered points (riser faces, flying pixels) churn through
    the other slot. ``sums[k]`` holds both clusters (CLUSTER_FIELDS), ``votes[k]`` all points per class and
    ``tops[k]`` the highest of them per class (−inf for a class without points).
    ``slot`` (one int32 per cell of the tile pool) must be −1 everywhere: the touched cells are numbered k in order
    of first touch (``slot[cell] = k``, ``cells[k] = cell``); update_cells resets it. Capacity ≥ the points.
    Consecutive points in one cell (neighbouring pixels) keep the cell's clusters in registers, and its votes
    while the label stays the same. The gate test needs no division: (p·W − S)²·w ≤ g²·(W² + W·w) for a cluster
    of weight W and weighted sum S, i.e. (p − S/W)² ≤ g²·(1/w + 1/W)."""
    nclass = votes.shape[1]
    g2 = gate * gate
    touched = 0
    run_cell, k = -1, 0
    aw, as_, an, bw, bs, bn = 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    run_lab, run_votes, run_dynamic, run_top = 0, 0, False, np.float32(-np.inf)
    n = flat.shape[0]
    for i in range(n + 1):
        cell, lab = (flat[i], labels[i]) if i < n else (-2, 0)  # -2: a sentinel that flushes the last run
        if cell == -1:
            continue
        lab = lab if lab < nclass else 0
        if cell != run_cell or lab != run_lab:
            if run_cell >= 0:
                votes[k, run_lab] += run_votes
                tops[k, run_lab] = max(tops[k, run_lab], run_top)
            run_lab, run_votes, run_dynamic, run_top = lab, 0, dynamic[lab], np.float32(-np.inf)
        if cell != run_cell:
            if run_cell >= 0:
                sums[k, 0], sums[k, 1], sums[k, 2] = aw, as_, an
                sums[k, 3], sums[k, 4], sums[k, 5] = bw, bs, bn
            if cell < 0:
                break
            k = slot[cell]
            if k < 0:  # the cell's first point this frame
                k = touched
                touched += 1
                slot[cell] = k
                cells[k] = cell
                aw, as_, an, bw, bs, bn = 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
                for j in range(nclass):
                    votes[k, j] = 0
                    tops[k, j] = -np.inf
            else:
                aw, as_, an = sums[k, 0], sums[k, 1], sums[k, 2]
                bw, bs, bn = sums[k, 3], sums[k, 4], sums[k, 5]
            run_cell = cell
        run_votes += 1
        run_top = max(run_top, h[i])
        if run_dynamic:
            continue
        wi, hi = float(w[i]), float(h[i])
        da, db = hi * aw - as_, hi * bw - bs
        if an == 0.0 or da * da * wi <= g2 * (aw * aw + aw * wi):
            aw, as_, an = aw + wi, as_ + wi * hi, an + 1.0
        elif bn == 0.0 or db * db * wi <= g2 * (bw * bw + bw * wi):
            bw, bs, bn = bw + wi, bs + wi * hi, bn + 1.0
        elif bn <= an:
            bw, bs, bn = wi, wi * hi, 1.0
        else:
            aw, as_, an = wi, wi * hi, 1.0
    return touched


@njit(inline="always", **_JIT)
def _frame_measurement(
    sums: np.ndarray, k: int, upper_min_points: int, upper_min_share: float
) -> tuple[float, float, float]:
    """(p̃, 1/W, points) of the frame's measurement of touched cell k: its upper cluster when that has at least
    ``upper_min_points`` points and ``upper_min_share`` of the lower one's, else the cluster with more points;
    points = 0 (p̃ nan) where the cell got only dynamic points (accumulate_cells)."""
    up, low = (3, 0) if sums[k, 4] * sums[k, 0] > sums[k, 1] * sums[k, 3] else (0, 3)  # S_b/W_b > S_a/W_a
    n_up, n_low = sums[k, up + 2], sums[k, low + 2]
    j0 = up if (n_up >= upper_min_points and n_up >= upper_min_share * n_low) or n_up >= n_low else low
    inv_w = 1.0 / sums[k, j0]
    return sums[k, j0 + 1] * inv_w, inv_w, sums[k, j0 + 2]


@njit(inline="always", **_JIT)
def _row_col(c: int, tiles: np.ndarray, shift: int) -> tuple[int, int]:
    """Absolute (row, col) of flat cell ``c`` (tile pool index slot·tile² + local, see tile_cell; ``tiles``: the
    (row, col) of each slot's tile)."""
    t = 1 << shift
    slot, local = c >> (2 * shift), c & (t * t - 1)
    return tiles[slot, 0] * t + (local >> shift), tiles[slot, 1] * t + (local & (t - 1))


@njit(inline="always", **_JIT)
def _cell_offset(c: int, tiles: np.ndarray, shift: int, x0: float, y0: float, res: float) -> tuple[float, float]:
    """Horizontal offset of flat cell ``c``'s centre from (x0, y0), the sensor's position minus the map origin."""
    row, col = _row_col(c, tiles, shift)
    return (col + 0.5) * res - x0, (row + 0.5) * res - y0


@njit(inline="always", **_JIT)
def _plane_variance(cov: np.ndarray, dx: float, dy: float) -> float:
    """Variance of the plane dz + a·dx + b·dy at (dx, dy) for the covariance ``cov`` of (dz, a, b)."""
    return (
        cov[0, 0]
        + 2.0 * (cov[0, 1] * dx + cov[0, 2] * dy + cov[1, 2] * dx * dy)
        + cov[1, 1] * dx * dx
        + cov[2, 2] * dy * dy
    )


@njit(**_JIT)
def _inverse3(m: np.ndarray, out: np.ndarray) -> float:
    """out = m⁻¹ of a symmetric 3x3 ``m`` (cofactors); returns det(m)."""
    c00 = m[1, 1] * m[2, 2] - m[1, 2] * m[1, 2]
    c01 = m[0, 2] * m[1, 2] - m[0, 1] * m[2, 2]
    c02 = m[0, 1] * m[1, 2] - m[0, 2] * m[1, 1]
    c11 = m[0, 0] * m[2, 2] - m[0, 2] * m[0, 2]
    c12 = m[0, 1] * m[0, 2] - m[0, 0] * m[1, 2]
    c22 = m[0, 0] * m[1, 1] - m[0, 1] * m[0, 1]
    det = m[0, 0] * c00 + m[0, 1] * c01 + m[0, 2] * c02
    inv = 1.0 / det
    out[0, 0], out[0, 1], out[0, 2] = c00 * inv, c01 * inv, c02 * inv
    out[1, 0], out[1, 1], out[1, 2] = c01 * inv, c11 * inv, c12 * inv
    out[2, 0], out[2, 1], out[2, 2] = c02 * inv, c12 * inv, c22 * inv
    return det


@njit(**_JIT)
def register_frame(
    touched: int,
    cells: np.ndarray,
    sums: np.ndarray,
    height: np.ndarray,
    variance: np.ndarray,
    upper_min_points: int,
    upper_min_share: float,
    grid: np.ndarray,
    tiles: np.ndarray,
    tile_shift: int,
    sensor: np.ndarray,
    prior: np.ndarray,
    gate: float,
    max_variance: float,
    min_cells: int,
    bound: float,
    info: np.ndarray,
    scratch: np.ndarray,
    plane: np.ndarray,
    plane_cov: np.ndarray,
) -> int:
    """Register the frame against the map (fusion.py documents the model): its correction ``plane`` (dz, a, b)
    of dz + a·dx + b·dy, (dx, dy) from the ``sensor`` xy, and the covariance ``plane_cov`` of its remaining pose
    error; returns how many cells supported the fit, 0 when the frame is not registered (``plane`` = 0,
    ``plane_cov`` = ``prior``, the pose's plane covariance): the map's first frame, too little support, or an
    offset beyond ``bound`` σ.

    Support: cells whose map variance is at most ``max_variance`` and whose measurement passes the frame gate
    against the map. ``grid`` is (origin x, origin y, resolution) of the flattened layers; ``info`` (3x3, zeros
    before the first frame) the information of the map's offset plane about the grid origin, to which the frame
    adds its own; ``scratch`` (4, ≥ touched)."""
    plane[:] = 0.0
    plane_cov[:, :] = prior
    shift = np.eye(3)  # θ_local = T·β: a plane β about the grid origin, seen about the sensor
    shift[0, 1], shift[0, 2] = sensor[0] - grid[0], sensor[1] - grid[1]
    inv = np.empty((3, 3))
    support = 0
    if info[0, 0] > 0.0 and prior[0, 0] + prior[1, 1] + prior[2, 2] > 0.0:
        support = _fit(
            touched, cells, sums, height, variance, upper_min_points, upper_min_share, grid, tiles, tile_shift, sensor,
            prior, gate, max_variance, min_cells, scratch, plane, plane_cov,
        )  # fmt: skip
    if support > 0:
        _inverse3(info, inv)
        offset = shift @ inv @ shift.T  # the map's offset plane about the sensor
        spread = prior + offset + plane_cov  # covariance of the fitted θ = e − b + n
        ok = True
        for j in range(3):
            ok &= abs(plane[j]) <= bound * math.sqrt(spread[j, j])
        if ok:
            _inverse3(spread, inv)
            gain = prior @ inv
            plane[:] = gain @ plane
            post = prior - gain @ prior
            plane_cov[:, :] = 0.5 * (post + post.T)
        else:  # beyond what pose error explains: leave the frame as it is
            support = 0
            plane[:] = 0.0
            plane_cov[:, :] = prior
    _inverse3(prior + 1e-12 * np.eye(3), inv)  # a zero prior std on an axis: a tiny one loses nothing
    info += shift.T @ inv @ shift
    return support


@njit(**_JIT)
def _fit(
    touched: int,
    cells: np.ndarray,
    sums: np.ndarray,
    height: np.ndarray,
    variance: np.ndarray,
    upper_min_points: int,
    upper_min_share: float,
    grid: np.ndarray,
    tiles: np.ndarray,
    tile_shift: int,
    sensor: np.ndarray,
    prior: np.ndarray,
    gate: float,
    max_variance: float,
    min_cells: int,
    scratch: np.ndarray,
    plane: np.ndarray,
    plane_cov: np.ndarray,
) -> int:
    """register_frame's support and its robust fit (_solve_plane: ``plane``, its covariance ``plane_cov``);
    returns the support, 0 when too small or not spanning a plane."""
    x0, y0, res = sensor[0] - grid[0], sensor[1] - grid[1], grid[2]
    g2 = gate * gate
    n = 0
    for k in range(0, touched, max(1, touched // REGISTRATION_SAMPLE)):  # the support: (dx, dy, residual, √weight)
        c = cells[k]
        pvar = float(variance[c])
        if not pvar <= max_variance:  # also an unobserved (nan) cell
            continue
        meas, inv_w, used = _frame_measurement(sums, k, upper_min_points, upper_min_share)
        if used == 0.0:  # only dynamic points: no height
            continue
        dx, dy = _cell_offset(c, tiles, tile_shift, x0, y0, res)
        r = meas - float(height[c])
        v = inv_w + pvar
        if r * r > g2 * (v + _plane_variance(prior, dx, dy)):  # the frame gate: not fused as it stands
            continue
        scratch[0, n], scratch[1, n], scratch[2, n], scratch[3, n] = dx, dy, r, 1.0 / math.sqrt(v)
        n += 1
    if n < max(min_cells, 4):
        return 0
    return _solve_plane(scratch, n, plane, plane_cov)


@njit(**_JIT)
def _solve_plane(scratch: np.ndarray, n: int, plane: np.ndarray, plane_cov: np.ndarray) -> int:
    """Robust weighted least-squares plane (dz, a, b) of the support ``scratch[:, :n]`` (dx, dy, residual,
    √weight) into ``plane``, its covariance into ``plane_cov``: weighted LS, then Huber IRLS passes (normal
    equations from a few sums); returns n, 0 when the support does not span a plane."""
    normal, inv_normal = np.empty((3, 3)), np.empty((3, 3))
    t0 = t1 = t2 = chi = 0.0
    for it in range(REGISTRATION_ITERATIONS):
        n00 = n01 = n02 = n11 = n12 = n22 = g0 = g1 = g2_ = chi = 0.0
        for i in range(n):
            dx, dy, r, root = scratch[0, i], scratch[1, i], scratch[2, i], scratch[3, i]
            e = r - t0 - t1 * dx - t2 * dy
            w = root * root
            if it > 0:  # Huber: weight × min(1, HUBER/|e/σ|)
                w *= HUBER / max(abs(e) * root, HUBER)
            wx, wy = w * dx, w * dy
            n00 += w
            n01 += wx
            n02 += wy
            n11 += wx * dx
            n12 += wx * dy
            n22 += wy * dy
            g0 += w * r
            g1 += wx * r
            g2_ += wy * r
            chi += w * e * e
        normal[0, 0], normal[0, 1], normal[0, 2] = n00, n01, n02
        normal[1, 0], normal[1, 1], normal[1, 2] = n01, n11, n12
        normal[2, 0], normal[2, 1], normal[2, 2] = n02, n12, n22
        if _inverse3(normal, inv_normal) <= _SINGULAR * n00 * n11 * n22:
            return 0  # the support does not span a plane (cells along one line)
        t0 = inv_normal[0, 0] * g0 + inv_normal[0, 1] * g1 + inv_normal[0, 2] * g2_
        t1 = inv_normal[1, 0] * g0 + inv_normal[1, 1] * g1 + inv_normal[1, 2] * g2_
        t2 = inv_normal[2, 0] * g0 + inv_normal[2, 1] * g1 + inv_normal[2, 2] * g2_
    plane[0], plane[1], plane[2] = t0, t1, t2
    plane_cov[:, :] = inv_normal * (chi / (n - 3))  # the fit's covariance, scaled by its residual variance
    return n


@njit(**_JIT)
def sample_frame(
    touched: int,
    cells: np.ndarray,
    sums: np.ndarray,
    upper_min_points: int,
    upper_min_share: float,
    out_cells: np.ndarray,
    out_meas: np.ndarray,
    out_inv_w: np.ndarray,
) -> int:
    """Keep every k-th touched cell (k = ⌈touched / capacity⌉, spread over the view like the registration's
    support) that has a height (not only dynamic points) with the frame's uncorrected measurement p̃ and its 1/W
    there (_frame_measurement); returns how many."""
    step = max(1, -(-touched // out_cells.shape[0]))
    n = 0
    for k in range(0, touched, step):
        meas, inv_w, used = _frame_measurement(sums, k, upper_min_points, upper_min_share)
        if used == 0.0:
            continue
        out_cells[n], out_meas[n], out_inv_w[n] = cells[k], meas, inv_w
        n += 1
    return n


@njit(**_JIT)
def refit_planes(
    cells: np.ndarray,
    meas: np.ndarray,
    inv_w: np.ndarray,
    kept: np.ndarray,
    frames: np.ndarray,
    height: np.ndarray,
    variance: np.ndarray,
    grid: np.ndarray,
    tiles: np.ndarray,
    tile_shift: int,
    gate: float,
    max_variance: float,
    min_cells: int,
    bound: float,
    scratch: np.ndarray,
    info: np.ndarray,
    vector: np.ndarray,
) -> int:
    """Fit each kept frame's plane θ_i to its samples' p̃ − ĥ against the final map (the registration's support
    rule and fit, _solve_plane) and sum Tᵢᵀ(Σ_e + R_i)⁻¹Tᵢ into ``info`` and Tᵢᵀ(Σ_e + R_i)⁻¹θ_i into ``vector``
    (Tᵢ moves a plane about the grid origin to frame i's sensor); returns how many frames were counted.

    Frame i's samples are ``cells[i, :kept[i]]`` (flat cells), ``meas`` and ``inv_w``; ``frames[i]`` is its
    sensor xy then its prior Σ_e (9 values). A frame with too little support, or a θ beyond ``bound`` σ of
    Σ_e + R, is left out. ``scratch`` (4, ≥ samples per frame)."""
    g2 = gate * gate
    res = grid[2]
    prior, spread, inv = np.empty((3, 3)), np.empty((3, 3)), np.empty((3, 3))
    plane, fit_cov = np.empty(3), np.empty((3, 3))
    shift = np.eye(3)  # T: θ_local = T·β for a plane β about the grid origin
    used = 0
    for i in range(kept.shape[0]):
        x0, y0 = frames[i, 0] - grid[0], frames[i, 1] - grid[1]
        for a in range(3):
            for b in range(3):
                prior[a, b] = frames[i, 2 + 3 * a + b]
        n = 0
        for j in range(kept[i]):
            c = cells[i, j]
            hvar = float(variance[c])
            if not hvar <= max_variance:  # also a cell cleared since (nan)
                continue
            dx, dy = _cell_offset(c, tiles, tile_shift, x0, y0, res)
            r = float(meas[i, j]) - float(height[c])
            v = float(inv_w[i, j]) + hvar
            if r * r > g2 * (v + _plane_variance(prior, dx, dy)):
                continue
            scratch[0, n], scratch[1, n], scratch[2, n], scratch[3, n] = dx, dy, r, 1.0 / math.sqrt(v)
            n += 1
        if n < max(min_cells, 4) or _solve_plane(scratch, n, plane, fit_cov) == 0:
            continue
        spread[:, :] = prior + fit_cov
        ok = True
        for a in range(3):
            ok &= abs(plane[a]) <= bound * math.sqrt(spread[a, a])
        if not ok:
            continue
        _inverse3(spread, inv)
        shift[0, 1], shift[0, 2] = x0, y0
        info += shift.T @ inv @ shift
        vector += shift.T @ (inv @ plane)
        used += 1
    return used


@njit(**_JIT)
def update_cells(
    touched: int,
    slot: np.ndarray,
    cells: np.ndarray,
    sums: np.ndarray,
    votes: np.ndarray,
    tops: np.ndarray,
    dynamic: np.ndarray,
    walkable: np.ndarray,
    dynamic_top_margin: float,
    dynamic_decay: float,
    ground_search: int,
    height: np.ndarray,
    variance: np.ndarray,
    count: np.ndarray,
    evidence: np.ndarray,
    upper_min_points: int,
    upper_min_share: float,
    initial_variance: float,
    min_variance: float,
    max_variance: float,
    gate: float,
    policy: int,
    multi_height_noise: float,
    class_decay: float,
    grid: np.ndarray,
    tiles: np.ndarray,
    tile_shift: int,
    sensor: np.ndarray,
    plane: np.ndarray,
    plane_cov: np.ndarray,
    table: np.ndarray,
    table_row0: int,
    table_col0: int,
) -> int:
    """One gated, clamped Kalman update and one decayed evidence update per cell accumulate_cells touched (see
    fusion.py), resetting their ``slot`` to −1; returns the points those cells got (gated or not, their class
    votes); a cell that got only dynamic points gets its votes (unless they lie on the terrain beside it, below) and
    no height update. The frame's measurement of a cell (_frame_measurement) less the frame's offset ``plane`` at the
    cell is p̃, with σ² = 1/W + the variance of the offset (``plane_cov``) there; (dx, dy) of a cell is its centre
    less the ``sensor`` xy (``grid``: origin x, origin y, resolution). The layers come flattened (cell = slot·tile² +
    local, tile_cell). The class votes are _top_votes': where a ``dynamic`` class holds a cell's highest point, the
    ``walkable`` classes whose points all lie more than ``dynamic_top_margin`` below it do not vote; in a cell without
    a height, dynamic points within that margin of the terrain up to ``ground_search`` cells away do not vote either
    (_drop_votes_on_terrain; ``table``, ``table_row0``, ``table_col0``: the tile table, tile_cell); a dynamic
    class's evidence decays by ``dynamic_decay`` instead of ``class_decay`` in a frame that sees the cell without
    it, and a cell none of whose points vote only decays."""
    nclass = evidence.shape[1]
    points = 0
    x0, y0, res = sensor[0] - grid[0], sensor[1] - grid[1], grid[2]
    p0, p1, p2 = plane[0], plane[1], plane[2]
    if ground_search > 0:
        points += _drop_votes_on_terrain(
            touched, cells, sums, votes, tops, dynamic_top_margin, ground_search, height, tiles, tile_shift, table,
            table_row0, table_col0, x0, y0, res, plane,
        )  # fmt: skip
    for k in range(touched):
        c = cells[k]
        slot[c] = -1
        meas, inv_w, used = _frame_measurement(sums, k, upper_min_points, upper_min_share)
        dx, dy = _cell_offset(c, tiles, tile_shift, x0, y0, res)
        meas -= p0 + p1 * dx + p2 * dy
        mvar = inv_w + _plane_variance(plane_cov, dx, dy)
        npts = 0
        for j in range(nclass):
            npts += votes[k, j]
        points += npts
        voting = _top_votes(votes, tops, k, dynamic, walkable, dynamic_top_margin, npts)
        prior = float(height[c])
        pvar = float(variance[c])
        accept = used > 0.0  # a cell with only dynamic points: votes, no height
        if accept and math.isnan(prior):
            prior, pvar = meas, initial_variance
        elif accept and (meas - prior) * (meas - prior) > gate * gate * (pvar + mvar):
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
            count[c] += int(used)
        inv = 1.0 / voting if voting > 0 else 0.0
        for j in range(nclass):
            old, vote = evidence[c, j], votes[k, j]
            if old != 0.0 or vote != 0:  # most classes are never seen in a cell: leave their zeros alone
                decay = dynamic_decay if dynamic[j] and vote == 0 else class_decay
                ev = decay * old + float(vote) * inv
                evidence[c, j] = ev if ev > EVIDENCE_FLOOR else 0.0
    return points


@njit(**_JIT)
def _drop_votes_on_terrain(
    touched: int,
    cells: np.ndarray,
    sums: np.ndarray,
    votes: np.ndarray,
    tops: np.ndarray,
    margin: float,
    search: int,
    height: np.ndarray,
    tiles: np.ndarray,
    shift: int,
    table: np.ndarray,
    table_row0: int,
    table_col0: int,
    x0: float,
    y0: float,
    res: float,
    plane: np.ndarray,
) -> int:
    """Zero the votes of the touched cells that have no height (none fused, or cleared by this frame's rays, and no
    static point in the frame: only dynamic points) and whose points all lie less than ``margin`` above the terrain
    beside them, the lowest height in the nearest ring of cells (Chebyshev distance 1..``search``) that has one;
    returns how many votes it zeroed. The cell's top point is first corrected by the frame's registration ``plane``
    at the cell (update_cells' (x0, y0, res)), as the map's heights were. Such points are the floor at a person's
    feet that the segmenter labelled person: in the cells nothing else sees they would make the floor person. Run
    before any cell of the frame is updated, so every cell reads the heights as the frame's updates found them."""
    dropped = 0
    for k in range(touched):
        c = cells[k]
        if sums[k, 2] + sums[k, 5] > 0.0 or not math.isnan(height[c]):
            continue
        row, col = _row_col(c, tiles, shift)
        terrain = np.inf
        for ring in range(1, search + 1):
            for dr in range(-ring, ring + 1):
                step = 1 if abs(dr) == ring else 2 * ring  # the ring's top and bottom rows, its sides' two cells
                for dc in range(-ring, ring + 1, step):
                    n = tile_cell(row + dr, col + dc, table, table_row0, table_col0, shift)
                    if n >= 0 and height[n] < terrain:  # a cell without a height (nan) never is
                        terrain = height[n]
            if terrain < np.inf:
                break
        dx, dy = _cell_offset(c, tiles, shift, x0, y0, res)
        top = _highest(votes, tops, k)[0] - (plane[0] + plane[1] * dx + plane[2] * dy)
        if terrain < np.inf and top < terrain + margin:
            for j in range(votes.shape[1]):
                dropped += votes[k, j]
                votes[k, j] = 0
    return dropped


@njit(inline="always", **_JIT)
def _highest(votes: np.ndarray, tops: np.ndarray, k: int) -> tuple[float, int]:
    """Touched cell k's highest point among the classes that vote there (``tops``) and its class; (−inf, 0) when
    none votes."""
    top, top_class = -np.inf, 0
    for j in range(votes.shape[1]):
        if votes[k, j] > 0 and tops[k, j] > top:
            top, top_class = float(tops[k, j]), j
    return top, top_class


@njit(inline="always", **_JIT)
def _top_votes(
    votes: np.ndarray, tops: np.ndarray, k: int, dynamic: np.ndarray, walkable: np.ndarray, margin: float, npts: int
) -> int:
    """Touched cell k's voting points (of its ``npts``): where a ``dynamic`` class holds its highest point (``tops``),
    the votes of each ``walkable`` class whose points all lie more than ``margin`` below that are set to 0 (a
    person's points above the floor seen under an arm or between the legs make the cell the person's, whatever
    their shares; a wall's points keep their votes, so labels of a person on a wall do not take its cells); else
    every point votes."""
    top, top_class = _highest(votes, tops, k)
    if not dynamic[top_class]:
        return npts
    voting = 0
    for j in range(votes.shape[1]):
        if walkable[j] and tops[k, j] < top - margin:
            votes[k, j] = 0
        voting += votes[k, j]
    return voting


@njit(**_JIT)
def clear_seen_through(
    x: np.ndarray,
    y: np.ndarray,
    h: np.ndarray,
    flat: np.ndarray,
    origin: np.ndarray,
    first: int,
    stride: int,
    origin_x: float,
    origin_y: float,
    resolution: float,
    table: np.ndarray,
    table_row0: int,
    table_col0: int,
    shift: int,
    margin: float,
    gate: float,
    height: np.ndarray,
    variance: np.ndarray,
    count: np.ndarray,
    evidence: np.ndarray,
    max_variance: float,
    stamp: np.ndarray,
    frame: int,
) -> int:
    """Trace the rays from the sensor ``origin`` (map x, y, z) to the points first, first + stride, ... and raise
    the variance of every cell a ray passes below (its highest point over the cell lower than the stored height by
    ``margin`` + gate·σh) to ``max_variance``, clearing the cell (height, variance, count, class evidence) when it
    was there already; returns how many cells were cleared. Rays stop two cells short of their point, whose own
    surface they reach. ``stamp`` (one int32 per cell) records the ``frame`` in which a cell was seen through, so
    a cell is changed once per frame, whatever the order of the rays."""
    ox, oy, oz = origin[0], origin[1], origin[2]
    inv_res = 1.0 / resolution
    nclass = evidence.shape[1]
    cleared = 0
    for i in range(first, x.shape[0], stride):
        if flat[i] < 0:
            continue
        dx, dy, dz = float(x[i]) - ox, float(y[i]) - oy, float(h[i]) - oz
        steps = int(math.sqrt(dx * dx + dy * dy) * inv_res) - 2
        if steps <= 0:
            continue
        inv_steps = 1.0 / (steps + 2)
        half = 0.5 * abs(dz) * inv_steps  # how much the ray's height changes over half a step
        for s in range(1, steps + 1):
            t = s * inv_steps
            col = math.floor((ox + t * dx - origin_x) * inv_res)
            row = math.floor((oy + t * dy - origin_y) * inv_res)
            c = tile_cell(row, col, table, table_row0, table_col0, shift)
            if c < 0:
                continue
            if stamp[c] == frame:
                continue
            top = float(height[c])
            ray = oz + t * dz + half
            if not ray < top - margin:  # also false for an unobserved (nan) cell
                continue
            pvar = float(variance[c])
            if ray >= top - margin - gate * math.sqrt(pvar):
                continue
            stamp[c] = frame
            if pvar >= max_variance:
                height[c] = np.nan
                variance[c] = np.nan
                count[c] = 0
                for j in range(nclass):
                    evidence[c, j] = 0.0
                cleared += 1
            else:
                variance[c] = max_variance
    return cleared
