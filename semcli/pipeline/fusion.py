"""Stage 4: per-cell Kalman fusion of heights and decayed semantic evidence into a tiles.TiledMap (in place).

Per point (height.py, Fankhauser et al. 2014 eqs. 7-12): height p_i with a sensor variance v_i = J_S Σ_S J_Sᵀ
of its own and a pose variance s_i = J_Φ Σ_Φ J_Φᵀ + σ_t² that comes from the frame's one pose error. That error
moves all of the frame's heights by one plane, δh = dz + a·dx + b·dy ((dx, dy) from the sensor; z translation,
roll and pitch, the only pose components that change heights), with covariance Σ_e (``pose_covariance``), and
s_i is Σ_e's variance at the point.

A frame's points in one cell (its measurement of the cell):
- Within-frame height clusters (elevation_mapping's keep-the-upper-surface rule, applied inside the frame): the
  points are taken in image order into two clusters; a point within ``cluster_gate`` of a cluster's mean,
  (p_i − p̄)² ≤ cluster_gate²·(v_i + 1/W), joins it, any other point replaces the cluster with fewer points. A surface
  that fills the cell (a tread, the floor) gathers most points and stays, while points spread over heights (a
  riser face seen row by row, its noise spilling into the cell in front of it, flying pixels) churn through the
  other cluster. The upper cluster is the measurement when it has at least ``upper_min_points`` points and
  ``upper_min_share`` of the lower one's (two surfaces in the cell: keep the upper one, as elevation_mapping
  does), else the cluster with more points. A cell holding the edge of a tread thus converges to the tread, and
  the cell in front of a riser keeps the floor below it instead of the riser's average.
- The cluster's points are combined by inverse sensor variance, p̃ = Σ(p_i/v_i)/W with W = Σ(1/v_i): the sensor
  errors are independent, so their part of the variance is 1/W and shrinks with the number of points. The pose
  error is one and the same for all of them, so it does not average out: it is the plane's value at the cell,
  whose variance s(cell) (taken at the cell's centre; it changes by a few per cent over a 2 cm cell) is added
  once per frame: σp² = 1/W + s(cell).
- Dynamic classes (``dynamic_classes``, person by default): points of a class that moves cast their class votes
  like all others (Semantics, below) but join no height cluster, so they reach neither the Kalman update (height,
  variance, count) nor the registration's support or the gauge refit's samples; a cell that only such points
  touched in a frame gets its evidence and no height update. Why: this is a map of the terrain, and a person
  stands on it for a moment. A foot in a cell that no later frame sees again stayed as a bump (the gate needs a
  later measurement, the visibility clean-up a ray passing below it): on the noisy test session, seed 0, the 20
  worst floor cells held half of the floor's squared error, each seen only while a foot stood in it (floor RMSE
  4.4 mm; 3.1 mm with person dynamic). Their rays are traced like all others (Visibility, below).
  elevation_mapping_cupy removes dynamic objects from its height layer too, after the fact by ray casting (the
  visibility clean-up below); here the class says beforehand which points move. A cell in which only a person was
  seen keeps no height: the class layer (its evidence) labels it person, the terrain takes it as a hole, which the
  inpainting (inpaint.py) fills from the floor around it when small and enclosed (the floor the person hid; most
  such cells of the synthetic sessions border the unseen floor behind the person and stay unknown), and the
  accuracy report scores it for its class, not its height.

Registration against the map (``registration``; elevation_mapping's drift compensation, a scan-to-map alignment
in the three pose components that change heights). A per-cell filter cannot remove the plane: every cell the
frame touches moves with it, and a cell's error becomes the weighted mean of its frames' planes. So before the
update the plane is measured and removed:
- Support: the cells the frame touches whose map height is confident (σh² ≤ ``registration_max_variance``: not
  gated, re-initialised or barely seen) and whose measurement passes the frame gate against it. The residuals
  r = p̃ − ĥ are fitted with θ = (dz, a, b) by weighted least squares, weights 1/(1/W + σh²), then three
  iteratively reweighted passes with the Huber loss (1.345σ), so that what changed (a person, a smeared edge)
  does not tilt the fit; a 3x3 normal-equation system from a few sums over the support (kernels.register_frame).
  Fewer than ``registration_min_cells`` support cells, or a support that spans no plane: not registered.
- θ measures the frame's plane e less the map's own offset b (the map rests on earlier frames, whose planes it
  averages), plus the fit's error n: θ = e − b + n, with Cov(e) = Σ_e, Cov(b) = P (the inverse of the summed
  information Σ_e⁻¹ of the frames fused, moved to the sensor) and Cov(n) = R (the fit's covariance, N⁻¹ scaled
  by the residual χ²/(n − 3)). The frame's plane is then estimated as K·θ, K = Σ_e(Σ_e + P + R)⁻¹ (a Kalman
  update of e with prior N(0, Σ_e)), removed from the frame's cells, and the frame's pose variance becomes the
  posterior Σ_e − K·Σ_e evaluated at each cell. The map's first frame has nothing to register against (it sets
  the map's offset, P = Σ_e); with P ≪ Σ_e later frames are aligned to the map almost fully. A θ beyond
  ``registration_bound`` σ of Σ_e + P + R (a wrong fit, or a pose jump) is not corrected.
- Each frame is corrected toward the map as it is when the frame comes, then fused as if independent, so b is set
  by the map's first few frames (on the noisy test sessions its first 5-8), not averaged over all of them. Gauge
  refit (``gauge_refit``, refit_map_offset): each registered frame keeps a sample of its cells (GAUGE_SAMPLES,
  with its uncorrected p̃); after the last frame every frame's plane is refitted against the final map and the
  map moved by their information-weighted mean, so it rests on the mean of all its frames' errors — the part that
  nothing in the data observes, with covariance P.
- The frames' corrections share the map's offset, so fusing them does not shrink its variance: once after the
  last frame (add_map_offset_variance) P's variance at each cell is added to σh².

The frame's measurement (p̃ less the frame's correction at the cell, σp²) is fused with the cell in one 1D Kalman
update, ĥ⁺ = (σp² ĥ⁻ + σh² p̃)/(σp² + σh²), σh²⁺ = σh² σp²/(σp² + σh²). Without the gate, the clusters and the
clamps this is what sequential scalar updates with the points would give if each carried its own pose error; with
them it is not (the gate decides per frame, the clamps apply per frame).

- First observation: the cell's prior is N(p̃, initial_variance) — the issue's initial σh² = 0.01 m² (10 cm) — and
  the frame's measurement is fused into it, so ĥ = p̃ and σh² = 0.01·σp²/(0.01 + σp²).
- Clamps: σh² is kept in [min_variance, max_variance] after every update.
- Mahalanobis gate (elevation_mapping, ANYbotics): a frame measurement with (p̃ − ĥ)² > gate²·(σh² + σp²) is not
  fused. elevation_mapping then, for a measurement from a later scan, adds ``multi_height_noise`` to σh² (policy
  "inflate"): a lasting change (a person left, a door opened) widens the gate frame by frame until the
  measurement passes; once σh² has reached max_variance the cell is re-initialised from the measurement, so
  even a large change is taken within a few frames while a single outlier frame is not. Policy "keep_higher"
  applies the within-frame rule between frames as well: a higher frame measurement re-initialises the cell, a
  lower one is dropped (for static scenes where overhangs should not erase the top surface).
- Visibility (elevation_mapping's ray tracing, elevation_mapping_cupy's clean-up of penetrated cells): before the
  update, ``visibility_rays`` rays of the frame (every k-th point, starting at a point that changes per frame) are
  traced from the sensor to their point; a cell that a ray passes below its stored height by more than
  ``visibility_margin`` + gate·σh loses its confidence (σh² = max_variance, so its next measurement
  re-initialises it), and a cell seen through again in a later frame is cleared (height, variance, count and
  class evidence), so what walked away (a person when not a dynamic class, a pushed box) leaves no bump even where
  the floor under it is not seen again.
  A ray stops two cells before its point; a cell changes at most once per frame, whatever the order of the rays.
- Semantics: every frame in which a cell is observed first multiplies its class evidence by ``class_decay``
  and then adds one observation split by the class shares of the frame's points in the cell (all of them, both
  clusters and the dynamic ones; background points are obstacle evidence; grid.ElevationMap.classes applies the
  dominance rule, and with ``merge_walkable`` keeps ground/stairs mixtures walkable). With decay λ, old evidence
  fades geometrically: a cell seen as a static class for ever and then as floor becomes ground after ⌈ln(1 −
  dominance)/ln λ⌉ floor frames (16 for λ = 0.9, dominance 0.8). Cells not observed keep their evidence.
  Three rules for the dynamic classes, which are things that stand on the terrain for a moment:
  - Where a dynamic class's point is a cell's highest in the frame, the walkable classes (WALKABLE) whose points
    there all lie more than ``dynamic_top_margin`` below it do not vote. The cell is the person's, not the floor's
    seen between the legs or under an arm: the map's class is its top surface's. A foot lower than
    the margin does not claim its cell; a wall keeps its votes, so a head that labels part of a wall person does not
    take the wall's cells (on the real D435 bag, obstacle 74.9% of the cells, 63.5% if walls lost their votes too).
  - A dynamic class's evidence decays by ``dynamic_decay`` instead of λ in a frame that sees the cell without it,
    so the trail a person walked fades once the floor there is seen again: 6 floor frames at 0.7 instead of 16.
  - A cell that has no height (only dynamic points have reached it, or this frame's rays cleared it) and no static
    point in the frame takes the terrain beside it: the lowest height in the nearest ring of cells that has one,
    up to ``dynamic_ground_search`` away (rounded up to whole cells). If its points, less the frame's registration
    plane, all lie less than ``dynamic_top_margin`` above that, they cast no votes (the cell's evidence only
    decays): they are the floor at a person's feet that the segmenter labelled person, in cells that no other frame
    sees (on the sample session 101 floor cells were mapped person this way). Every cell reads the heights as the
    frame's rays left them, before its updates, so the order of the cells does not matter.
  And two in the class layer (grid.ElevationMap.classes), for the floor under a person, which views that do not
  see the arm or the torso above it (out of the image, or its points in the next cell) label ground:
  - ``dynamic_share``: a cell where no class dominates but a dynamic class and the walkable classes together do is
    the dynamic class's if it holds at least that share (those floor votes are not a rival surface), not obstacle.
  - ``dynamic_closing``: the walkable cells that a closing of a dynamic class's cells by a square of that
    half-width adds are the dynamic class's: the floor seen between the legs or under an arm lies under the person.
  Measured over synthetic sessions in README, "People in the class layer", "A person's label spilt onto the
  floor" and "A person standing on the floor".
"""

from __future__ import annotations

import math

import numpy as np

from semcli.classes import NUM_CLASSES, TRAVERSABLE, SemanticClass
from semcli.config import FusionConfig
from semcli.pipeline.height import HeightMeasurements
from semcli.pipeline.kernels import (
    CLUSTER_FIELDS,
    POLICY_INFLATE,
    POLICY_KEEP_HIGHER,
    accumulate_cells,
    clear_seen_through,
    refit_planes,
    register_frame,
    sample_frame,
    update_cells,
)
from semcli.pipeline.tiles import TiledMap
from semcli.pipeline.workspace import Workspace

_POLICIES = {"inflate": POLICY_INFLATE, "keep_higher": POLICY_KEEP_HIGHER}
WALKABLE = np.isin(np.arange(NUM_CLASSES), list(TRAVERSABLE))
"""(class id,) bool: the classes a dynamic class stands on, whose votes its top point takes (ground, stairs)."""
GAUGE_SAMPLES = 512
"""Touched cells per registered frame kept for refit_map_offset (every k-th, spread over the view): its three
parameters need no more, and each frame costs 6,236 bytes (12 per sample, sensor xy, Σ_e and the count), so the
2,108-frame walk keeps 13 MB (26 MB at most while the store doubles)."""


def fuse(emap: TiledMap, meas: HeightMeasurements, params: FusionConfig, workspace: Workspace | None = None) -> int:
    """Fuse one frame's height measurements into ``emap`` in place (height, variance, count, class evidence);
    returns how many of them reached a cell (the rest fell outside the map's bound or were not finite), the points
    of ``dynamic_classes`` among them with their class votes only.

    The points are indexed into cells (allocating the tiles they land in first), the rays of a subset are
    traced, the points are clustered per touched cell, the frame is registered against the map, then every
    touched cell gets one update. A ``workspace`` reused over a map's frames keeps the scratch of the points and
    of the cells one frame touches, and the registration's knowledge of the map's offset (without one, or with a
    new one, the frame is the map's first: it is not registered); the per-cell scratch (slot, seen-through stamp)
    lives in the map's tiles."""
    n = len(meas)
    if n == 0:
        return 0
    ws = Workspace() if workspace is None else workspace
    capacity = n
    x, y, h, var = (np.ascontiguousarray(a, np.float32) for a in (meas.x, meas.y, meas.height, meas.variance))
    flat = ws.array("fusion.flat", (n,), np.int32)
    weight = ws.array("fusion.weight", (n,), np.float32)
    ox, oy = (float(v) for v in emap.origin_xy)
    res, float32 = float(emap.resolution), np.float32
    emap.index(x, y, h, var, flat, weight, ws.array("fusion.tile_keys", (n,), np.int32))
    layers = emap.flat("height"), emap.flat("variance"), emap.flat("count")
    evidence = emap.flat("class_evidence")
    nclass = evidence.shape[1]
    max_variance = float(float32(params.max_variance))  # the layer is float32: clamp to values it holds exactly
    sensor = np.zeros(3) if meas.origin is None else np.asarray(meas.origin, np.float64)
    if meas.origin is not None and params.visibility_rays > 0:
        emap.frames_traced += 1  # the stamps live in the map's tiles, so does the frame number
        frame = emap.frames_traced
        stamp = emap.flat("stamp")
        stride = max(1, n // params.visibility_rays)
        clear_seen_through(
            x, y, h, flat, sensor, frame % stride, stride, ox, oy, res, emap.table, *emap.table_origin,
            emap.shift, params.visibility_margin, params.mahalanobis_threshold, *layers, evidence, max_variance, stamp,
            frame,
        )  # fmt: skip
    slot = emap.flat("slot")
    cells = ws.array("fusion.cells", (capacity,), np.int32)
    sums = ws.array("fusion.sums", (capacity, CLUSTER_FIELDS), np.float64)
    votes = ws.array("fusion.votes", (capacity, nclass), np.int32)
    tops = ws.array("fusion.tops", (capacity, nclass), np.float32)
    labels = np.ascontiguousarray(meas.labels, np.uint8)
    gate = params.mahalanobis_threshold
    dynamic = dynamic_lookup(params.dynamic_classes, nclass)
    touched = accumulate_cells(flat, h, weight, labels, dynamic, params.cluster_gate, slot, cells, sums, votes, tops)
    grid = np.array([ox, oy, res])
    prior = np.zeros((3, 3)) if meas.pose_covariance is None else np.asarray(meas.pose_covariance, np.float64)
    plane, plane_cov = np.zeros(3), prior.copy()
    if params.registration and meas.pose_covariance is not None:
        register_frame(
            touched, cells, sums, layers[0], layers[1], params.upper_min_points, params.upper_min_share, grid,
            emap.tiles, emap.shift, sensor, prior, gate, params.registration_max_variance,
            params.registration_min_cells,
            params.registration_bound, ws.array("fusion.map_offset", (3, 3), np.float64, fill=0.0),
            ws.array("fusion.registration", (4, capacity), np.float64), plane, plane_cov,
        )  # fmt: skip
        if params.gauge_refit and np.trace(prior) > 0.0:
            _keep_samples(ws, touched, cells, sums, params, sensor, prior)
    return update_cells(  # every point that reached a cell cast one class vote there (dynamic ones only that)
        touched,
        slot,
        cells,
        sums,
        votes,
        tops,
        dynamic,
        WALKABLE[:nclass],
        math.inf if params.dynamic_top_margin is None else params.dynamic_top_margin,
        params.dynamic_decay,
        0 if params.dynamic_top_margin is None else math.ceil(params.dynamic_ground_search / res - 1e-9),
        *layers,
        evidence,
        params.upper_min_points,
        params.upper_min_share,
        params.initial_variance,
        float(float32(params.min_variance)),
        max_variance,
        gate,
        _POLICIES[params.outlier_policy],
        params.multi_height_noise,
        params.class_decay,
        grid,
        emap.tiles,
        emap.shift,
        sensor,
        plane,
        plane_cov,
        emap.table,
        *emap.table_origin,
    )


def dynamic_lookup(names: tuple[str, ...], nclass: int) -> np.ndarray:
    """(nclass,) bool: whether a point of each class id belongs to ``names`` (``dynamic_classes``)."""
    out = np.zeros(nclass, np.bool_)
    out[[SemanticClass[name.upper()] for name in names]] = True
    return out


def _keep_samples(
    ws: Workspace,
    touched: int,
    cells: np.ndarray,
    sums: np.ndarray,
    params: FusionConfig,
    sensor: np.ndarray,
    prior: np.ndarray,
) -> None:
    """Append the frame's samples for refit_map_offset to ``ws``'s records: at most GAUGE_SAMPLES touched cells
    with the frame's uncorrected p̃ and 1/W there, and its sensor xy and plane prior Σ_e."""
    count = ws.array("fusion.gauge.frames", (1,), np.int64, fill=0)
    i = int(count[0])
    count[0] = rows = i + 1
    store = _samples(ws, rows)
    store[3][i] = sample_frame(
        touched, cells, sums, params.upper_min_points, params.upper_min_share, store[0][i], store[1][i], store[2][i]
    )
    store[4][i, :2], store[4][i, 2:] = sensor[:2], prior.ravel()


def _samples(ws: Workspace, rows: int) -> tuple[np.ndarray, ...]:
    """The records of the first ``rows`` registered frames: cells, p̃, 1/W (rows, GAUGE_SAMPLES), kept (rows,) and
    sensor xy + Σ_e (rows, 11)."""
    return (
        ws.records("fusion.gauge.cells", rows, (GAUGE_SAMPLES,), np.int32),
        ws.records("fusion.gauge.meas", rows, (GAUGE_SAMPLES,), np.float32),
        ws.records("fusion.gauge.inv_w", rows, (GAUGE_SAMPLES,), np.float32),
        ws.records("fusion.gauge.kept", rows, (), np.int32),
        ws.records("fusion.gauge.frame", rows, (11,), np.float64),
    )


def _cell_xy(emap: TiledMap) -> tuple[np.ndarray, np.ndarray]:
    """x (n, 1, t) and y (n, t, 1) of the allocated tiles' cell centres from the map origin (broadcast to the
    (n, t, t) layers)."""
    t, n, res = emap.tile, emap.n_tiles, emap.resolution
    centre = (np.arange(t) + 0.5) * res  # of a tile's cells, from its corner
    x = emap.tiles[:n, 1, None, None] * (t * res) + centre[None, None, :]
    y = emap.tiles[:n, 0, None, None] * (t * res) + centre[None, :, None]
    return x, y


def refit_map_offset(emap: TiledMap, params: FusionConfig, workspace: Workspace) -> np.ndarray | None:
    """Move the map, once after its last frame, from the plane its first frames set to the information-weighted
    mean of all its frames' pose errors; returns that move (dz, a, b about the map origin), None when not done.

    Why: each registered frame is corrected toward the map as it is when the frame comes and then fused as if
    independent, so the map's offset plane b is set by its first few frames' errors, not averaged over all. What:
    frame i's measurements are p̃ = h + e_i + sensor noise (e_i its pose error plane, E[e_i] = 0, Cov(Tᵢe_i) = Σ_e,
    the pose prior about its sensor), the final map ĥ = h + b + cell noise, so the plane θ_i fitted to p̃ − ĥ over
    its kept samples (the registration's support rule and robust fit, kernels.refit_planes) is θ_i = Tᵢ(e_i − b) +
    n_i, Cov(n_i) = R_i (Tᵢ: a plane about the map origin seen about frame i's sensor). The generalised least-
    squares estimate of b from all θ_i, weights W_i = (Σ_e + R_i)⁻¹, is b̂ = −(Σ TᵢᵀW_iTᵢ)⁻¹ Σ TᵢᵀW_iθ_i; adding −b̂
    to every height leaves the map on b − b̂ = (Σ TᵢᵀW_iTᵢ)⁻¹ Σ TᵢᵀW_iTᵢe_i (+ the fits' errors), the information-
    weighted mean of the frames' true errors, whose covariance is (Σ TᵢᵀW_iTᵢ)⁻¹: that information replaces the
    workspace's map offset, so add_map_offset_variance (called next) adds its variance. Nothing without
    ``gauge_refit`` or frames."""
    frames = int(workspace.array("fusion.gauge.frames", (1,), np.int64, fill=0)[0])
    if not (params.registration and params.gauge_refit) or frames == 0:
        return None
    cells, meas, inv_w, kept, frame = _samples(workspace, frames)
    info, vector = np.zeros((3, 3)), np.zeros(3)
    grid = np.array([*emap.origin_xy, emap.resolution], np.float64)
    used = refit_planes(
        cells, meas, inv_w, kept, frame, emap.flat("height"), emap.flat("variance"), grid, emap.tiles, emap.shift,
        params.mahalanobis_threshold, params.registration_max_variance, params.registration_min_cells,
        params.registration_bound, workspace.array("fusion.registration", (4, GAUGE_SAMPLES), np.float64), info,
        vector,
    )  # fmt: skip
    if used == 0:
        return None
    move = np.linalg.solve(info, vector)  # −b̂
    x, y = _cell_xy(emap)
    emap.height[: emap.n_tiles] += (move[0] + move[1] * x + move[2] * y).astype(np.float32)
    workspace.array("fusion.map_offset", (3, 3), np.float64, fill=0.0)[:] = info
    return move


def add_map_offset_variance(emap: TiledMap, params: FusionConfig, workspace: Workspace) -> None:
    """Add the variance of the map's own offset plane (the pose errors of the frames it rests on, fusion.py) to
    every cell's σh², once after the last frame (clamped to ``max_variance``): the frames' corrections share it,
    so their fusion does not shrink it. Nothing without a frame registered in ``workspace``'s map."""
    info = workspace.array("fusion.map_offset", (3, 3), np.float64, fill=0.0)
    if params.registration is False or info[0, 0] == 0.0:
        return
    cov = np.linalg.inv(info)
    x, y = _cell_xy(emap)
    spread = cov[0, 0] + 2 * (cov[0, 1] * x + cov[0, 2] * y + cov[1, 2] * x * y) + cov[1, 1] * x**2 + cov[2, 2] * y**2
    variance = emap.variance[: emap.n_tiles]
    variance[:] = np.minimum(variance + spread.astype(np.float32), np.float32(params.max_variance))
