"""Stage 1: a per-pixel class image of the color image, from the session's recorded labels or the model."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Protocol

import numpy as np

from semcli.classes import SemanticClass
from semcli.errors import InputError
from semcli.frame import Frame
from semcli.geometry import RigidTransform
from semcli.pipeline.register import color_depth


class Segmenter(Protocol):
    """Maps a frame (and its pose T_map_color, when known) to an (H, W) uint8 image of semcli.classes.SemanticClass
    ids in the color image."""

    def __call__(self, frame: Frame, pose: RigidTransform | None = None) -> np.ndarray: ...


class RecordedSegmenter:
    """The labels a synthetic session recorded with each frame (exact ground truth, no model needed)."""

    def __init__(self, session: str | Path = "the session") -> None:
        self.session = str(session)

    def __call__(self, frame: Frame, pose: RigidTransform | None = None) -> np.ndarray:
        if frame.ground_truth is None:
            raise InputError(
                f"{self.session}: frame {frame.index} has no recorded labels; use --segmenter model --model CKPT"
            )
        return frame.ground_truth.class_image


def _class_lut(names: list[str] | tuple[str, ...]) -> np.ndarray:
    """Lookup from predictor ids (index in ``names`` + 1, 0 background) to SemanticClass ids, by class name."""
    lut = np.zeros(256, np.uint8)
    for i, name in enumerate(names):
        member = SemanticClass.__members__.get(str(name).upper())
        lut[i + 1] = SemanticClass.BACKGROUND if member is None else member
    return lut


class ModelSegmenter:
    """The trained YOLACT model (semcli.segmentation.predictor): its class image, the instance masks flattened by
    score or, with a dense semantic head, its labels with the masks of the checkpoint's ``instance_classes`` (none
    in the shipped one) painted over them. A frame's depth in the color image's pixels (registered to it when
    recorded raw, register.py) is the input of a depth-aware head and guides the labels onto depth edges
    (``depth_guide`` > 0, segmentation/depth_guided.py); a gravity-aware head also reads which way is up from the
    frame's pose (the run's: /tf, the IMU's gravity or the configured static pose)."""

    def __init__(self, checkpoint: Path, score_threshold: float, depth_guide: float = 0.0) -> None:
        if not Path(checkpoint).is_file():
            raise InputError(f"{checkpoint}: model checkpoint not found")
        from semcli.segmentation.predictor import Predictor  # torch is imported only when the model is used

        self._predictor: Any = Predictor.from_checkpoint(Path(checkpoint), score_threshold=score_threshold)
        self._lut = _class_lut(self._predictor.classes)
        self.depth_guide = depth_guide
        self._reads_depth = depth_guide > 0 or self._predictor.cfg.semantic_head.depth_inputs

    def __call__(self, frame: Frame, pose: RigidTransform | None = None) -> np.ndarray:
        if frame.color is None:
            raise InputError(f"frame {frame.index} has no color image; the model segmenter needs color")
        depth = color_depth(frame) if self._reads_depth else None
        up = None if pose is None else pose.up
        labels = self._predictor.class_image(frame.color, depth, self.depth_guide, up, frame.color_intrinsics)
        return self._lut[labels]


def make_segmenter(
    kind: str,
    model: Path | None,
    score_threshold: float,
    *,
    session: str | Path = "the session",
    depth_guide: float = 0.0,
) -> Segmenter:
    """The segmenter named by ``--segmenter`` ("recorded" or "model"; "model" needs ``--model CKPT``)."""
    if kind == "recorded":
        return RecordedSegmenter(session)
    if kind == "model":
        if model is None:
            raise InputError("--segmenter model needs --model CKPT (a checkpoint from 'semcli train')")
        return ModelSegmenter(model, score_threshold, depth_guide)
    raise InputError(f"--segmenter: unknown segmenter {kind!r} (choose 'recorded' or 'model')")
