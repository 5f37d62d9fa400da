"""Inference from a checkpoint: RGB image -> instances and the per-pixel class image used by build-map."""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path

import numpy as np
import torch

from semcli.errors import InputError, first_line
from semcli.geometry import CameraIntrinsics
from semcli.segmentation.checkpoint import load_checkpoint
from semcli.segmentation.config import ModelConfig, model_config_from_dict
from semcli.segmentation.postprocess import Detections, postprocess
from semcli.segmentation.preprocess import depth_tensor, to_tensor
from semcli.segmentation.semantic_head import dense_class_image
from semcli.segmentation.yolact import Yolact, build_model


def class_image_from_detections(
    dets: Detections, shape: tuple[int, int], base: np.ndarray | None = None, labels: Iterable[int] | None = None
) -> np.ndarray:
    """(H, W) uint8: class index + 1 under each instance mask, over ``base`` (else 0); the higher score wins where
    masks overlap (instances are painted in increasing score order); ``labels``: only instances of these classes."""
    out = np.zeros(shape, dtype=np.uint8) if base is None else base.copy()
    wanted = None if labels is None else set(labels)
    for i in np.argsort(dets.scores, kind="stable"):
        if wanted is None or int(dets.labels[i]) in wanted:
            out[dets.masks[i]] = dets.labels[i] + 1
    return out


def class_image(
    preds: dict[str, torch.Tensor],
    dets: Detections,
    shape: tuple[int, int],
    cfg: ModelConfig,
    classes: list[str],
    depth: np.ndarray | None = None,
    depth_guide: float = 0.0,
) -> np.ndarray:
    """The class image build-map uses, of the batch's first image: the instance masks alone, or with a dense
    semantic head its labels (upsampled guided by an aligned ``depth`` when ``depth_guide`` > 0) with the masks of
    ``cfg.semantic_head.instance_classes`` painted over them."""
    if not cfg.semantic_head.convs or "segm" not in preds:
        return class_image_from_detections(dets, shape)
    base = dense_class_image(preds["segm"][0], shape, depth, depth_guide)
    return class_image_from_detections(dets, shape, base, painted_labels(cfg, classes))


def painted_labels(cfg: ModelConfig, classes: list[str]) -> list[int] | None:
    """The class indices whose instance masks ``class_image`` paints: all (None) without a dense semantic head,
    else those of ``cfg.semantic_head.instance_classes``."""
    if not cfg.semantic_head.convs:
        return None
    return [i for i, name in enumerate(classes) if name in cfg.semantic_head.instance_classes]


class Predictor:
    """A model in eval mode with its class names; ``predict`` and ``class_image`` take (H, W, 3) uint8 RGB. The
    weights are kept channels-last, as ``to_tensor``'s input already is: oneDNN's convolutions then skip a layout
    conversion per layer (the lite network ~20% faster on CPU, same outputs to 1e-5). The model given is moved and
    set to eval mode in place."""

    def __init__(
        self, model: Yolact, cfg: ModelConfig, classes: list[str], device: str = "cpu", score_threshold: float = 0.3
    ) -> None:
        self.model = model.eval().to(device, memory_format=torch.channels_last)
        self.cfg, self.classes = cfg, list(classes)
        self.device, self.score_threshold = device, score_threshold

    @classmethod
    def from_checkpoint(cls, path: str | Path, device: str = "cpu", score_threshold: float = 0.3) -> Predictor:
        """Load ``{"model", "model_config", "classes", ...}``; a missing, corrupt or mismatching file -> InputError."""
        path = Path(path)
        ckpt = load_checkpoint(path)
        cfg = model_config_from_dict(ckpt["model_config"], f"in checkpoint {path}")
        classes = ckpt["classes"]
        if not isinstance(classes, list) or not classes or not all(isinstance(c, str) for c in classes):
            raise InputError(f"checkpoint {path}: 'classes' must be a non-empty list of names")
        model = build_model(cfg, len(classes))
        try:
            model.load_state_dict(ckpt["model"])
        except (RuntimeError, TypeError, AttributeError) as exc:
            raise InputError(f"checkpoint {path}: weights do not match its model_config ({first_line(exc)})") from exc
        return cls(model, cfg, classes, device, score_threshold)

    def _forward(
        self,
        rgb: np.ndarray,
        depth: np.ndarray | None = None,
        up: np.ndarray | None = None,
        camera: CameraIntrinsics | None = None,
        instances: bool = True,
    ) -> dict[str, torch.Tensor]:
        """The network's outputs for one image (Yolact.forward; ``instances`` False: the dense head's alone)."""
        if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
            raise InputError(f"predictor: expected an (H, W, 3) uint8 RGB image, got {rgb.shape} {rgb.dtype}")
        grid = None
        head = self.cfg.semantic_head
        if head.depth_inputs and depth is not None and depth.shape == rgb.shape[:2]:
            grid = depth_tensor(depth, self.cfg.input_size, head.gravity_inputs, up, camera).to(self.device)
        with torch.inference_mode():
            return self.model(to_tensor(rgb, self.cfg.input_size).to(self.device), grid, instances=instances)

    def _infer(
        self,
        rgb: np.ndarray,
        labels: list[int] | None = None,
        depth: np.ndarray | None = None,
        up: np.ndarray | None = None,
        camera: CameraIntrinsics | None = None,
    ) -> tuple[dict[str, torch.Tensor], Detections]:
        """Outputs and detections (of the ``labels`` classes only, None: all); with a dense head and no class wanted
        (``labels`` empty) the network's instance branch is not run and there are none."""
        if labels == [] and self.model.dense_semantic:
            return self._forward(rgb, depth, up, camera, instances=False), Detections.none(rgb.shape[:2])
        preds = self._forward(rgb, depth, up, camera)
        with torch.inference_mode():
            dets = postprocess(preds, [rgb.shape[:2]], score_threshold=self.score_threshold, labels=labels)[0]
        return preds, dets

    def predict(self, rgb: np.ndarray) -> Detections:
        """Instances above the score threshold, boxes and masks at the image's size."""
        return self._infer(rgb)[1]

    def class_image(
        self,
        rgb: np.ndarray,
        depth: np.ndarray | None = None,
        depth_guide: float = 0.0,
        up: np.ndarray | None = None,
        camera: CameraIntrinsics | None = None,
    ) -> np.ndarray:
        """(H, W) uint8 per-pixel class: index in ``classes`` + 1, 0 background (see ``class_image``; ``depth``: (H, W)
        metres aligned to ``rgb``, the guide and, for a depth-aware head, its input; ``up`` in the frame of ``rgb``'s
        ``camera``, a gravity-aware head's other input); masks are made only for the classes it paints, and where it
        paints none (a dense head's labels alone, the shipped model) the network's instance branch is not run."""
        preds, dets = self._infer(rgb, painted_labels(self.cfg, self.classes), depth, up, camera)
        with torch.inference_mode():
            return class_image(preds, dets, rgb.shape[:2], self.cfg, self.classes, depth, depth_guide)
