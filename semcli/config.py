"""The build-map configuration: YAML validated by pydantic (unknown keys and bad values are one-line errors).

``configs/build_map.yaml`` holds every default; a user's ``--config FILE`` and ``--set key.path=value``
overrides are merged over it key by key, so a user file only names what it changes.
"""

from __future__ import annotations

import copy
import re
from pathlib import Path
from typing import Annotated, Any, Literal, TypeVar

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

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


class Defaulted(Strict):
    """A section whose null values keep the default of the parameter class it configures."""

    def set_values(self) -> dict[str, Any]:
        """The parameters this section sets (the non-null ones)."""
        return {k: v for k, v in self.model_dump().items() if v is not None}


class MapConfig(Strict):
    """Extent (m) and resolution (m per cell) of the map, and where its centre lies in the map frame."""

    size: tuple[Positive, Positive]
    resolution: Annotated[float, Field(gt=0, le=1)]
    center: Literal["auto"] | tuple[float, float]
    """``auto``: a quarter of the map's smaller side ahead of the first camera position, along its view."""

    @model_validator(mode="after")
    def _not_too_big(self) -> MapConfig:
        cells = (self.size[0] / self.resolution) * (self.size[1] / self.resolution)
        if cells > 64e6:
            raise ValueError(f"map of {cells:.3g} cells is too large (size/resolution, at most 64 M cells)")
        return self


class SegmenterConfig(Strict):
    """Which segmenter labels the pixels: the session's recorded labels or the YOLACT model."""

    kind: Literal["recorded", "model"]
    model: Path | None
    """Checkpoint for ``kind: model``; null = sample_data/segmenter.pt."""
    score_threshold: Annotated[float, Field(ge=0, lt=1)]


class CloudConfig(Strict):
    """Depth range (m) and pixel stride of the semantic point cloud."""

    min_depth: NonNegative
    max_depth: Positive
    stride: Annotated[int, Field(ge=1, le=64)]

    @model_validator(mode="after")
    def _range(self) -> CloudConfig:
        if self.max_depth <= self.min_depth:
            raise ValueError("max_depth must be greater than min_depth")
        return self


class PoseConfig(Strict):
    """Pose source (``tf``: the session's /tf; ``static``: fixed height/pitch/roll; ``imu``: gravity at a height)."""

    source: Literal["tf", "static", "imu"]
    height: float
    """Camera height above the floor (m) for ``static`` and ``imu``."""
    pitch_deg: Annotated[float, Field(ge=-90, le=90)]
    """Downward tilt of the optical axis for ``static`` (positive looks down)."""
    roll_deg: Annotated[float, Field(ge=-90, le=90)]
    rotation_std_deg: NonNegative
    """Standard deviation of each pose rotation angle (drives the rotation part of the height variance)."""


class SensorConfig(Defaulted):
    """Sensor noise model σ_axial = a + b(z−c)² + d·z^e, σ_lateral = lateral·z; null keeps the D455 default."""

    a: NonNegative | None = None
    b: NonNegative | None = None
    c: float | None = None
    d: NonNegative | None = None
    e: float | None = None
    lateral: NonNegative | None = None


class FusionConfig(Defaulted):
    """Kalman height fusion and semantic evidence parameters (semcli.pipeline.fusion); null keeps its default."""

    initial_variance: Positive | None = None
    min_variance: Positive | None = None
    max_variance: Positive | None = None
    mahalanobis_threshold: Positive | None = None
    outlier_policy: Literal["inflate", "keep_higher"] | None = None
    multi_height_noise: NonNegative | None = None
    class_dominance: Annotated[float, Field(gt=0, le=1)] | None = None
    class_decay: Annotated[float, Field(gt=0, le=1)] | None = None

    @model_validator(mode="after")
    def _valid_with_the_defaults(self) -> FusionConfig:
        """The values set here with FusionParams' defaults for the rest must be valid parameters (a min_variance
        above the default max_variance is an error here, naming the file, not later in the run)."""
        from semcli.pipeline.fusion import FusionParams  # lazy: the kernels load numba

        FusionParams(**self.set_values())
        return self


class ColorsConfig(Strict):
    """Display color (#rrggbb) of each map class (pictures and the classes.tif color table)."""

    ground: str
    stairs: str
    person: str
    door: str
    obstacle: str

    @field_validator("*")
    @classmethod
    def _hex(cls, v: str) -> str:
        if not _HEX.match(v):
            raise ValueError(f"{v!r} is not a #rrggbb color")
        return v


class FramesConfig(Strict):
    """Which frames to map: every ``step``-th, at most ``max`` (null = all)."""

    step: Annotated[int, Field(ge=1)]
    max: Annotated[int, Field(ge=1)] | None


class BuildMapConfig(Strict):
    """Everything `semcli build-map` needs besides the session."""

    map: MapConfig
    segmenter: SegmenterConfig
    cloud: CloudConfig
    pose: PoseConfig
    sensor: SensorConfig
    fusion: FusionConfig
    colors: ColorsConfig
    frames: FramesConfig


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
