"""Segmentation speed on this CPU with 2 threads: model forward per config at its input size, post-processing of
a frame with 10 instances at 640x480, the lite model's whole frame (resize + model + post-processing), and the
shipped checkpoint's class image at 848x480 as build-map makes it (bilinear and depth-guided labels), its network
with and without the instance branch, and that upsampling alone on a real frame."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from semcli.config import REPO_ROOT
from semcli.geometry import CameraIntrinsics, RigidTransform
from semcli.pipeline.register import depth_in_color
from semcli.segmentation.config import load_model_config
from semcli.segmentation.postprocess import postprocess
from semcli.segmentation.predictor import Predictor
from semcli.segmentation.preprocess import GRAVITY_FEATURES, depth_grid, depth_grid_size, gravity_grid, to_tensor
from semcli.segmentation.semantic_head import dense_class_image
from semcli.segmentation.yolact import Yolact, build_model
from semcli.session.frames import Source

CONFIGS = ["yolact_res2net_lite", "yolact_r50", "yolact_res2net50"]
IMAGE_SIZE = (480, 640)
INSTANCES = 10
D455_COLOR = CameraIntrinsics.from_hfov(848, 480, 90.0)
PITCHED_UP = np.array([0.0, -np.cos(np.radians(20.0)), -np.sin(np.radians(20.0))])
"""Up in the optical frame of a camera pitched 20° down (x right, y down, z ahead)."""


@pytest.fixture(scope="module", autouse=True)
def _two_threads() -> None:
    torch.set_num_threads(2)


def _model(name: str) -> Yolact:
    """An untrained network of config ``name`` laid out as the Predictor holds it (eval mode, channels-last)."""
    torch.manual_seed(0)
    cfg = load_model_config(name)
    return Predictor(build_model(cfg, num_classes=4), cfg, ["ground", "stairs", "person", "door"]).model


def _input(size: int) -> torch.Tensor:
    """A random normalised image [1, 3, size, size], channels-last as ``to_tensor`` makes it."""
    return torch.randn(1, size, size, 3).permute(0, 3, 1, 2)


def _with_instances(preds: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """Class logits of a scene with INSTANCES confident, spread-out detections (an untrained net has none)."""
    conf = torch.zeros_like(preds["conf"])
    conf[..., 0] = 5.0
    picks = torch.linspace(0, conf.shape[1] - 1, INSTANCES).long()
    conf[0, picks, 1 + picks % (conf.shape[2] - 1)] = 10.0
    return {**preds, "conf": conf}


@pytest.mark.parametrize("name", CONFIGS)
def test_model_forward(benchmark, name: str) -> None:
    model = _model(name)
    size = model.cfg.input_size
    with torch.inference_mode():
        benchmark.pedantic(model, args=(_input(size),), rounds=10 if size <= 320 else 3, warmup_rounds=1)


@pytest.mark.parametrize("name", CONFIGS)
def test_postprocess(benchmark, name: str) -> None:
    model = _model(name)
    size = model.cfg.input_size
    with torch.inference_mode():
        preds = _with_instances(model(_input(size)))
        dets = benchmark(postprocess, preds, [IMAGE_SIZE], 0.3)
    assert len(dets[0]) > 0


def test_lite_frame(benchmark) -> None:
    """The real-time target: >= 10 frames per second (<= 100 ms) on 2 cores, post-processing included."""
    model = _model("yolact_res2net_lite")
    rgb = np.random.default_rng(0).integers(0, 255, (*IMAGE_SIZE, 3), dtype=np.uint8)

    def frame() -> int:
        preds = _with_instances(model(to_tensor(rgb, model.cfg.input_size)))
        return len(postprocess(preds, [IMAGE_SIZE], 0.3)[0])

    with torch.inference_mode():
        assert benchmark.pedantic(frame, rounds=20, warmup_rounds=2) > 0


@pytest.mark.parametrize("depth_guide", [0.0, 0.05])
def test_shipped_class_image_848x480(benchmark, depth_guide: float) -> None:
    """build-map's per-frame segmentation with the shipped checkpoint at the D455's 848x480: network (the dense head
    alone: the checkpoint paints no instance mask) and the class image (its logits resized to the frame, plainly or
    guided by depth: a floor receding from 1 to 4 m; a random image's labels have class edges everywhere, so the
    guided figure is an upper bound). The up vector of a camera pitched 20° down is passed as build-map passes the
    pose; a head without gravity inputs ignores it."""
    predictor = Predictor.from_checkpoint(REPO_ROOT / "sample_data" / "segmenter.pt")
    rgb = np.random.default_rng(0).integers(0, 255, (480, 848, 3), dtype=np.uint8)
    depth = np.broadcast_to(np.linspace(4.0, 1.0, 480, dtype=np.float32)[:, None], (480, 848))
    args = (rgb, depth, depth_guide, PITCHED_UP, D455_COLOR)
    image = benchmark.pedantic(predictor.class_image, args=args, rounds=20, warmup_rounds=2)
    assert image.shape == (480, 848)


@pytest.mark.parametrize("instances", [True, False])
def test_shipped_network_with_and_without_instances(benchmark, instances: bool) -> None:
    """The shipped network at its input size with a depth grid: the whole forward and the instance post-processing
    that makes no mask (what its class image ran before the twentieth session), against the dense head alone
    (``instances=False``, what it runs now)."""
    predictor = Predictor.from_checkpoint(REPO_ROOT / "sample_data" / "segmenter.pt")
    size, model = predictor.cfg.input_size, predictor.model
    g = depth_grid_size(size)
    grid = torch.zeros(1, 1 + GRAVITY_FEATURES, g, g)

    def frame() -> dict[str, torch.Tensor]:
        preds = model(_input(size), grid, instances=instances)
        if instances:
            postprocess(preds, [IMAGE_SIZE], 0.3, labels=[])
        return preds

    with torch.inference_mode():
        assert "segm" in benchmark.pedantic(frame, rounds=20, warmup_rounds=2)


@pytest.mark.parametrize("depth_guide", [0.0, 0.05])
def test_dense_labels_of_a_sample_frame(benchmark, depth_guide: float) -> None:
    """The class image's upsampling alone, plain or depth-guided, on the dense head's logits of a real frame: the
    sample session's frame 20 (640x360; stairs, floor, walls and a person's leg, so class edges of every kind)."""
    predictor = Predictor.from_checkpoint(REPO_ROOT / "sample_data" / "segmenter.pt")
    frame = next(f for f in Source(REPO_ROOT / "sample_data" / "session.mcap").frames() if f.index == 20)
    with torch.inference_mode():
        logits = predictor.model(to_tensor(frame.color, predictor.cfg.input_size))["segm"][0]
    shape = frame.color.shape[:2]
    image = benchmark.pedantic(
        dense_class_image, args=(logits, shape, frame.depth, depth_guide), rounds=50, warmup_rounds=2
    )
    assert image.shape == shape


def test_gravity_inputs_of_a_depth_grid(benchmark) -> None:
    """A gravity-aware head's extra input per frame: heights and surface orientation of the lite model's 80x80
    depth grid (preprocess.gravity_grid) of the receding floor above."""
    depth = np.broadcast_to(np.linspace(4.0, 1.0, 480, dtype=np.float32)[:, None], (480, 848))
    grid = depth_grid(depth, 320)
    out = benchmark.pedantic(gravity_grid, args=(grid, PITCHED_UP, D455_COLOR), rounds=50)
    assert out.shape == (GRAVITY_FEATURES, 80, 80)


def test_depth_registered_to_color_848x480(benchmark) -> None:
    """A raw 848x480 depth frame registered to a 1280x720 color image with the D455's 59 mm offset, as build-map does
    for sessions recorded without aligned depth before the depth-aware head reads it (a floor receding 1-4 m)."""
    kd = CameraIntrinsics.from_hfov(848, 480, 87.0)
    kc = CameraIntrinsics.from_hfov(1280, 720, 90.0)
    depth = np.ascontiguousarray(np.broadcast_to(np.linspace(4.0, 1.0, 480, dtype=np.float32)[:, None], (480, 848)))
    ext = RigidTransform(np.eye(3), np.array([-0.059, 0.0, 0.0]))
    out = benchmark.pedantic(depth_in_color, args=(depth, kd, ext, kc), rounds=50, warmup_rounds=2)
    assert out.shape == (720, 1280)
