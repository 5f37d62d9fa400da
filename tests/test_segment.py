"""Segment stage: recorded labels, the model wrapper's class mapping, and bad segmenter choices."""

from __future__ import annotations

import sys
import types
from pathlib import Path

import numpy as np
import pytest

from semcli.classes import SemanticClass
from semcli.errors import InputError
from semcli.frame import Frame, FrameGroundTruth
from semcli.geometry import CameraIntrinsics, RigidTransform
from semcli.pipeline.segment import ModelSegmenter, RecordedSegmenter, make_segmenter

K = CameraIntrinsics(width=3, height=2, fx=1.0, fy=1.0, cx=1.0, cy=0.5)


def _frame(labels: np.ndarray | None) -> Frame:
    gt = None if labels is None else FrameGroundTruth(labels, np.zeros(labels.shape, np.uint16))
    color = np.zeros((2, 3, 3), np.uint8)
    return Frame(4, 0, np.ones((2, 3), np.float32), K, color, K, RigidTransform.identity(), True, ground_truth=gt)


def test_recorded_segmenter_returns_the_recorded_labels() -> None:
    labels = np.array([[1, 2, 3], [0, 4, 1]], np.uint8)
    seg = make_segmenter("recorded", None, 0.3, session="stairs.mcap")
    np.testing.assert_array_equal(seg(_frame(labels)), labels)


def test_recorded_segmenter_without_labels_names_the_session() -> None:
    with pytest.raises(InputError, match=r"realsense\.bag: frame 4 has no recorded labels; use --segmenter model"):
        RecordedSegmenter("realsense.bag")(_frame(None))


def test_bad_segmenter_choices(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="--model CKPT"):
        make_segmenter("model", None, 0.3)
    with pytest.raises(InputError, match="unknown segmenter 'yolo'"):
        make_segmenter("yolo", None, 0.3)
    with pytest.raises(InputError, match=r"missing\.pt: model checkpoint not found"):
        make_segmenter("model", tmp_path / "missing.pt", 0.3)


def test_model_segmenter_maps_checkpoint_classes_by_name(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    calls = {}

    class FakePredictor:
        classes = ("person", "ground", "chair")  # a checkpoint with its own class order
        cfg = types.SimpleNamespace(semantic_head=types.SimpleNamespace(depth_inputs=False))

        @classmethod
        def from_checkpoint(cls, path: Path, score_threshold: float = 0.3) -> FakePredictor:
            calls["args"] = (path, score_threshold)
            return cls()

        def class_image(
            self,
            rgb: np.ndarray,
            depth: np.ndarray | None,
            depth_guide: float,
            up: np.ndarray | None,
            camera: CameraIntrinsics,
        ) -> np.ndarray:
            calls["guide"] = (depth, depth_guide)
            calls["gravity"] = (up, camera)
            return np.array([[0, 1, 2], [3, 1, 0]], np.uint8)

    module = types.ModuleType("semcli.segmentation.predictor")
    module.Predictor = FakePredictor  # type: ignore[attr-defined]
    monkeypatch.setitem(sys.modules, "semcli.segmentation.predictor", module)
    ckpt = tmp_path / "model.pt"
    ckpt.write_bytes(b"x")
    seg = make_segmenter("model", ckpt, 0.45, depth_guide=0.07)
    assert isinstance(seg, ModelSegmenter) and calls["args"] == (ckpt, 0.45)
    p, g, b = SemanticClass.PERSON, SemanticClass.GROUND, SemanticClass.BACKGROUND
    frame = _frame(None)
    assert seg(frame).tolist() == [[b, p, g], [b, p, b]]  # unknown "chair" -> background
    assert calls["guide"][0] is frame.depth and calls["guide"][1] == 0.07  # aligned depth guides the labels
    frame.aligned = False  # raw depth from a camera one unit to the color camera's right: registered, one column on
    frame.depth_to_color = RigidTransform(np.eye(3), np.array([1.0, 0.0, 0.0]))
    seg(frame)
    np.testing.assert_array_equal(calls["guide"][0], [[0.0, 1.0, 1.0], [0.0, 1.0, 1.0]])
    plain = make_segmenter("model", ckpt, 0.45, depth_guide=0.0)  # neither a guide nor a depth-aware head
    plain(frame)
    assert calls["guide"][0] is None
    FakePredictor.cfg = types.SimpleNamespace(semantic_head=types.SimpleNamespace(depth_inputs=True))
    make_segmenter("model", ckpt, 0.45, depth_guide=0.0)(frame)  # a depth-aware head reads it without the guide
    np.testing.assert_array_equal(calls["guide"][0], [[0.0, 1.0, 1.0], [0.0, 1.0, 1.0]])
    assert calls["gravity"][0] is None  # no pose: no up vector
    pitched = RigidTransform(np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]]), np.zeros(3))
    plain(frame, pitched)  # the optical axis along the map's +y, the image's y axis down: up is -y in the camera
    np.testing.assert_array_equal(calls["gravity"][0], [0.0, -1.0, 0.0])
    assert calls["gravity"][1] is frame.color_intrinsics
