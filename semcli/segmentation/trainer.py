"""The YOLACT training loop: seeded, resumable (model, optimizer, scheduler, epoch, RNG), per-epoch validation,
results.csv and curves, atomic last.pt / best.pt; CPU by default, CUDA with AMP, DDP when started by torchrun."""

from __future__ import annotations

import csv
import io
import math
import os
import platform
import random
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import torch
import torch.distributed as dist
from pydantic import BaseModel, ConfigDict, Field, ValidationError
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn
from rich.table import Table
from torch.nn.parallel import DistributedDataParallel
from torch.utils.data import DataLoader

from semcli.atomic import atomic_path, write_json
from semcli.errors import InputError, SemcliError
from semcli.machine import vector_units
from semcli.segmentation.check import check_split, class_pixel_shares, report_table
from semcli.segmentation.checkpoint import capture_rng, load_checkpoint, restore_rng, save_checkpoint
from semcli.segmentation.config import ModelConfig, SemanticHeadConfig, load_model_config, model_config_from_dict
from semcli.segmentation.data import (
    CocoSegmentation,
    JoinedSplits,
    available_splits,
    category_names,
    collate,
    load_coco,
    split_files,
)
from semcli.segmentation.evaluation import evaluate, semantic_summary
from semcli.segmentation.layout import PINHOLE_FIELD, UP_FIELD, depth_folder
from semcli.segmentation.loss import YolactLoss, balanced_class_weights
from semcli.segmentation.semantic_head import with_zero_input_channels
from semcli.segmentation.split import check_joined_leakage, check_leakage, manifest_of
from semcli.segmentation.yolact import Yolact, build_model

LOSS_ABBREV = {"class": "cls", "semantic": "sem"}
"""Short column names of loss terms in the console tables."""
PROBLEMS_SHOWN = 10
"""How many data-set problems the check lists one by one (all are counted)."""
TRAINED_PARTS = {"semantic": ("semantic",), "dense": ("semantic", "backbone", "fpn.lateral", "fpn.smooth")}
"""The modules a semantic-only run (--trainable semantic / dense) trains; the rest keeps --from's weights and
BatchNorm statistics. The dense head reads P3-P5, so the FPN's P6/P7 convs get no gradient and stay too."""


class TrainConfig(BaseModel):
    """Everything a training run depends on (saved as config.json and in checkpoints; unknown keys fail)."""

    model_config = ConfigDict(extra="forbid", protected_namespaces=())

    data: Path
    out: Path
    extra_data: list[Path] = []
    """Further data sets whose train splits join --data's (another domain); validation, the class list and the
    split manifest's main set stay --data's."""
    model_name: str = "yolact_res2net_lite"
    """Model config name (configs/model/) or YAML path; ignored when starting from a checkpoint."""
    classes: list[str] | None = None
    """Class list; default: the train split's category names in id order."""
    init_from: Path | None = None
    """Start from this checkpoint's weights (class-specific head rows remapped when the class list differs)."""
    input_size: int | None = Field(None, ge=64)
    semantic_convs: int | None = Field(None, ge=0)
    """The model's semantic head: 0 YOLACT's auxiliary conv, n > 0 a dense head of n convs; a count other than the
    checkpoint's replaces its head with a fresh one."""
    semantic_channels: int | None = Field(None, ge=8)
    """Channels of the dense head's convs; other than the checkpoint's, a fresh head. None: the checkpoint's or
    model config's (SemanticHeadConfig.channels)."""
    paint_classes: list[str] | None = None
    """The classes whose instance masks the class image paints over the dense head's labels (the model config's
    ``semantic_head.instance_classes``; [] none). None: the checkpoint's or model config's."""
    depth_inputs: bool | None = None
    """The dense head also reads each image's depth (semantic_head.depth_features; training without augmentation);
    other than the checkpoint's, a fresh head. None: the checkpoint's or model config's."""
    gravity_inputs: bool | None = None
    """With depth inputs, the head also reads which way is up (each image record's up vector and pinhole,
    preprocess.gravity_grid); added to a depth-aware checkpoint's head, that head reading them through zero weights,
    else other than the checkpoint's a fresh head. None: the checkpoint's or model config's."""
    semantic_context: bool | None = None
    """The dense head also reads a context branch on P5 (SemanticHeadConfig.context); added to a checkpoint's head,
    that head reading it through zero weights. None: the checkpoint's or model config's."""
    trainable: Literal["all", "semantic", "dense"] = "all"
    """semantic: train only the semantic head on a trained model (--from), the rest frozen; dense: the class image's
    whole path (backbone, FPN and semantic head) by the semantic loss alone, the prediction head and protonet kept as
    loaded (their masks change with the features they read). Both (TRAINED_PARTS): best.pt by validation pixel
    accuracy of the class image (mean IoU with class_balance)."""
    epochs: int = Field(12, ge=1)
    batch_size: int = Field(8, ge=1)
    optimizer: Literal["sgd", "adamw"] = "sgd"
    lr: float = Field(1e-3, gt=0)
    momentum: float = 0.9
    weight_decay: float = 5e-4
    warmup_iters: int = Field(100, ge=0)
    schedule: Literal["cosine", "step", "constant"] = "cosine"
    lr_steps: list[int] = []
    """Epochs at whose start the step schedule multiplies the learning rate by 0.1."""
    grad_clip: float | None = 10.0
    patience: int | None = Field(None, ge=1)
    """Early stopping: stop after this many epochs without a better validation score."""
    seed: int = 0
    device: str = "cpu"
    amp: bool = True
    """Mixed precision (CUDA only)."""
    threads: int | None = Field(None, ge=1)
    workers: int = Field(0, ge=0)
    train_split: str = "train"
    val_split: str | None = "val"
    repeat: int = Field(1, ge=1)
    """Passes over the train split per epoch (tiny data sets: fewer, longer epochs)."""
    class_balance: float = Field(0.0, ge=0, le=1)
    """Weight the dense head's cross-entropy by pixel share^-class_balance of each class in the train split(s)
    (loss.balanced_class_weights; 0.5: inverse square root); with --trainable semantic or dense, best.pt is chosen by
    the validation mean IoU, since pixel accuracy rewards the majority classes the weights trade away."""
    augment: bool = True
    """SSD-style augmentation of training images (off: only the resize, e.g. to overfit on purpose)."""
    mirror: bool = False
    """Without augment: half the training images flipped left-right, their depth input too (CocoSegmentation)."""
    max_iters: int | None = Field(None, ge=1)
    """Cap on iterations per epoch (quick runs)."""
    check_data: bool = True


@dataclass
class DistInfo:
    """This process's place in a torchrun job (world size 1 without one)."""

    rank: int = 0
    world: int = 1

    @property
    def main(self) -> bool:
        return self.rank == 0


def init_distributed(device: str) -> DistInfo:
    """Join the process group that torchrun describes in the environment (gloo on CPU, NCCL on CUDA)."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return DistInfo()
    if not dist.is_initialized():
        dist.init_process_group(backend="nccl" if device.startswith("cuda") else "gloo")
    return DistInfo(dist.get_rank(), dist.get_world_size())


def leave_distributed() -> None:
    """Leave the process group, when one was joined: its threads stop now rather than at interpreter exit, where a
    rank under load was seen to abort ('terminate called without an active exception', exit -6)."""
    if dist.is_initialized():
        dist.destroy_process_group()


def seed_everything(seed: int) -> None:
    """Seed python, numpy and torch."""
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


def environment(device: str, world: int) -> dict[str, Any]:
    """Versions and hardware of this run (saved as environment.json)."""
    env = {
        "python": sys.version.split()[0],
        "torch": torch.__version__,
        "numpy": np.__version__,
        "platform": platform.platform(),
        **vector_units(),
        "cpu_count": os.cpu_count(),
        "torch_threads": torch.get_num_threads(),
        "device": device,
        "world_size": world,
        "command": sys.argv,
    }
    if device.startswith("cuda"):
        env["cuda_device"] = torch.cuda.get_device_name(device)
    return env


def lr_factor(config: TrainConfig, iters_per_epoch: int):
    """The learning-rate multiplier as a function of the global iteration: linear warm-up, then the schedule."""

    def factor(it: int) -> float:
        warm = min(1.0, (it + 1) / config.warmup_iters) if config.warmup_iters else 1.0
        epoch = it / iters_per_epoch
        if config.schedule == "cosine":
            return warm * 0.5 * (1.0 + math.cos(math.pi * min(epoch / config.epochs, 1.0)))
        if config.schedule == "step":
            return warm * 0.1 ** sum(epoch >= s for s in config.lr_steps)
        return warm

    return factor


def epoch_order(n: int, seed: int, epoch: int, dist_info: DistInfo) -> list[int]:
    """This rank's sample order for an epoch: a seeded permutation, dealt round-robin, padded to equal length."""
    order = np.random.default_rng([seed, epoch, 7]).permutation(n).tolist()
    per_rank = math.ceil(n / dist_info.world)
    order = (order * math.ceil(per_rank * dist_info.world / n))[: per_rank * dist_info.world]
    return order[dist_info.rank :: dist_info.world]


def plot_curves(history: list[dict[str, Any]], iter_losses: list[float], out: Path) -> None:
    """loss.png (per-iteration total and per-epoch loss terms) and map.png (validation mAP / AP50 and the class
    image's pixel accuracy and mean IoU per epoch)."""
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4))
    ax1.plot(np.arange(1, len(iter_losses) + 1), iter_losses, lw=0.6, alpha=0.6, label="total (per iteration)")
    ax1.set(xlabel="iteration", ylabel="loss", title="training loss", yscale="log")
    ax1.legend(fontsize=8)
    epochs = [h["epoch"] for h in history]
    for term in history[0]["losses"] if history else []:
        ax2.plot(epochs, [h["losses"][term] for h in history], marker="o", label=term)
    ax2.set(xlabel="epoch", ylabel="mean loss", title="loss terms per epoch", yscale="log")
    ax2.legend(fontsize=8)
    fig.tight_layout()
    with atomic_path(out / "loss.png") as tmp:
        fig.savefig(tmp, format="png", dpi=100)
    plt.close(fig)
    fig, ax = plt.subplots(figsize=(6, 4))
    for key, label in (
        ("mask_map", "mask mAP"),
        ("mask_ap50", "mask AP50"),
        ("box_map", "box mAP"),
        ("pixel_accuracy", "class-image pixel accuracy"),
        ("mean_iou", "class-image mean IoU"),
        ("region_map", "class-region mask mAP"),
    ):
        points = [(h["epoch"], h["val"][key]) for h in history if key in h.get("val", {})]
        if points:
            ax.plot(*zip(*points, strict=True), marker="o", label=label)
    ax.set(xlabel="epoch", ylabel="AP, accuracy", title="validation", ylim=(0, 1))
    ax.grid(alpha=0.3)
    if ax.get_legend_handles_labels()[0]:  # no validation yet (e.g. training without a val split): no legend
        ax.legend(fontsize=8)
    fig.tight_layout()
    with atomic_path(out / "map.png") as tmp:
        fig.savefig(tmp, format="png", dpi=100)
    plt.close(fig)


def write_results_csv(history: list[dict[str, Any]], path: Path) -> None:
    """results.csv: one row per epoch (lr, iterations, wall seconds, training CPU seconds of this process, mean loss
    terms, validation metrics)."""
    if not history:
        return
    loss_keys = list(history[0]["losses"])
    val_keys = sorted({k for h in history for k in h.get("val", {})})
    buf = io.StringIO()
    writer = csv.writer(buf)
    head = ["epoch", "lr", "iters", "seconds", "train_cpu_seconds"]
    writer.writerow([*head, *(f"loss_{k}" for k in loss_keys), *val_keys])
    for h in history:
        val = h.get("val", {})
        writer.writerow(
            [h["epoch"], f"{h['lr']:.6g}", h["iters"], f"{h['seconds']:.1f}", f"{h.get('train_cpu_seconds', 0):.1f}"]
            + [f"{h['losses'][k]:.6f}" for k in loss_keys]
            + [f"{val[k]:.6f}" if k in val else "" for k in val_keys]
        )
    with atomic_path(path) as tmp:
        tmp.write_text(buf.getvalue())


def resolve_classes(config: TrainConfig) -> list[str]:
    """The run's class list: --classes, else the train split's categories in id order."""
    if config.classes:
        return list(config.classes)
    return category_names(load_coco(split_files(config.data, config.train_split).annotations))


def with_semantic_head(
    cfg: ModelConfig,
    convs: int | None,
    depth_inputs: bool | None = None,
    channels: int | None = None,
    gravity_inputs: bool | None = None,
    context: bool | None = None,
) -> ModelConfig:
    """The model config with its semantic head's conv count, depth and gravity inputs, channels and context branch
    replaced (None: unchanged); InputError naming the options when the result is not a valid head (depth inputs,
    channels or the context branch without a dense head: YOLACT's auxiliary conv has no width to set; gravity inputs
    without depth inputs)."""
    given = (
        ("convs", convs),
        ("depth_inputs", depth_inputs),
        ("channels", channels),
        ("gravity_inputs", gravity_inputs),
        ("context", context),
    )
    update = {k: v for k, v in given if v is not None}
    if depth_inputs is False and gravity_inputs is None:  # the gravity channels ride on the depth input
        update["gravity_inputs"] = False
    if convs == 0 and context is None:  # YOLACT's auxiliary conv has no context branch
        update["context"] = False
    if all(getattr(cfg.semantic_head, k) == v for k, v in update.items()):
        return cfg
    try:
        head = SemanticHeadConfig.model_validate({**cfg.semantic_head.model_dump(), **update})
    except ValidationError as exc:
        error = exc.errors()[0]
        option = _HEAD_OPTIONS.get(str(error["loc"][0]) if error["loc"] else "", "--semantic-convs / --depth-inputs")
        raise InputError(f"{option}: {error['msg']}") from exc
    if channels is not None and not head.convs:
        raise InputError("--semantic-channels sets the width of a dense semantic head: give --semantic-convs N (N > 0)")
    return cfg.model_copy(update={"semantic_head": head})


_HEAD_OPTIONS = {
    "convs": "--semantic-convs",
    "channels": "--semantic-channels",
    "depth_inputs": "--depth-inputs",
    "gravity_inputs": "--gravity-inputs",
    "context": "--semantic-context",
}
"""The train command's option behind each SemanticHeadConfig field (with_semantic_head's messages)."""


def with_painted_classes(cfg: ModelConfig, names: list[str], classes: list[str]) -> ModelConfig:
    """The model config whose class image paints the instance masks of ``names`` over the dense head's labels
    (``semantic_head.instance_classes``; no weight depends on it); InputError for a name not in ``classes``."""
    unknown = [n for n in names if n not in classes]
    if unknown:
        raise InputError(f"--paint-classes: {unknown[0]!r} is not one of the run's classes ({', '.join(classes)})")
    head = cfg.semantic_head.model_copy(update={"instance_classes": tuple(names)})
    return cfg.model_copy(update={"semantic_head": head})


def require_depth(data: CocoSegmentation) -> None:
    """InputError naming the split's images when the set has no depth beside them for a depth-aware head."""
    if not data.has_depth:
        raise InputError(
            f"{data.files.images}: no depth beside the images ({depth_folder(data.files.images)}), which the "
            "depth-aware head reads: render the set again with `semcli synth --dataset`, or --no-depth-inputs"
        )


def require_gravity(data: CocoSegmentation) -> None:
    """InputError naming the split's annotations when an image record lacks the up vector or pinhole that a
    gravity-aware head reads."""
    if not data.has_gravity:
        raise InputError(
            f"{data.files.annotations}: image records without '{UP_FIELD}' and '{PINHOLE_FIELD}', which the "
            "gravity-aware head reads: render the set again with `semcli synth --dataset`, or --no-gravity-inputs"
        )


def model_from_checkpoint(
    path: Path,
    classes: list[str],
    semantic_convs: int | None = None,
    *,
    frozen: bool = False,
    depth_inputs: bool | None = None,
    semantic_channels: int | None = None,
    gravity_inputs: bool | None = None,
    context: bool | None = None,
) -> tuple[Yolact, ModelConfig]:
    """A model with a checkpoint's weights, its class-specific rows remapped onto classes (finetuning); with a
    ``semantic_convs``, ``depth_inputs`` or ``semantic_channels`` other than the checkpoint's, a fresh semantic head
    of that shape and every other weight from the checkpoint (InputError when the checkpoint lacks any of them);
    with only ``gravity_inputs`` (to a depth-aware head) or ``context`` added, that head reading the new inputs
    through zero weights (semantic_head.with_zero_input_channels).
    ``frozen`` (the instance branch stays as loaded): remapped rows would stay random, so the classes must be the
    checkpoint's (else InputError)."""
    state = load_checkpoint(path)
    if frozen and list(state["classes"]) != classes:
        raise InputError(
            f"--trainable semantic/dense keeps the instance branch of --from {path}: its classes must be the run's "
            f"({', '.join(classes)})"
        )
    saved = model_config_from_dict(state["model_config"], str(path))
    cfg = with_semantic_head(saved, semantic_convs, depth_inputs, semantic_channels, gravity_inputs, context)
    model = build_model(cfg, len(state["classes"]))
    head, added = saved.semantic_head, {k: True for k in ("gravity_inputs", "context") if getattr(cfg.semantic_head, k)}
    if cfg is saved:
        model.load_state_dict(state["model"])
    else:
        kept_head = cfg.semantic_head == head.model_copy(update=added)  # the same head, reading new inputs too
        if kept_head:
            weights = with_zero_input_channels(state["model"], model.state_dict())
            fresh: tuple[str, ...] = () if head.context else ("semantic.context.",)  # only a new branch is fresh
        else:
            weights = {k: v for k, v in state["model"].items() if not k.startswith("semantic.")}
            fresh = ("semantic.",)
        missing, unexpected = model.load_state_dict(weights, strict=False)
        lacking = [k for k in missing if not k.startswith(fresh)] + list(unexpected)
        if lacking:
            raise InputError(f"{path}: weights do not match its model_config ({', '.join(lacking[:3])})")
    if list(state["classes"]) != classes:
        model.remap_classes(list(state["classes"]), classes)
    return model, cfg


class Trainer:
    """One training run: build (or resume) the state from a TrainConfig, then fit() epoch by epoch."""

    def __init__(self, config: TrainConfig, *, resume: bool = False, console: Console | None = None) -> None:
        if config.mirror and config.augment:
            raise InputError("--mirror is the flip of a --no-augment run (the SSD augmentation already mirrors)")
        if config.device.startswith("cuda") and not torch.cuda.is_available():
            raise InputError(f"--device {config.device}: CUDA is not available on this machine")
        self.dist = init_distributed(config.device)
        self.console = console or Console(quiet=not self.dist.main)
        if config.threads:
            torch.set_num_threads(config.threads)
        state = load_checkpoint(config.out / "last.pt", for_resume=True) if resume else None
        if state is not None:  # the saved settings win; an explicit epochs may extend the run, and the folders
            saved = state["train_config"]  # given now win (a run moved or cloned elsewhere goes on where it is)
            epochs = config.epochs if "epochs" in config.model_fields_set else saved["epochs"]
            given = {"epochs": epochs, "data": config.data, "out": config.out}
            if "extra_data" in config.model_fields_set:
                given["extra_data"] = config.extra_data
            config = TrainConfig.model_validate({**saved, **given})
        if self.dist.world > 1 and config.device == "cuda":
            config = config.model_copy(update={"device": f"cuda:{os.environ.get('LOCAL_RANK', '0')}"})
        self.config = config
        self.device = torch.device(config.device)
        self.classes = list(state["classes"]) if state else resolve_classes(config)
        seed_everything(config.seed)
        if state is not None:
            self.model_cfg = model_config_from_dict(state["model_config"], str(config.out / "last.pt"))
            model = build_model(self.model_cfg, len(self.classes))
        elif config.init_from is not None:
            model, self.model_cfg = model_from_checkpoint(
                config.init_from,
                self.classes,
                config.semantic_convs,
                frozen=config.trainable != "all",
                depth_inputs=config.depth_inputs,
                semantic_channels=config.semantic_channels,
                gravity_inputs=config.gravity_inputs,
                context=config.semantic_context,
            )
        else:
            self.model_cfg = with_semantic_head(
                load_model_config(config.model_name),
                config.semantic_convs,
                config.depth_inputs,
                config.semantic_channels,
                config.gravity_inputs,
                config.semantic_context,
            )
            model = build_model(self.model_cfg, len(self.classes))
        if config.trainable != "all":
            mode = config.trainable
            if state is None and config.init_from is None:
                raise InputError(f"--trainable {mode} trains the semantic path of a trained model: give --from CKPT")
            if not model.dense_semantic:
                raise InputError(f"--trainable {mode} needs a dense semantic head (--semantic-convs N, N > 0)")
            trained = tuple(f"{part}." for part in TRAINED_PARTS[mode])
            for name, param in model.named_parameters():
                param.requires_grad_(name.startswith(trained))
        if state is None and config.paint_classes is not None:
            self.model_cfg = with_painted_classes(self.model_cfg, config.paint_classes, self.classes)
            model.cfg = self.model_cfg
        if config.input_size and config.input_size != self.model_cfg.input_size:
            self.model_cfg = self.model_cfg.model_copy(update={"input_size": config.input_size})
            model.cfg = self.model_cfg
        self.model = model.to(self.device)
        size, depth = self.model_cfg.input_size, self.model_cfg.semantic_head.depth_inputs
        gravity = self.model_cfg.semantic_head.gravity_inputs
        if depth and config.augment:
            raise InputError(
                "the model's semantic head reads depth (--depth-inputs, or a depth-aware --from), which augmentation "
                "does not move yet: add --no-augment, or --no-depth-inputs for a fresh RGB-only head"
            )
        sets = [
            CocoSegmentation(
                root,
                config.train_split,
                self.classes,
                size,
                train=config.augment,
                mirror=config.mirror,
                seed=config.seed,
                depth=depth,
                depth_noise=depth,
                gravity=gravity,
            )
            for root in (config.data, *config.extra_data)
        ]
        for s in sets:
            if len(s) == 0:
                raise InputError(f"{s.files.annotations}: the train split has no images")
            if depth:
                require_depth(s)
            if gravity:
                require_gravity(s)
        self.train_set: CocoSegmentation | JoinedSplits = sets[0] if len(sets) == 1 else JoinedSplits(sets)
        self.val_set = self._val_set(size)
        self.iters_per_epoch = math.ceil(
            math.ceil(len(self.train_set) * config.repeat / self.dist.world) / config.batch_size
        )
        if config.max_iters:
            self.iters_per_epoch = min(self.iters_per_epoch, config.max_iters)
        self.class_weights = self._class_weights() if config.class_balance else None
        self.criterion = YolactLoss(
            self.model_cfg, semantic_only=config.trainable != "all", class_weights=self.class_weights
        ).to(self.device)
        self.optimizer = self._optimizer()
        self.scheduler = torch.optim.lr_scheduler.LambdaLR(self.optimizer, lr_factor(config, self.iters_per_epoch))
        self.amp = config.amp and self.device.type == "cuda"
        self.scaler = torch.amp.GradScaler("cuda", enabled=self.amp)
        self.epoch = 0
        self.best_metric = -math.inf
        self.bad_epochs = 0
        self.history: list[dict[str, Any]] = []
        self.iter_losses: list[float] = []
        if state is not None:
            self._restore(state)
        self.ddp = DistributedDataParallel(self.model) if self.dist.world > 1 else None

    def _class_weights(self) -> list[float]:
        """The dense head's class weights from the pixel shares of every train split the run joins."""
        if not self.model.dense_semantic:
            raise InputError("--class-balance weights a dense semantic head (--semantic-convs N, N > 0)")
        c = self.config
        covered, images = np.zeros(len(self.classes) + 1), 0
        for root in (c.data, *c.extra_data):
            shares, n = class_pixel_shares(root, c.train_split, self.classes)
            covered, images = covered + shares * n, images + n
        return balanced_class_weights(covered / max(images, 1), c.class_balance)

    def _val_set(self, size: int) -> CocoSegmentation | None:
        split = self.config.val_split
        if split is None or split not in available_splits(self.config.data):
            return None
        depth, gravity = self.model_cfg.semantic_head.depth_inputs, self.model_cfg.semantic_head.gravity_inputs
        val_set = CocoSegmentation(self.config.data, split, self.classes, size, depth=depth, gravity=gravity)
        if depth:
            require_depth(val_set)
        if gravity:
            require_gravity(val_set)
        val_set.ground_truth()  # a split that cannot be scored fails now, not after the first epoch
        return val_set

    def _optimizer(self) -> torch.optim.Optimizer:
        c = self.config
        params = [p for p in self.model.parameters() if p.requires_grad]
        if c.optimizer == "adamw":
            return torch.optim.AdamW(params, lr=c.lr, weight_decay=c.weight_decay)
        return torch.optim.SGD(params, lr=c.lr, momentum=c.momentum, weight_decay=c.weight_decay)

    def _restore(self, state: dict[str, Any]) -> None:
        self.model.load_state_dict(state["model"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.scheduler.load_state_dict(state["scheduler"])
        if state.get("scaler"):
            self.scaler.load_state_dict(state["scaler"])
        self.epoch = int(state["epoch"])
        self.best_metric = float(state.get("best_metric", -math.inf))
        self.bad_epochs = int(state.get("bad_epochs", 0))
        self.history = list(state.get("history", []))
        self.iter_losses = list(state.get("iter_losses", []))
        restore_rng(state["rng"])

    def state(self) -> dict[str, Any]:
        """The full training state (the checkpoint payload)."""
        return {
            "model": self.model.state_dict(),
            "model_config": self.model_cfg.model_dump(mode="json"),
            "classes": self.classes,
            "optimizer": self.optimizer.state_dict(),
            "scheduler": self.scheduler.state_dict(),
            "scaler": self.scaler.state_dict() if self.amp else None,
            "epoch": self.epoch,
            "rng": capture_rng(),
            "train_config": self.config.model_dump(mode="json"),
            "best_metric": self.best_metric,
            "bad_epochs": self.bad_epochs,
            "history": self.history,
            "iter_losses": self.iter_losses,
        }

    def check_data(self, *, decode: bool = False) -> dict[str, Any]:
        """Print class statistics of the train / val splits and warn (stderr) of every problem, the first
        PROBLEMS_SHOWN listed; with decode every image is decoded. Returns the split manifest. InputError when an
        image cannot be read (training would stop there) or is in two splits (leakage)."""
        c = self.config
        splits = [(c.data, c.train_split)] + ([(c.data, c.val_split)] if self.val_set is not None else [])
        splits += [(root, c.train_split) for root in c.extra_data]
        warn = Console(stderr=True, highlight=False, markup=False, soft_wrap=True, quiet=not self.dist.main)
        reports = []
        for root, split in splits:
            report = check_split(root, split, self.classes, decode=decode)
            reports.append(report)
            self.console.print(report_table(report, self.classes, split if root == c.data else f"{root.name}/{split}"))
            if report.problems:
                n = len(report.problems)
                shown = report.problems[:PROBLEMS_SHOWN]
                warn.print(
                    f"warning: {split}: {n} problem{'s' if n > 1 else ''} in {report.annotations} "
                    f"({'first ' + str(len(shown)) if n > len(shown) else 'all'} shown):"
                )
                for problem in shown:
                    warn.print(f"  {problem}")
                if n > len(shown):
                    warn.print(f"  ... and {n - len(shown)} more")
        for report in reports:
            if report.unreadable:
                first = report.unreadable[0]
                raise InputError(
                    f"{report.annotations}: {len(report.unreadable)} of {report.images} images cannot be read "
                    f"(first: {first.kind}: {first.detail})"
                )
        manifest = manifest_of(c.data, seed=c.seed)
        leaks = check_leakage(manifest)
        extras = [manifest_of(root) for root in c.extra_data]
        for extra in extras:
            leaks += check_joined_leakage(manifest, extra, c.train_split)
        if leaks:
            raise InputError(f"{c.data}: split leakage: {leaks[0]} ({len(leaks)} in all)")
        return {**manifest, "extra": extras} if extras else manifest

    def prepare_output(self) -> None:
        """Check the data (unless disabled) and write the split manifest, resolved config and environment."""
        out = self.config.out
        if self.config.check_data:
            write_json(out / "split_manifest.json", self.check_data())
        resolved = {"train": self.config.model_dump(mode="json"), "model": self.model_cfg.model_dump(mode="json")}
        write_json(out / "config.json", {**resolved, "classes": self.classes, "class_weights": self.class_weights})
        write_json(out / "environment.json", environment(self.config.device, self.dist.world))

    def train_epoch(self) -> dict[str, float]:
        """One epoch over this rank's share of the train split; returns mean loss terms (averaged over ranks)."""
        c, net = self.config, self.ddp or self.model
        self.model.train()
        if c.trainable != "all":  # the frozen part also keeps its BatchNorm statistics
            self.model.eval()
            for part in TRAINED_PARTS[c.trainable]:
                self.model.get_submodule(part).train()
        self.train_set.set_epoch(self.epoch)
        order = epoch_order(len(self.train_set) * c.repeat, c.seed, self.epoch, self.dist)
        order = [i % len(self.train_set) for i in order]
        batches = [order[i : i + c.batch_size] for i in range(0, len(order), c.batch_size)][: self.iters_per_epoch]
        loader = DataLoader(self.train_set, batch_sampler=batches, collate_fn=collate, num_workers=c.workers)
        sums: dict[str, float] = {}
        columns = [
            TextColumn("[bold]epoch {task.fields[epoch]}"),
            BarColumn(bar_width=20),
            MofNCompleteColumn(),
            TextColumn("{task.fields[rate]} it/s"),
            TimeElapsedColumn(),
            TextColumn("ETA"),
            TimeRemainingColumn(),
            TextColumn("{task.fields[losses]}"),
        ]
        with Progress(*columns, console=self.console, disable=not self.dist.main, transient=False) as progress:
            task = progress.add_task(
                "train", total=len(batches), epoch=f"{self.epoch + 1}/{c.epochs}", rate="-", losses=""
            )
            start = time.perf_counter()
            for it, (images, targets, _) in enumerate(loader, 1):
                losses = self._step(net, images, targets)
                for k, v in losses.items():
                    sums[k] = sums.get(k, 0.0) + v
                self.iter_losses.append(losses["total"])
                rate = it / max(time.perf_counter() - start, 1e-9)
                text = " ".join(f"{LOSS_ABBREV.get(k, k)} {v:.2f}" for k, v in losses.items())
                progress.update(task, advance=1, rate=f"{rate:.2f}", losses=text)
        means = {k: v / len(batches) for k, v in sums.items()}
        if self.dist.world > 1:
            packed = torch.tensor(list(means.values()), dtype=torch.float64)
            dist.all_reduce(packed)
            means = dict(zip(means, (packed / self.dist.world).tolist(), strict=True))
        return means

    def _step(
        self, net: torch.nn.Module, images: torch.Tensor, targets: list[dict[str, torch.Tensor]]
    ) -> dict[str, float]:
        images = images.to(self.device, non_blocking=True)
        targets = [{k: v.to(self.device) for k, v in t.items()} for t in targets]
        depth = torch.stack([t["depth"] for t in targets]) if targets and "depth" in targets[0] else None
        with torch.autocast(device_type=self.device.type, dtype=torch.float16, enabled=self.amp):
            losses = self.criterion(net(images, depth, instances=not self.criterion.semantic_only), targets)
        total = losses["total"]
        if not torch.isfinite(total):
            raise SemcliError(f"training diverged: loss is {total.item()} at epoch {self.epoch + 1}")
        self.optimizer.zero_grad(set_to_none=True)
        self.scaler.scale(total).backward()
        if self.config.grad_clip:
            self.scaler.unscale_(self.optimizer)
            torch.nn.utils.clip_grad_norm_(self.model.parameters(), self.config.grad_clip)
        self.scaler.step(self.optimizer)
        self.scaler.update()
        self.scheduler.step()
        return {k: float(v.detach()) for k, v in losses.items()}

    def validate(self) -> dict[str, float]:
        """Mask and box AP, the class image's pixel accuracy and mean IoU (background and classes) and, with a dense
        head, its regions' mask mAP on the validation split (empty without one)."""
        if self.val_set is None:
            return {}
        metrics, inference = evaluate(self.model, self.val_set, device=str(self.device))
        s, b = metrics["segm"], metrics["bbox"]
        semantic = semantic_summary(inference, self.classes)
        ious = [v for v in semantic["iou"].values() if v is not None]
        return {
            "mask_map": s.map,
            "mask_ap50": s.ap50,
            "mask_ap75": s.ap75,
            "box_map": b.map,
            "box_ap50": b.ap50,
            "pixel_accuracy": semantic["pixel_accuracy"],
            "mean_iou": float(np.mean(ious)) if ious else 0.0,
        } | ({"region_map": metrics["regions"].map} if "regions" in metrics else {})

    def epoch_table(self, last: int = 10) -> Table:
        """The per-epoch table of the last epochs: mean losses, validation AP in % (mask, box) and seconds."""
        table = Table(title="epochs (loss: training means; AP: validation, %)", padding=(0, 1))
        loss_keys = list(self.history[0]["losses"]) if self.history else []
        val_cols = {"mask_map": "mask mAP", "mask_ap50": "AP50", "mask_ap75": "AP75", "box_map": "box mAP"}
        val_cols.update(box_ap50="AP50", pixel_accuracy="pixel", mean_iou="mIoU", region_map="region")
        for col in ["ep", "lr", *(LOSS_ABBREV.get(k, k) for k in loss_keys), *val_cols.values(), "s"]:
            table.add_column(col, justify="right")
        for h in self.history[-last:]:
            val = h.get("val", {})
            table.add_row(
                str(h["epoch"]),
                f"{h['lr']:.0e}",
                *(f"{h['losses'][k]:.2f}" for k in loss_keys),
                *(f"{100 * val[k]:.1f}" if k in val else "-" for k in val_cols),
                f"{h['seconds']:.0f}",
            )
        return table

    def _selection_score(self, record: dict[str, Any]) -> float:
        """Higher is better: validation mask mAP (plus a tie-breaking AP50 share), or the class image's pixel
        accuracy (mean IoU with --class-balance) when only the semantic loss trains (--trainable semantic or dense);
        else the negative train loss."""
        val = record.get("val")
        if val and self.config.trainable != "all":
            return val["mean_iou"] if self.config.class_balance else val["pixel_accuracy"]
        if val:
            return val["mask_map"] + 1e-3 * val["mask_ap50"]
        return -record["losses"]["total"]

    def fit(self, stop_after: int | None = None) -> list[dict[str, Any]]:
        """Train until config.epochs, early stopping or epoch ``stop_after`` (the schedule still spans
        config.epochs, so a resumed run goes on as if never stopped); returns the per-epoch history."""
        out = self.config.out
        if self.dist.main:
            self.prepare_output()
        last = self.config.epochs if stop_after is None else min(stop_after, self.config.epochs)
        while self.epoch < last:
            start, cpu_start = time.perf_counter(), time.process_time()
            losses = self.train_epoch()
            train_cpu = time.process_time() - cpu_start
            self.epoch += 1
            stop = torch.zeros(1)
            if self.dist.main:
                record = {
                    "epoch": self.epoch,
                    "lr": self.optimizer.param_groups[0]["lr"],
                    "iters": self.iters_per_epoch,
                    "world_size": self.dist.world,
                    "losses": losses,
                    "val": self.validate(),
                    "seconds": time.perf_counter() - start,
                    "train_cpu_seconds": train_cpu,
                }
                self.history.append(record)
                score = self._selection_score(record)
                improved = score > self.best_metric
                if improved:
                    self.best_metric, self.bad_epochs = score, 0
                else:
                    self.bad_epochs += 1
                state = self.state()
                save_checkpoint(out / "last.pt", state)
                if improved:
                    save_checkpoint(out / "best.pt", state)
                write_results_csv(self.history, out / "results.csv")
                plot_curves(self.history, self.iter_losses, out)
                self.console.print(self.epoch_table())
                if self.config.patience and self.bad_epochs >= self.config.patience:
                    self.console.print(f"early stopping: no better validation score for {self.bad_epochs} epochs")
                    stop[0] = 1
            if self.dist.world > 1:
                dist.broadcast(stop, src=0)
            if stop.item():
                break
        if self.dist.world > 1:
            dist.barrier()
        return self.history
