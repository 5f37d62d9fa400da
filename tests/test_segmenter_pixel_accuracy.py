"""build-map's segmenter_pixel_accuracy and segmenter_pixel_iou: a model segmenter's class images against the
recorded labels, accumulated over the mapped frames that carry labels (the step scene's exact labels; the recorded
segmenter reports none)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
from map_scenes import StepScene

from semcli.classes import SemanticClass
from semcli.config import load_build_map_config
from semcli.frame import Frame
from semcli.geometry import CameraIntrinsics, RigidTransform
from semcli.pipeline.report import build_report
from semcli.pipeline.run import run_pipeline
from semcli.pipeline.segment import RecordedSegmenter

K = CameraIntrinsics(width=160, height=120, fx=100.0, fy=100.0, cx=79.5, cy=59.5)
SCENE = StepScene(camera_height=1.0, pitch=np.radians(40.0), step_x=2.0, step_height=0.15)
CFG = load_build_map_config(
    overrides={
        "map": {"size": [6.0, 6.0], "resolution": 0.05, "center": [2.5, 0.0]},
        "cloud": {"min_depth": 0.1, "max_depth": 8.0},
        "pose": {"source": "tf"},
    }
)


def _frames() -> list[Frame]:
    """Two frames with recorded labels and one without (which a model segmenter maps but cannot be scored on)."""
    frame = SCENE.frame(K)
    return [replace(frame, index=0), replace(frame, index=1), replace(frame, index=2, ground_truth=None)]


def _all_ground(frame: Frame, pose: RigidTransform | None = None) -> np.ndarray:
    """A 'model' that calls every pixel ground: right exactly where the recorded labels say ground."""
    return np.full(frame.depth.shape, SemanticClass.GROUND, np.uint8)


def _report(result) -> dict:
    timing = {"frames": 3, "total": {}, "rate_hz": 0.0}
    return build_report({"frames_in_session": 3}, CFG, result, result.emap.classes(0.8), None, timing)


def test_model_segmenter_pixel_accuracy_against_recorded_labels() -> None:
    labels = SCENE.frame(K).ground_truth.class_image
    ground = int(np.count_nonzero(labels == SemanticClass.GROUND))
    assert 0 < ground < labels.size  # the step scene has floor and stairs, so the answer is neither 0 nor 1
    result = run_pipeline(_frames(), CFG, _all_ground)
    assert result.frames_mapped == 3
    stairs = int(np.count_nonzero(labels == SemanticClass.STAIRS))
    assert ground + stairs == labels.size
    assert result.segmenter_confusion.sum() == 2 * labels.size  # the frame without labels is not scored
    report = _report(result)
    assert report["segmenter_pixel_accuracy"] == ground / labels.size
    iou = report["segmenter_pixel_iou"]  # all ground: ground IoU = true ground / all pixels, stairs never found
    assert iou["ground"] == ground / labels.size and iou["stairs"] == 0.0 and iou["person"] is None


def test_recorded_segmenter_reports_no_segmenter_accuracy() -> None:
    result = run_pipeline(_frames()[:2], CFG, RecordedSegmenter())
    assert not result.segmenter_confusion.any()
    assert _report(result)["segmenter_pixel_accuracy"] is None and _report(result)["segmenter_pixel_iou"] is None
