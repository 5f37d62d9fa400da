"""The build-map configuration: YAML validated by pydantic (unknown keys and bad values are one-line errors).

Every parameter is declared once, here, with its documented default; ``configs/build_map.yaml`` shows the same
values for users (tests/test_config.py checks that the two agree). A user's ``--config FILE`` and
``--set key.path=value`` overrides are merged over the YAML key by key, so a user file only names what it
changes. The pipeline's stages take these frozen sections as their parameters.
"""

from __future__ import annotations

import copy
import re
from pathlib import Path
from typing import Annotated, Any, Literal, TypeVar

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from semcli.classes import SEGMENTATION_CLASSES, TRAVERSABLE, SemanticClass
from semcli.errors import InputError

REPO_ROOT = Path(__file__).resolve().parents[1]
CONFIG_DIR = REPO_ROOT / "configs"
DEFAULT_BUILD_MAP_CONFIG = CONFIG_DIR / "build_map.yaml"

Model = TypeVar("Model", bound=BaseModel)
_HEX = re.compile(r"^#[0-9a-fA-F]{6}$")

Positive = Annotated[float, Field(gt=0)]
NonNegative = Annotated[float, Field(ge=0)]


class Strict(BaseModel):
    """Base of every config section: unknown keys are errors, values are immutable."""

    model_config = ConfigDict(extra="forbid", frozen=True)


D455_BASELINE_M = 0.095
"""Stereo baseline of the D455 (Intel RealSense D400 series datasheet)."""
D455_SUBPIXEL_PX = 0.08
"""Typical subpixel disparity RMS of the D4 ASIC (Grunnet-Jepsen et al., Intel, "Tuning depth cameras for best
performance": depth RMS error = z² · subpixel / (f_px · baseline))."""
D455_FOCAL_PX = 447.0
"""Depth focal length at 848x480: 424 px / tan(87°/2) with the D455's 87° horizontal field of view."""
D455_LATERAL_PX = 0.15
"""Lateral (in-image) localisation std of a depth pixel. The pixel's ray is known exactly; the point's lateral
error comes from the stereo matcher's window, which localises the matched patch to a fraction of a pixel — we
take ~2x the 0.08 px subpixel disparity RMS (the 0.1-0.2 px range), so σ_lat = 0.15 px · z / f."""


class MapConfig(Strict):
    """Bound (m, optional) and resolution (m per cell) of the map, and where its centre lies in the map frame."""

    size: tuple[Positive, Positive] | None = None
    """null: unbounded (tiles are allocated where points land); [x, y]: a box, points outside it are counted
    (``outside_map``) and dropped."""
    resolution: Annotated[float, Field(gt=0, le=1)] = 0.02
    center: Literal["auto"] | tuple[float, float] = "auto"
    """``auto``: a quarter of the map's smaller side ahead of the first camera position, along its view."""

    @model_validator(mode="after")
    def _not_too_big(self) -> MapConfig:
        if self.size is None:
            return self
        cells = (self.size[0] / self.resolution) * (self.size[1] / self.resolution)
        if cells > 64e6:
            raise ValueError(f"map of {cells:.3g} cells is too large (size/resolution, at most 64 M cells)")
        return self


class SegmenterConfig(Strict):
    """Which segmenter labels the pixels: the session's recorded labels or the YOLACT model."""

    kind: Literal["recorded", "model"] = "model"
    model: Path | None = None
    """Checkpoint for ``kind: model``; null = sample_data/segmenter.pt."""
    score_threshold: Annotated[float, Field(ge=0, lt=1)] = 0.3
    depth_guide: NonNegative = 0.05
    """Relative depth scale σ_r of the depth-guided upsampling of the dense head's labels on frames with depth
    aligned to color (a head sample whose depth differs from a pixel's by Δz weighs (1 + (Δz/σ_r z)²)⁻²), so that
    class edges follow depth edges (segmentation/depth_guided.py); 0: plain bilinear."""


class CloudConfig(Strict):
    """Depth range (m) and pixel stride of the semantic point cloud."""

    min_depth: NonNegative = 0.3
    max_depth: Positive = 3.5
    stride: Annotated[int, Field(ge=1, le=64)] = 1
    min_incidence_deg: Annotated[float, Field(ge=0, lt=90)] = 5.0
    """Pixels whose depth jumps to a neighbour's by more than a surface at this grazing angle would are dropped as
    mixed (flying) pixels of a depth edge (semcli.pipeline.cloud); 0 keeps them."""

    @model_validator(mode="after")
    def _range(self) -> CloudConfig:
        if self.max_depth <= self.min_depth:
            raise ValueError("max_depth must be greater than min_depth")
        return self


class PoseConfig(Strict):
    """Pose source (``tf``: the session's /tf; ``static``: fixed height/pitch/roll; ``imu``: gravity at a height)."""

    source: Literal["tf", "static", "imu"] = "tf"
    height: Annotated[float, Field(gt=0, le=10, allow_inf_nan=False)] = 0.5
    """Camera height above the floor (m) for ``static`` and ``imu``: 0 < height <= 10 m (a robot or hand-held
    camera; NaN, negative and absurd values are errors)."""
    pitch_deg: Annotated[float, Field(ge=-90, le=90)] = 30.0
    """Downward tilt of the optical axis for ``static`` (positive looks down)."""
    roll_deg: Annotated[float, Field(ge=-90, le=90)] = 0.0
    rotation_std_deg: NonNegative = 0.2
    """Standard deviation of each pose rotation angle (drives the rotation part of the height variance)."""
    translation_std_m: NonNegative = 0.01
    """Standard deviation of the pose's vertical position (m): a visual-inertial SLAM /tf is typically good to about
    1% of the distance travelled, i.e. centimetres over a room; it is shared by all points of a frame."""


class SensorConfig(Strict):
    """Depth noise: axial σ = a + b(z−c)² + d·z^e (m, z in m, along the ray), lateral σ = lateral·z.

    Defaults: the D455 stereo model σ_z = z²·subpixel/(f·baseline) = 0.08/(447·0.095)·z² ≈ 0.00188·z²
    (Intel D400 datasheet and "Tuning depth cameras for best performance"), lateral 0.15 px / 447 px.
    """

    a: NonNegative = 0.0
    b: NonNegative = D455_SUBPIXEL_PX / (D455_FOCAL_PX * D455_BASELINE_M)
    c: float = 0.0
    d: NonNegative = 0.0
    e: float = 1.0
    lateral: NonNegative = D455_LATERAL_PX / D455_FOCAL_PX

    def axial_std(self, z: Any) -> Any:
        """Axial (depth) standard deviation in metres at depth ``z`` (a float or an array)."""
        return self.a + self.b * (z - self.c) ** 2 + self.d * z**self.e


class FusionConfig(Strict):
    """Kalman height fusion and semantic evidence parameters (semcli.pipeline.fusion documents the model)."""

    initial_variance: Positive = 0.01
    """σh² (m²) of a cell's prior at its first observation (the paper's 0.01)."""
    min_variance: Positive = 1e-6
    """Lower clamp of σh² (m²): (1 mm)², so a cell never becomes too sure to follow the scene."""
    max_variance: Positive = 0.01
    """Upper clamp of σh² (m²); an "inflate" cell at this variance is re-initialised by a gated measurement."""
    mahalanobis_threshold: Positive = 2.5
    """Gate on |p̃ − ĥ| / sqrt(σh² + σp²) (elevation_mapping's default 2.5); .inf disables gating."""
    outlier_policy: Literal["inflate", "keep_higher"] = "inflate"
    multi_height_noise: NonNegative = 0.003
    """Variance (m²) added to a cell per gated frame under "inflate"."""
    cluster_gate: Positive = 3.5
    """Mahalanobis gate of one point against a height cluster of its frame in its cell (fusion.py): wider than the
    frame gate, since cutting a point's noise tail biases a mean of many points by more than its shrinking σ."""
    upper_min_points: Annotated[int, Field(ge=1)] = 3
    """Points an upper height cluster of one frame in one cell needs to be that frame's measurement of the cell."""
    upper_min_share: Annotated[float, Field(ge=0)] = 0.5
    """...and its share of the lower cluster's points (fewer: the cluster with more points is the measurement)."""
    registration: bool = False
    """Register each frame's heights against the map before fusing them (fusion.py): the pose's z, roll and pitch
    error, fitted as a plane over the cells the map already knows, is removed from the frame. Off by default: it
    pays for poses with independent per-frame error (noisy session, seed 0: floor MAE 4.2 -> 2.3 mm) but its own
    small fit errors add up as drift over long sessions with good poses (the 2,108-frame walk: floor 1.3 -> 4.8 mm)."""
    registration_max_variance: Positive = 2.5e-4
    """Map cells whose σh² (m²) is at most this support the registration ((1.6 cm)²: a cell seen once with the
    default pose error qualifies, a gated or re-initialised one does not)."""
    registration_min_cells: Annotated[int, Field(ge=4)] = 100
    """Support cells a frame needs to be registered (fewer: fused as it is)."""
    registration_bound: Positive = 4.0
    """A fitted offset beyond this many σ of what the pose and map errors explain is not corrected."""
    gauge_refit: bool = True
    """With ``registration``: after the last frame, refit every frame's plane against the final map and move the
    map by the information-weighted mean of those planes (fusion.refit_map_offset), so that it rests on the mean of
    all its frames' pose errors instead of on its first frames' (noisy sessions, seeds 0-9: floor MAE 5.6 -> 2.6 mm)."""
    visibility_rays: Annotated[int, Field(ge=0)] = 1000
    """Rays per frame traced to clear cells seen through (0 = no visibility clean-up)."""
    visibility_margin: NonNegative = 0.05
    """How far (m) beyond gate·σh a ray must pass below a cell's height to count as seeing through it (pose and
    depth errors of the ray itself)."""
    dynamic_classes: tuple[str, ...] = ("person",)
    """Classes of things that move (fusion.py): their points add class evidence but no height, variance, count or
    registration support, so where a person stood the terrain has a hole (inpainted where small and enclosed), not a
    bump (noisy test sessions, seeds 0-4: floor RMSE 6.9 -> 3.7 mm; [] fuses their heights like any other)."""
    dynamic_top_margin: NonNegative | None = 0.1
    """Where a dynamic class's point is the highest in a cell in a frame, the walkable classes whose points there all
    lie more than this (m) below it cast no votes in that frame (fusion.py, Semantics): the cell is the person's, not
    the floor's seen under an arm or between the legs. None: every point votes by its share."""
    dynamic_ground_search: NonNegative = 0.1
    """How far (m, rounded up to whole cells) beside a cell that has no height and only dynamic points in a frame the
    terrain is looked for: if those points all lie less than ``dynamic_top_margin`` above the lowest height in the
    nearest ring of cells that has one, they cast no votes (fusion.py, Semantics): the floor at a person's feet that
    the segmenter labelled person. 0, or ``dynamic_top_margin`` None: they vote."""
    class_dominance: Annotated[float, Field(gt=0, le=1)] = 0.8
    """Share of the evidence a class must exceed to be the cell's class (else obstacle)."""
    merge_walkable: bool = True
    """Where no class dominates but ground and stairs together do, the cell takes the larger of the two instead of
    obstacle (grid.ElevationMap.classes): a segmenter that confuses the two walkable classes should not block the
    way (false = the paper's rule as written)."""
    dynamic_share: Annotated[float, Field(gt=0, le=1)] | None = 0.5
    """Where no class dominates but a dynamic class and the walkable classes together do, the cell is the dynamic
    class's if it holds at least this share of the evidence (grid.ElevationMap.classes): the floor that some views
    saw under a person's arms is not a rival surface, so the cell is the person's rather than obstacle. Both are
    untraversable, so the traversable layer is the same. None: obstacle, as the dominance rule alone gives."""
    dynamic_closing: NonNegative = 0.04
    """Half-width (m, rounded to the nearest whole cell, halves up) of the square by which each dynamic class's cells
    are closed in the class layer; the ground and stairs cells the closing adds take the class
    (grid.ElevationMap.classes): the floor seen through a gap up to twice as wide (along a row or a column) between
    a person's cells, between the legs or under an arm, lies under the person (it is untraversable, too). Walls
    stay obstacle. 0: no closing."""
    class_decay: Annotated[float, Field(gt=0, le=1)] = 0.9
    """Factor on a cell's class evidence per frame in which the cell is observed (1 = plain counts)."""
    dynamic_decay: Annotated[float, Field(gt=0, le=1)] = 0.7
    """Factor on a dynamic class's evidence per frame in which the cell is observed without it (class_decay where it
    is seen): who walked on is gone from where the floor is seen again, so their trail fades in a few frames."""

    @field_validator("dynamic_classes")
    @classmethod
    def _known_classes(cls, v: tuple[str, ...]) -> tuple[str, ...]:
        unknown = [name for name in v if name not in SEGMENTATION_CLASSES]
        if unknown:
            raise ValueError(f"unknown class {unknown[0]!r} (the classes are {', '.join(SEGMENTATION_CLASSES)})")
        walkable = [name for name in v if SemanticClass[name.upper()] in TRAVERSABLE]
        if walkable:
            raise ValueError(f"{walkable[0]!r} is walkable: a dynamic class is a thing that stands on the terrain")
        return v

    @model_validator(mode="after")
    def _clamps(self) -> FusionConfig:
        if self.min_variance > self.max_variance:
            raise ValueError(
                f"need 0 < min_variance <= max_variance (got {self.min_variance:g}, {self.max_variance:g})"
            )
        return self


class ColorsConfig(Strict):
    """Display color (#rrggbb) of each map class (pictures and the classes.tif color table)."""

    ground: str = "#9e9e9e"
    stairs: str = "#1f77b4"
    person: str = "#d62728"
    door: str = "#8c564b"
    obstacle: str = "#ff7f0e"

    @field_validator("*")
    @classmethod
    def _hex(cls, v: str) -> str:
        if not _HEX.match(v):
            raise ValueError(f"{v!r} is not a #rrggbb color")
        return v


class FramesConfig(Strict):
    """Which frames to map: every ``step``-th, at most ``max`` (null = all)."""

    step: Annotated[int, Field(ge=1)] = 1
    max: Annotated[int, Field(ge=1)] | None = None


class RobotConfig(Strict):
    """The robot's limits for geometric traversability (semcli.pipeline.traversability defines the filters).

    Defaults: a mid-size legged robot (ANYmal-class: steps up to 20 cm, slopes up to 35° (the steepest common
    stairs), about 0.6 m across)."""

    max_step: Positive = 0.2
    """Highest edge (m) the robot steps over or up; stairs are traversable when their riser is lower."""
    max_slope_deg: Annotated[float, Field(gt=0, le=90)] = 35.0
    """Steepest inclination of the ground under the footprint (degrees)."""
    max_roughness: Positive = 0.05
    """Largest RMS deviation of the ground from its local median under the footprint (m)."""
    footprint_radius: Positive = 0.3
    """Radius (m) of the disc the robot occupies: slope, step and roughness are taken over it."""
    step_radius: Positive = 0.05
    """Radius (m) of the step filter's window: wider than a blurred edge (2-3 cells), narrower than half a tread."""


class InpaintConfig(Strict):
    """Filling small holes of the height layer with OpenCV's inpainting (elevation_mapping_cupy's plugin)."""

    max_hole_area: NonNegative = 0.04
    """Largest unobserved region (m²) enclosed by observed cells that is filled; 0 disables inpainting."""
    radius: Positive = 0.1
    """Neighbourhood (m) cv2.inpaint draws from around each filled cell."""


class ChecksConfig(Strict):
    """Plausibility checks of a run (semcli.pipeline.checks): what is warned about, and whether warnings fail."""

    strict: bool = False
    """Warnings are errors (``--strict``): the run stops at the first one with exit status 1."""
    gravity_tolerance_deg: Annotated[float, Field(gt=0, le=90)] = 10.0
    """Largest angle between the map's +z and the measured up direction (IMU, else dominant planes) not warned about."""
    height_range: tuple[float, float] = (-3.0, 5.0)
    """Plausible map heights (m); more than 1% of the mapped cells outside is a warning."""

    @model_validator(mode="after")
    def _ordered(self) -> ChecksConfig:
        if not self.height_range[0] < self.height_range[1]:
            raise ValueError("height_range must be [low, high] with low < high")
        return self


class OutputsConfig(Strict):
    """Which file holds the map's layers: map.npz (dense arrays of the map's box) or map_tiles.npz (its tiles)."""

    map_file: Literal["auto", "dense", "tiles"] = "auto"
    """``dense``: map.npz; ``tiles``: map_tiles.npz (semcli/pipeline/maptiles.py); ``auto``: map.npz while the
    box has at most ``dense_max_cells`` cells, map_tiles.npz above."""
    dense_max_cells: Annotated[int, Field(ge=1)] = 1 << 22
    """4.2 M cells (a 41 m square at 2 cm): map.npz then loads into at most ~250 MB (about 60 B per cell of its
    layers). The sample session's box (0.1 M cells; 0.36 M as a 12 m box) and the 112 m long walk's (2.7 M,
    a third of it observed) stay below, so they keep map.npz; a building or a sparse survey goes per tile."""


class BuildMapConfig(Strict):
    """Everything `semcli build-map` needs besides the session."""

    map: MapConfig = MapConfig()
    segmenter: SegmenterConfig = SegmenterConfig()
    cloud: CloudConfig = CloudConfig()
    pose: PoseConfig = PoseConfig()
    sensor: SensorConfig = SensorConfig()
    fusion: FusionConfig = FusionConfig()
    colors: ColorsConfig = ColorsConfig()
    frames: FramesConfig = FramesConfig()
    robot: RobotConfig = RobotConfig()
    inpaint: InpaintConfig = InpaintConfig()
    checks: ChecksConfig = ChecksConfig()
    outputs: OutputsConfig = OutputsConfig()


def read_yaml(path: Path) -> dict[str, Any]:
    """A YAML file's top-level mapping; a missing or malformed file is a one-line InputError naming it."""
    if not path.is_file():
        raise InputError(f"{path}: {'is a folder, not a config file' if path.is_dir() else 'config file not found'}")
    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8"))
    except yaml.YAMLError as exc:
        raise InputError(f"{path}: not valid YAML ({str(exc).splitlines()[0]})") from exc
    except UnicodeDecodeError as exc:
        raise InputError(f"{path}: not a UTF-8 text file (byte {exc.start})") from exc
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise InputError(f"{path}: expected a mapping of keys at the top level")
    return data


def validate(model: type[Model], data: dict[str, Any], source: str) -> Model:
    """Validate ``data`` as ``model``; the first problem becomes 'SOURCE: key.path: what is wrong'."""
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        errors = exc.errors()
        err = errors[0]
        key = ".".join(str(p) for p in err["loc"]) or "(top level)"
        if err["type"] == "extra_forbidden":
            msg = "unknown key"
        elif err["type"] == "missing":
            msg = "missing key"
        elif err["type"] == "value_error" or isinstance(err.get("input"), dict):
            msg = err["msg"].removeprefix("Value error, ")
        else:
            msg = f"{err['msg']} (got {err.get('input')!r})"
        more = f" (and {len(errors) - 1} more problems)" if len(errors) > 1 else ""
        raise InputError(f"{source}: {key}: {msg}{more}") from exc


def merge(base: dict[str, Any], override: dict[str, Any]) -> dict[str, Any]:
    """``override`` merged into a copy of ``base``, mapping by mapping (other values replace)."""
    out = copy.deepcopy(base)
    for key, value in override.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = merge(out[key], value)
        else:
            out[key] = copy.deepcopy(value)
    return out


def parse_override(text: str) -> dict[str, Any]:
    """``key.path=value`` (value in YAML syntax) as a nested mapping."""
    key, sep, raw = text.partition("=")
    if not sep or not key.strip() or any(not p for p in key.strip().split(".")):
        raise InputError(f"--set {text}: expected key.path=value")
    try:
        value = yaml.safe_load(raw) if raw.strip() else None
    except yaml.YAMLError as exc:
        raise InputError(f"--set {text}: value is not valid YAML") from exc
    out: dict[str, Any] = {}
    node = out
    parts = key.strip().split(".")
    for p in parts[:-1]:
        node = node.setdefault(p, {})
    node[parts[-1]] = value
    return out


def load_build_map_config(
    path: Path | None = None, overrides: dict[str, Any] | None = None, *, defaults: Path = DEFAULT_BUILD_MAP_CONFIG
) -> BuildMapConfig:
    """The shipped defaults, merged with the user's file (if any) and then ``overrides`` (nested mapping)."""
    data = read_yaml(defaults)
    source = display_path(defaults)
    if path is not None:
        data = merge(data, read_yaml(path))
        source = display_path(path)
    if overrides:
        data = merge(data, overrides)
        source += " + command line"
    return validate(BuildMapConfig, data, source)


def display_path(path: Path) -> str:
    """``path`` relative to the working directory where it lies below it (shorter error messages)."""
    try:
        return str(path.resolve().relative_to(Path.cwd()))
    except ValueError:
        return str(path)
