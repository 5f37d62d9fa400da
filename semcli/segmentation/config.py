"""Model configuration (backbone, FPN, heads, anchors, loss weights) from YAML in configs/model/; unknown keys fail."""

from __future__ import annotations

from pathlib import Path
from typing import Literal

import yaml
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    PositiveInt,
    ValidationError,
    ValidationInfo,
    field_validator,
    model_validator,
)

from semcli.errors import InputError

MODEL_CONFIG_DIR = Path(__file__).resolve().parents[2] / "configs" / "model"


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class BackboneConfig(_Strict):
    """ResNet / Res2Net bottleneck backbone; ``scale`` and ``base_width`` only matter for Res2Net."""

    kind: Literal["resnet", "res2net"] = "resnet"
    layers: tuple[PositiveInt, PositiveInt, PositiveInt, PositiveInt] = (3, 4, 6, 3)
    base_width: int = Field(64, ge=1)
    scale: int = Field(4, ge=1)


class LossConfig(_Strict):
    """YOLACT's loss weights and matching thresholds."""

    pos_iou: float = Field(0.5, gt=0, le=1)
    neg_iou: float = Field(0.4, gt=0, le=1)
    negpos_ratio: int = Field(3, ge=1)
    conf_weight: float = 1.0
    box_weight: float = 1.5
    mask_weight: float = 6.125
    semantic_weight: float = 1.0
    masks_to_train: int = Field(100, ge=1)


class SemanticHeadConfig(_Strict):
    """The semantic-segmentation head. ``convs`` 0 is YOLACT's: a 1x1 conv on P3 with per-class BCE that only
    shapes the features in training. ``convs`` > 0 is a dense head (P3-P5, ``convs`` 3x3 convs of ``channels``,
    softmax over background + classes at stride 4) whose per-pixel labels make build-map's class image, with the
    instance masks of ``instance_classes`` (countable objects) painted over them."""

    convs: int = Field(0, ge=0)
    channels: int = Field(64, ge=8)
    instance_classes: tuple[str, ...] = ("person", "door")
    depth_inputs: bool = False
    """The dense head also reads the depth aligned to the image (semantic_head.depth_features), unknown (zeros)
    where a frame or data set has none."""
    gravity_inputs: bool = False
    """With ``depth_inputs``, the head also reads which way is up (the pose's gravity): each depth cell's height
    relative to the camera and how horizontal its surface is (preprocess.gravity_grid); zeros without a pose."""
    context: bool = False
    """The dense head also reads a context branch on P5 (two convs and their image mean): what the whole image
    holds, beyond the few cells its convs at P3 see."""

    @model_validator(mode="after")
    def _depth_needs_a_dense_head(self) -> SemanticHeadConfig:
        if self.depth_inputs and not self.convs:
            raise ValueError("depth_inputs feed a dense semantic head (convs > 0)")
        return self

    @field_validator("context")
    @classmethod
    def _context_needs_a_dense_head(cls, value: bool, info: ValidationInfo) -> bool:
        if value and not info.data.get("convs"):
            raise ValueError("the context branch feeds a dense semantic head (convs > 0)")
        return value

    @field_validator("gravity_inputs")
    @classmethod
    def _gravity_needs_depth(cls, value: bool, info: ValidationInfo) -> bool:
        if value and not info.data.get("depth_inputs"):
            raise ValueError("gravity_inputs place the depth input's points: they need depth_inputs")
        return value


class ModelConfig(_Strict):
    """Everything that defines the network's shape (saved in checkpoints as ``model_config``)."""

    name: str
    input_size: int = Field(550, ge=64)
    width_multiplier: float = Field(1.0, gt=0, le=4)
    backbone: BackboneConfig = BackboneConfig()
    fpn_channels: int = Field(256, ge=8)
    num_prototypes: int = Field(32, ge=1)
    proto_convs: int = Field(3, ge=0)
    head_convs: int = Field(1, ge=0)
    anchor_scales: tuple[float, float, float, float, float] = (24, 48, 96, 192, 384)
    """Anchor side per level P3..P7 in pixels at a 550-pixel input (YOLACT); scaled with input_size."""
    aspect_ratios: tuple[float, ...] = (1.0, 0.5, 2.0)
    head_norm: Literal["none", "group"] = "none"
    """Normalisation of the FPN, prediction-head and protonet convs: "none" is YOLACT (a pretrained backbone);
    "group" (GroupNorm, 32 groups) lets a model trained from scratch learn its prototypes (ScratchDet)."""
    semantic_head: SemanticHeadConfig = SemanticHeadConfig()
    loss: LossConfig = LossConfig()


def scaled(channels: int, multiplier: float) -> int:
    """Channel count after the width multiplier, at least 8 and a multiple of 4 (keeps convs efficient)."""
    return max(8, round(channels * multiplier / 4) * 4)


def load_model_config(name_or_path: str | Path) -> ModelConfig:
    """Read a model config by name (``configs/model/<name>.yaml``) or path; bad keys raise a one-line InputError."""
    path = Path(name_or_path)
    if not path.suffix:
        path = MODEL_CONFIG_DIR / f"{name_or_path}.yaml"
    if not path.is_file():
        known = ", ".join(sorted(p.stem for p in MODEL_CONFIG_DIR.glob("*.yaml")))
        raise InputError(f"model config {name_or_path}: not found (known configs: {known})")
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as exc:
        raise InputError(f"model config {path}: not valid YAML ({str(exc).splitlines()[0]})") from exc
    return model_config_from_dict(data, str(path))


def model_config_from_dict(data: object, source: str) -> ModelConfig:
    """Validate a config mapping (from YAML or a checkpoint); ``source`` names it in the one-line error."""
    if not isinstance(data, dict):
        raise InputError(f"model config {source}: expected a mapping of keys")
    try:
        return ModelConfig.model_validate(data)
    except ValidationError as exc:
        err = exc.errors()[0]
        key = ".".join(str(p) for p in err["loc"])
        if err["type"] == "extra_forbidden":
            raise InputError(f"model config {source}: unknown key '{key}'") from exc
        raise InputError(f"model config {source}: invalid '{key}': {err['msg']}") from exc
