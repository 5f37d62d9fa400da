"""Analytic RGB-D scenes with a known map, and a plain vectorised NumPy version of the map stages.

The scenes ray-cast a pinhole camera (posed by an explicit rotation, not by semcli code) onto a floor with an
optional step; the NumPy version is an independent implementation of cloud + height + fusion used to check
the numba kernels and, in benchmarks/, as the speed baseline.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from semcli.classes import NUM_CLASSES, TRAVERSABLE, SemanticClass
from semcli.config import FusionConfig
from semcli.frame import Frame, FrameGroundTruth
from semcli.geometry import CameraIntrinsics, RigidTransform
from semcli.pipeline.grid import ElevationMap, GridGeometry
from semcli.pipeline.kernels import HUBER, REGISTRATION_ITERATIONS, REGISTRATION_SAMPLE
from semcli.pipeline.tiles import TiledMap

D455_848 = CameraIntrinsics(width=848, height=480, fx=447.0, fy=447.0, cx=423.5, cy=239.5)


def pitched_rotation(pitch: float) -> np.ndarray:
    """R_map_color of a camera looking along +x, tilted down by ``pitch`` (columns: optical x, y, z in the map)."""
    c, s = np.cos(pitch), np.sin(pitch)
    x_axis = np.array([0.0, -1.0, 0.0])  # image right = map -y
    z_axis = np.array([c, 0.0, -s])  # optical axis forward and down
    y_axis = np.cross(z_axis, x_axis)  # image down
    return np.stack([x_axis, y_axis, z_axis], axis=1)


@dataclass(frozen=True)
class StepScene:
    """Floor z = 0 (GROUND) and, for x >= step_x, a raised block z = step_height (STAIRS, riser too)."""

    camera_height: float = 1.0
    pitch: float = 0.6
    step_x: float = np.inf
    step_height: float = 0.0

    def pose(self) -> RigidTransform:
        return RigidTransform(pitched_rotation(self.pitch), np.array([0.0, 0.0, self.camera_height]))

    def render(self, k: CameraIntrinsics = D455_848) -> tuple[np.ndarray, np.ndarray]:
        """Depth (float32 m, 0 where no hit) and class image of the scene."""
        u, v = np.meshgrid(np.arange(k.width, dtype=np.float64), np.arange(k.height, dtype=np.float64))
        ray = np.stack([(u - k.cx) / k.fx, (v - k.cy) / k.fy, np.ones_like(u)], axis=-1)
        m = ray @ pitched_rotation(self.pitch).T
        h0 = self.camera_height
        with np.errstate(divide="ignore", invalid="ignore"):
            t_floor = np.where(m[..., 2] < 0, -h0 / m[..., 2], np.inf)
            t_riser = np.where(m[..., 0] > 0, self.step_x / m[..., 0], np.inf)
            t_top = np.where(m[..., 2] < 0, (self.step_height - h0) / m[..., 2], np.inf)
        x_floor = t_floor * m[..., 0]
        z_riser = h0 + t_riser * m[..., 2]
        on_floor = x_floor < self.step_x
        on_riser = ~on_floor & (z_riser <= self.step_height)
        depth = np.where(on_floor, t_floor, np.where(on_riser, t_riser, t_top))
        labels = np.where(on_floor, SemanticClass.GROUND, SemanticClass.STAIRS).astype(np.uint8)
        depth = np.where(np.isfinite(depth), depth, 0.0).astype(np.float32)
        return depth, labels

    def frame(self, k: CameraIntrinsics = D455_848, index: int = 0) -> Frame:
        depth, labels = self.render(k)
        return Frame(
            index=index,
            stamp_ns=index,
            depth=depth,
            depth_intrinsics=k,
            color=None,
            color_intrinsics=k,
            depth_to_color=RigidTransform.identity(),
            aligned=True,
            pose=self.pose(),
            ground_truth=FrameGroundTruth(labels, np.zeros(labels.shape, np.uint16)),
        )


class DenseView:
    """A tiled map bounded to ``geometry`` (``.tiles``, what fusion fills) read as its dense ElevationMap view."""

    def __init__(self, geometry: GridGeometry, tile: int = 8) -> None:
        self.tiles = TiledMap.within(geometry, tile)

    def __getattr__(self, name: str) -> object:
        return getattr(self.tiles.dense(), name)


def tiled_copy(emap: ElevationMap, tile: int = 8) -> TiledMap:
    """A bounded tiled map holding ``emap``'s layers (every tile of its box allocated)."""
    geo = emap.geometry
    tiles = TiledMap.within(geo, tile)
    rows, cols = np.meshgrid(np.arange(0, geo.rows, tile) // tile, np.arange(0, geo.cols, tile) // tile)
    tiles.allocate(np.stack([rows.ravel(), cols.ravel()], axis=1))
    r, c = np.meshgrid(np.arange(geo.rows), np.arange(geo.cols), indexing="ij")
    slot = tiles.table[r // tile - tiles.table_origin[0], c // tile - tiles.table_origin[1]]
    for name in ("height", "variance", "count", "class_evidence"):
        getattr(tiles, name)[slot, r % tile, c % tile] = getattr(emap, name)
    return tiles


def assert_exact_step_map(emap: ElevationMap, scene: StepScene) -> None:
    """Every observed whole cell before the riser's column holds the floor (0 m, GROUND), every one past it the
    step's top (STAIRS), to float32 precision; both regions are well covered."""
    x, _ = emap.geometry.cell_centres()
    half = emap.geometry.resolution / 2
    seen = ~np.isnan(emap.height)
    floor = seen & (x[None, :] < scene.step_x - half)
    top = seen & (x[None, :] > scene.step_x + half)
    assert floor.sum() > 300 and top.sum() > 300
    np.testing.assert_allclose(emap.height[floor], 0.0, atol=2e-5)
    np.testing.assert_allclose(emap.height[top], scene.step_height, atol=2e-5)
    classes = emap.classes(0.8)
    assert np.all(classes[floor] == SemanticClass.GROUND) and np.all(classes[top] == SemanticClass.STAIRS)


# --- the same work in straightforward vectorised NumPy -------------------------------------------------------


def numpy_cloud(
    frame: Frame, class_image: np.ndarray, min_depth: float, max_depth: float, min_incidence_deg: float = 0.0
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(points in color frame, points in depth frame, labels) like semantic_cloud, for stride 1."""
    kd, kc = frame.depth_intrinsics, frame.color_intrinsics
    d = frame.depth
    keep = (d >= min_depth) & (d <= max_depth)
    if min_incidence_deg > 0:
        jump = np.float32(1.0 / (kd.fx * np.tan(np.radians(min_incidence_deg))))
        p = np.pad(d, 1, mode="edge")
        for n in (p[:-2, 1:-1], p[2:, 1:-1], p[1:-1, :-2], p[1:-1, 2:]):
            keep &= (n <= 0) | (np.abs(n - d) <= jump * d)
    v, u = np.nonzero(keep)
    z = frame.depth[v, u].astype(np.float64)
    pd = np.stack([(u - kd.cx) * z / kd.fx, (v - kd.cy) * z / kd.fy, z], axis=1)
    if frame.aligned:
        return pd.astype(np.float32), pd.astype(np.float32), class_image[v, u]
    pc = frame.depth_to_color.apply(pd)
    with np.errstate(divide="ignore", invalid="ignore"):
        uc = np.floor(kc.fx * pc[:, 0] / pc[:, 2] + kc.cx + 0.5)
        vc = np.floor(kc.fy * pc[:, 1] / pc[:, 2] + kc.cy + 0.5)
    ok = (pc[:, 2] > 0) & (uc >= 0) & (uc < kc.width) & (vc >= 0) & (vc < kc.height)
    labels = class_image[vc[ok].astype(np.int64), uc[ok].astype(np.int64)]
    return pc[ok].astype(np.float32), pd[ok].astype(np.float32), labels


def numpy_heights(
    pc: np.ndarray,
    pd: np.ndarray,
    pose: RigidTransform,
    rotation_cov: np.ndarray,
    noise: tuple[float, ...],
    depth_to_color: RigidTransform,
    translation_var: float = 0.0,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(x, y, height, sensor variance, pose variance) with full 3x3 covariances per point: Σ_S = σ_z² r rᵀ +
    σ_l²(I − e_z e_zᵀ) for the sensor, J_Φ Σ_Φ J_Φᵀ + σ_t² for the pose."""
    a, b, c, d, e, lat = noise
    pm = pc.astype(np.float64) @ pose.rotation.T + pose.translation
    z = pd[:, 2].astype(np.float64)
    sa = a + b * (z - c) ** 2 + d * z**e
    sl = lat * z
    ray = pd.astype(np.float64) / z[:, None]
    cov = sa[:, None, None] ** 2 * ray[:, :, None] * ray[:, None, :]
    cov[:, 0, 0] += sl**2
    cov[:, 1, 1] += sl**2
    js = pose.rotation[2] @ depth_to_color.rotation
    var_s = np.einsum("i,nij,j->n", js, cov, js)
    p = pc.astype(np.float64)
    skew = np.zeros((len(p), 3, 3))
    skew[:, 0, 1], skew[:, 0, 2], skew[:, 1, 2] = -p[:, 2], p[:, 1], -p[:, 0]
    skew[:, 1, 0], skew[:, 2, 0], skew[:, 2, 1] = p[:, 2], -p[:, 1], p[:, 0]
    jphi = np.einsum("i,nij->nj", pose.rotation[2], skew)
    var_phi = np.einsum("ni,ij,nj->n", jphi, rotation_cov, jphi)
    return pm[:, 0], pm[:, 1], pm[:, 2], var_s, var_phi + translation_var


def numpy_clear_seen_through(
    layers: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray],
    origin_xy: tuple[float, float],
    resolution: float,
    rays: tuple[np.ndarray, np.ndarray, np.ndarray],
    sensor: np.ndarray,
    params: FusionConfig,
) -> None:
    """fusion.py's visibility clean-up for the given ray end points (all ray samples at once), in place."""
    height, variance, count, evidence = layers
    rows, cols = height.shape
    dx, dy, dz = (r.astype(np.float64) - o for r, o in zip(rays, sensor, strict=True))
    steps = np.floor(np.hypot(dx, dy) / resolution).astype(np.int64) - 2
    ray = np.repeat(np.arange(len(dx)), np.maximum(steps, 0))
    s = np.arange(len(ray)) - np.repeat(np.cumsum(np.maximum(steps, 0)) - np.maximum(steps, 0), np.maximum(steps, 0))
    t = (s + 1) / (steps[ray] + 2.0)
    col = np.floor((sensor[0] + t * dx[ray] - origin_xy[0]) / resolution).astype(np.int64)
    row = np.floor((sensor[1] + t * dy[ray] - origin_xy[1]) / resolution).astype(np.int64)
    inside = (row >= 0) & (row < rows) & (col >= 0) & (col < cols)
    cell = (row * cols + col)[inside]
    z = (sensor[2] + t * dz[ray] + 0.5 * np.abs(dz[ray]) / (steps[ray] + 2.0))[inside]
    top, var = height.reshape(-1)[cell].astype(np.float64), variance.reshape(-1)[cell].astype(np.float64)
    with np.errstate(invalid="ignore"):
        hit = z < top - params.visibility_margin - params.mahalanobis_threshold * np.sqrt(var)
    hit_cells = np.unique(cell[hit])
    max_var = np.float32(params.max_variance)
    clear = hit_cells[variance.reshape(-1)[hit_cells] >= max_var]
    variance.reshape(-1)[hit_cells] = max_var
    height.reshape(-1)[clear], variance.reshape(-1)[clear], count.reshape(-1)[clear] = np.nan, np.nan, 0
    evidence.reshape(-1, evidence.shape[2])[clear] = 0.0


def _numpy_register(
    layers: tuple[np.ndarray, ...],
    origin: tuple[float, float],
    design: np.ndarray,
    meas_h: np.ndarray,
    inv_w: np.ndarray,
    cells: np.ndarray,
    touch_rank: np.ndarray,
    pose: tuple[np.ndarray, np.ndarray, np.ndarray],
    params: FusionConfig,
) -> tuple[np.ndarray, np.ndarray]:
    """fusion.py's registration of one frame: (correction plane, covariance of the remaining pose error);
    ``touch_rank`` is each cell's rank in the order the frame's points first touch the cells."""
    sensor, prior, info = pose
    shift = np.array([[1.0, sensor[0] - origin[0], sensor[1] - origin[1]], [0, 1, 0], [0, 0, 1]])
    plane, plane_cov = np.zeros(3), prior.copy()
    if params.registration and info[0, 0] > 0 and np.trace(prior) > 0:
        prior_h, prior_v = layers[0].reshape(-1)[cells].astype(float), layers[1].reshape(-1)[cells].astype(float)
        r, v = meas_h - prior_h, inv_w + prior_v
        pose_v = np.einsum("ni,ij,nj->n", design, prior, design)
        with np.errstate(invalid="ignore"):
            support = (prior_v <= params.registration_max_variance) & (
                r**2 <= params.mahalanobis_threshold**2 * (v + pose_v)
            )
        support &= touch_rank % max(1, len(cells) // REGISTRATION_SAMPLE) == 0  # the kernel's sample
        a, r, w0 = design[support], r[support], 1.0 / v[support]
        theta, fit_ok = np.zeros(3), len(r) >= max(params.registration_min_cells, 4)
        for it in range(REGISTRATION_ITERATIONS if fit_ok else 0):
            e = r - a @ theta
            w = w0 if it == 0 else w0 * np.minimum(1.0, HUBER / (np.abs(e) * np.sqrt(w0)))
            normal = (a * w[:, None]).T @ a
            fit_ok &= np.linalg.det(normal) > 1e-9 * np.prod(np.diag(normal))
            if not fit_ok:
                break
            chi = float(np.sum(w * e * e))
            theta = np.linalg.solve(normal, (a * w[:, None]).T @ r)
        if fit_ok:
            spread = prior + shift @ np.linalg.inv(info) @ shift.T + np.linalg.inv(normal) * chi / (len(r) - 3)
            if np.all(np.abs(theta) <= params.registration_bound * np.sqrt(np.diag(spread))):
                gain = prior @ np.linalg.inv(spread)
                plane, plane_cov = gain @ theta, prior - gain @ prior
    info += shift.T @ np.linalg.inv(prior + 1e-12 * np.eye(3)) @ shift
    return plane, plane_cov


def _terrain_beside(height: np.ndarray, row: int, col: int, rings: int) -> float:
    """The lowest height of the nearest ring of cells (Chebyshev distance 1..rings) around (row, col) that has
    one; inf when none has."""
    rr, cc = np.indices(height.shape)
    ring = np.maximum(np.abs(rr - row), np.abs(cc - col))
    for r in range(1, rings + 1):
        known = height[(ring == r) & np.isfinite(height)]
        if known.size:
            return float(known.min())
    return np.inf


def numpy_fuse(
    layers: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray],
    origin: tuple[float, float],
    resolution: float,
    meas: tuple[np.ndarray, ...],
    params: FusionConfig,
    pose: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
) -> None:
    """The "inflate" fusion of fusion.py without ray tracing, in place: the per-frame height clusters are built
    one rank of points per cell at a time (vectorised over the cells) from the points of classes not in
    ``dynamic_classes``, the frame is registered against the map (``pose``: sensor xyz, its plane covariance and
    the map's offset information, which is updated), then one update per cell (its class votes from all points,
    but those of the classes under a dynamic class's top point by more than ``dynamic_top_margin``, and those of a
    cell without a height whose dynamic points (less the frame's plane) lie within that margin of the terrain beside
    it; its height
    only from the clusters)."""
    x, y, h, var, labels = meas
    height, variance, count, evidence = layers
    rows, cols = height.shape
    col = np.floor((x - np.float32(origin[0])) / np.float32(resolution)).astype(np.int64)
    row = np.floor((y - np.float32(origin[1])) / np.float32(resolution)).astype(np.int64)
    ok = (row >= 0) & (row < rows) & (col >= 0) & (col < cols)
    cell = row[ok] * cols + col[ok]
    w = (np.float32(1.0) / var[ok].astype(np.float32)).astype(np.float64)
    hh = h[ok].astype(np.float64)
    lab = np.where(labels[ok] < NUM_CLASSES, labels[ok], 0)
    static_class = ~np.isin(np.arange(NUM_CLASSES), [SemanticClass[name.upper()] for name in params.dynamic_classes])
    static = static_class[lab]
    cells, inverse = np.unique(cell, return_inverse=True)
    order = np.argsort(inverse, kind="stable")
    first = np.searchsorted(inverse[order], np.arange(len(cells)))
    rank = np.empty(len(order), np.int64)
    rank[order] = np.arange(len(order)) - first[inverse[order]]
    state = np.zeros((len(cells), 6))  # (Σw, Σw·p, n) of clusters a and b
    g2 = params.cluster_gate**2
    by_rank = np.argsort(rank, kind="stable")  # the points of rank r: one per cell, in the cells' point order
    bounds = np.searchsorted(rank[by_rank], np.arange(int(rank.max()) + 2))
    for r in range(int(rank.max()) + 1):
        i = by_rank[bounds[r] : bounds[r + 1]]
        i = i[static[i]]
        k = inverse[i]
        wi, hi = w[i], hh[i]
        point = np.stack([wi, wi * hi, np.ones_like(wi)], axis=1)
        a, b = state[k, :3], state[k, 3:]
        with np.errstate(divide="ignore", invalid="ignore"):  # an empty cluster (W = 0) takes any point
            gap_a, gap_b = (hi - a[:, 1] / a[:, 0]) ** 2, (hi - b[:, 1] / b[:, 0]) ** 2  # (p − S/W)² ≤ g²(1/w + 1/W)
            in_a = (a[:, 2] == 0) | (gap_a <= g2 * (1 / wi + 1 / a[:, 0]))
            in_b = ~in_a & ((b[:, 2] == 0) | (gap_b <= g2 * (1 / wi + 1 / b[:, 0])))
        new_b = ~in_a & ~in_b & (b[:, 2] <= a[:, 2])
        new_a = ~in_a & ~in_b & ~new_b
        state[k[in_a], :3] += point[in_a]
        state[k[in_b], 3:] += point[in_b]
        state[k[new_b], 3:] = point[new_b]
        state[k[new_a], :3] = point[new_a]
    b_up = state[:, 4] * state[:, 0] > state[:, 1] * state[:, 3]  # S_b/W_b > S_a/W_a
    up = np.where(b_up[:, None], state[:, 3:], state[:, :3])
    low = np.where(b_up[:, None], state[:, :3], state[:, 3:])
    take_up = ((up[:, 2] >= params.upper_min_points) & (up[:, 2] >= params.upper_min_share * low[:, 2])) | (
        up[:, 2] >= low[:, 2]
    )
    chosen = np.where(take_up[:, None], up, low)
    with np.errstate(divide="ignore", invalid="ignore"):  # a cell with only dynamic points: no measurement (nan)
        meas_h, inv_w, used = chosen[:, 1] / chosen[:, 0], 1.0 / chosen[:, 0], chosen[:, 2]
    sensor = np.zeros(3) if pose is None else pose[0]
    design = np.stack(
        [
            np.ones(len(cells)),
            origin[0] + (cells % cols + 0.5) * resolution - sensor[0],
            origin[1] + (cells // cols + 0.5) * resolution - sensor[1],
        ],
        axis=1,
    )  # (1, dx, dy) of each cell
    plane, plane_cov = np.zeros(3), np.zeros((3, 3))
    if pose is not None:
        touch_rank = np.argsort(np.argsort(np.unique(inverse, return_index=True)[1]))
        plane, plane_cov = _numpy_register(layers, origin, design, meas_h, inv_w, cells, touch_rank, pose, params)
    meas_h = meas_h - design @ plane
    meas_v = inv_w + np.einsum("ni,ij,nj->n", design, plane_cov, design)
    npts = np.bincount(inverse)
    votes = np.bincount(inverse * NUM_CLASSES + lab, minlength=len(cells) * NUM_CLASSES).reshape(-1, NUM_CLASSES)
    if params.dynamic_top_margin is not None:  # under a dynamic class's top point, what lies lower does not vote
        tops = np.full((len(cells), NUM_CLASSES), -np.inf)
        np.maximum.at(tops, (inverse, lab), hh)
        top_class = tops.argmax(axis=1)
        below = tops < tops.max(axis=1, keepdims=True) - params.dynamic_top_margin
        walkable = np.isin(np.arange(NUM_CLASSES), list(TRAVERSABLE))
        votes[~static_class[top_class, None] & below & walkable] = 0
        if params.dynamic_ground_search > 0:  # a cell without a height, its points on the terrain beside it
            rings = int(np.ceil(params.dynamic_ground_search / resolution - 1e-9))
            no_static = np.bincount(inverse, weights=static, minlength=len(cells)) == 0
            for i in np.flatnonzero(no_static & np.isnan(height.reshape(-1)[cells])):
                terrain = _terrain_beside(height, int(cells[i] // cols), int(cells[i] % cols), rings)
                top = hh[inverse == i].max() - design[i] @ plane  # in the registered frame, as the map's heights
                if terrain < np.inf and top < terrain + params.dynamic_top_margin:
                    votes[i] = 0
        npts = votes.sum(axis=1)
    hf, vf, cf, ef = height.reshape(-1), variance.reshape(-1), count.reshape(-1), evidence.reshape(-1, NUM_CLASSES)
    decay = np.where(~static_class & (votes == 0), params.dynamic_decay, params.class_decay)
    with np.errstate(divide="ignore", invalid="ignore"):  # a cell none of whose points vote only decays
        ef[cells] = decay * ef[cells] + np.where(npts[:, None] > 0, votes / npts[:, None], 0.0)
    has = used > 0  # the height update: cells with a measurement (not only dynamic points)
    cells, meas_h, meas_v, used = cells[has], meas_h[has], meas_v[has], used[has]
    max_var = np.float32(params.max_variance)  # the layer holds the float32 max
    prior, pvar = hf[cells].astype(np.float64), vf[cells].astype(np.float64)
    new = np.isnan(prior)
    gated = ~new & ((meas_h - prior) ** 2 > params.mahalanobis_threshold**2 * (pvar + meas_v))
    reset = gated & (pvar >= max_var)
    prior = np.where(new | reset, meas_h, prior)
    pvar = np.where(new | reset, params.initial_variance, pvar)
    accept = ~gated | reset
    upd_h = (meas_v * prior + pvar * meas_h) / (pvar + meas_v)
    upd_v = np.clip(pvar * meas_v / (pvar + meas_v), np.float32(params.min_variance), max_var)
    hf[cells] = np.where(accept, upd_h, hf[cells])
    vf[cells] = np.where(accept, upd_v, np.minimum(pvar + params.multi_height_noise, max_var))
    cf[cells] += np.where(accept, used, 0).astype(cf.dtype)
