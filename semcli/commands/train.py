"""`semcli train` (from scratch or a checkpoint, e.g. COCO 2017 pretraining) and `semcli finetune` (new class list)."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import typer
from pydantic import ValidationError

from semcli.errors import InputError
from semcli.segmentation.config import SemanticHeadConfig

if TYPE_CHECKING:
    from semcli.segmentation.trainer import Trainer

DATA = typer.Option(..., "--data", help="COCO-format data set: annotations/instances_{split}[2017].json + images.")
ADD_DATA = typer.Option(
    None,
    "--add-data",
    help="Another COCO-format data set whose train split joins --data's (repeatable); validation stays --data's.",
)
OUT = typer.Option(Path("runs/train"), "--out", help="Run folder (checkpoints, results.csv, curves, config).")
MODEL = typer.Option(
    "yolact_res2net_lite", "--model-config", help="Model config name in configs/model/ or a YAML path."
)
CLASSES = typer.Option(None, "--classes", help="Comma-separated class list (default: the data set's categories).")
EPOCHS = typer.Option(None, "--epochs", min=1, help="Epochs in all (default 12; with --resume: the run's own).")
BATCH = typer.Option(8, "--batch-size", min=1)
LR = typer.Option(1e-3, "--lr", help="Peak learning rate.")
OPTIM = typer.Option("sgd", "--optimizer", help="sgd (YOLACT's) or adamw.")
SCHEDULE = typer.Option("cosine", "--schedule", help="cosine, step (x0.1 at --lr-steps epochs) or constant.")
LR_STEPS = typer.Option("", "--lr-steps", help="Comma-separated epochs for the step schedule.")
WARMUP = typer.Option(100, "--warmup-iters", min=0)
SIZE = typer.Option(None, "--input-size", help="Override the model config's square input size.")
SEMANTIC_CONVS = typer.Option(
    None,
    "--semantic-convs",
    min=0,
    help="Replace the semantic head: 0 YOLACT's auxiliary conv, N a dense head of N convs whose labels build-map uses.",
)
SEMANTIC_CHANNELS = typer.Option(
    None,
    "--semantic-channels",
    min=8,
    help="Channels of the dense semantic head's convs (default: the checkpoint's or model config's, "
    f"{SemanticHeadConfig().channels}); other than the checkpoint's, a fresh semantic head.",
)
DEPTH_INPUTS = typer.Option(
    None,
    "--depth-inputs/--no-depth-inputs",
    help="The dense semantic head also reads each image's depth (the data set's depth/ folder; needs --no-augment); "
    "other than the checkpoint's, a fresh semantic head.",
    show_default=False,
)
GRAVITY_INPUTS = typer.Option(
    None,
    "--gravity-inputs/--no-gravity-inputs",
    help="With depth inputs, the head also reads which way is up (each image record's up vector and pinhole; "
    "build-map gives it the frame's pose). Added to a depth-aware checkpoint, its head is kept and reads them "
    "through zero weights; other changes give a fresh semantic head.",
    show_default=False,
)
SEMANTIC_CONTEXT = typer.Option(
    None,
    "--semantic-context/--no-semantic-context",
    help="The dense semantic head also reads a context branch on P5 (two convs and their image mean). Added to a "
    "checkpoint's head, that head is kept and reads it through zero weights.",
    show_default=False,
)
PAINT_CLASSES = typer.Option(
    None,
    "--paint-classes",
    help="Comma-separated classes whose instance masks the class image paints over the dense head's labels "
    "('' none; default: the checkpoint's or model config's, person,door).",
)
TRAINABLE = typer.Option(
    "all",
    "--trainable",
    help="all; semantic: only the semantic head, on the frozen model from --from; dense: the class image's path "
    "(backbone, FPN, semantic head) by the semantic loss, the prediction head and protonet weights kept as --from's.",
)
CLASS_BALANCE = typer.Option(
    None,
    "--class-balance",
    min=0.0,
    max=1.0,
    help="Weight the dense head's loss by each class's pixel share^-A (0.5: inverse square root; default 0, plain).",
)
PATIENCE = typer.Option(None, "--patience", help="Early stopping after this many epochs without improvement.")
SEED = typer.Option(0, "--seed")
DEVICE = typer.Option("cpu", "--device", help="cpu or cuda[:N] (AMP on CUDA).")
THREADS = typer.Option(None, "--threads", help="torch CPU threads.")
WORKERS = typer.Option(0, "--workers", min=0, help="Data-loading worker processes.")
MAX_ITERS = typer.Option(None, "--max-iters", help="Cap on iterations per epoch (quick runs).")
FROM = typer.Option(None, "--from", help="Start from this checkpoint's weights.")
FROM_REQUIRED = typer.Option(..., "--from", help="Checkpoint to finetune (e.g. COCO-pretrained).")
OUT_FINETUNE = typer.Option(Path("runs/finetune"), "--out", help="Run folder.")
LR_FINETUNE = typer.Option(5e-4, "--lr", help="Peak learning rate.")
RESUME = typer.Option(
    False,
    "--resume",
    help="Continue the run in --out from its last.pt with its saved settings (--epochs may extend it).",
)
REPEAT = typer.Option(1, "--repeat", min=1, help="Passes over the train split per epoch (tiny data sets).")
AUGMENT = typer.Option(True, "--augment/--no-augment", help="SSD-style augmentation of training images.")
MIRROR = typer.Option(
    False,
    "--mirror",
    help="With --no-augment: flip half the training images left-right, their depth (and gravity) inputs too.",
)
STOP_AFTER = typer.Option(
    None,
    "--stop-after",
    min=1,
    help="Stop after this epoch while the schedule still runs to --epochs (split a run, or replay a recorded one).",
)
EXPORT = typer.Option(None, "--export", help="After training, write best.pt's weights (no optimizer state) here.")
BLEND = typer.Option(
    None,
    "--blend",
    min=0.0,
    max=1.0,
    help="With --export and --from: export (1 - B) x --from's weights + B x best.pt's (WiSE-FT; 1: best.pt's alone).",
)
DRY_RUN = typer.Option(
    False, "--dry-run", help="Print parameter count, FLOPs and the data-set check (every image decoded), then stop."
)


OPTION_NAMES = {"model_name": "model-config", "init_from": "from", "extra_data": "add-data"}
"""TrainConfig fields whose command-line option is named differently."""


def _split(text: str | None) -> list[str]:
    return [s.strip() for s in (text or "").split(",") if s.strip()]


def _run(
    values: dict,
    *,
    resume: bool,
    dry_run: bool,
    export: Path | None,
    stop_after: int | None,
    blend: float | None = None,
) -> None:
    """Validate the options into a TrainConfig and train (or only report the model's size), then export best.pt's
    weights, blended with --from's when asked."""
    # torch loads here, not at import, so `semcli --help` and the other commands start fast.
    from semcli.segmentation.checkpoint import blend_weights, export_weights
    from semcli.segmentation.complexity import count_macs, count_parameters
    from semcli.segmentation.evaluation import wide_console
    from semcli.segmentation.trainer import TrainConfig, Trainer, leave_distributed

    console = wide_console()
    values = {k: v for k, v in values.items() if v is not None}
    try:
        config = TrainConfig.model_validate(values)
    except ValidationError as exc:
        err = exc.errors()[0]
        key = str(err["loc"][0]) if err["loc"] else "options"
        raise InputError(f"--{OPTION_NAMES.get(key, key.replace('_', '-'))}: {err['msg']}") from exc
    if not config.data.is_dir() and not resume:
        raise InputError(f"--data {config.data}: not a folder")
    for root in config.extra_data:
        if not root.is_dir():
            raise InputError(f"--add-data {root}: not a folder")
    try:
        trainer = Trainer(config, resume=resume, console=console)
        size = trainer.model_cfg.input_size
        params, flops = count_parameters(trainer.model, trainable_only=False), 2 * count_macs(trainer.model, size)
        trained = count_parameters(trainer.model)
        share = "" if trained == params else f" ({trained / 1e6:.2f} M trained)"
        console.print(
            f"model {trainer.model_cfg.name}: {params / 1e6:.2f} M parameters{share}, {flops / 1e9:.2f} GFLOPs at "
            f"{size}x{size}, "
            f"{len(trainer.classes)} classes, {len(trainer.train_set)} training images"
        )
        if dry_run:
            trainer.check_data(decode=True)
            return
        start = trainer.config.init_from  # with --resume, the run's own start
        if blend is not None:
            _check_blend(trainer, start, export)
        trainer.fit(stop_after=stop_after)
        console.print(f"checkpoints: {config.out / 'best.pt'} (best on validation), {config.out / 'last.pt'}")
    finally:
        leave_distributed()
    if export is not None:
        best = config.out / "best.pt"
        if blend is None or start is None:
            slim, mixed = export_weights(best, export), ""
        else:
            slim, mixed = blend_weights(start, best, blend, export), f", blended {1 - blend:g} : {blend:g} with {start}"
        megabytes = export.stat().st_size / 1e6
        console.print(f"exported epoch {slim['epoch']} weights{mixed} to {export} ({megabytes:.1f} MB)")


def _check_blend(trainer: Trainer, start: Path | None, export: Path | None) -> None:
    """InputError before any training when --blend cannot blend: no --export, no start, or a start whose weights
    are not the trained model's (another config, classes or shapes)."""
    from semcli.segmentation.checkpoint import blend_mismatch, load_checkpoint

    if export is None or start is None:
        raise InputError("--blend mixes best.pt with the weights it was trained from: it needs --export and --from")
    if problem := blend_mismatch(load_checkpoint(start), trainer.state()):
        raise InputError(f"--blend: {start} and the model trained here: {problem}; only a model and its start blend")


def train_command(
    data: Path = DATA,
    add_data: list[Path] = ADD_DATA,
    model_config: str = MODEL,
    out: Path = OUT,
    init_from: Path = FROM,
    classes: str = CLASSES,
    epochs: int = EPOCHS,
    batch_size: int = BATCH,
    lr: float = LR,
    optimizer: str = OPTIM,
    schedule: str = SCHEDULE,
    lr_steps: str = LR_STEPS,
    warmup_iters: int = WARMUP,
    input_size: int = SIZE,
    semantic_convs: int = SEMANTIC_CONVS,
    semantic_channels: int = SEMANTIC_CHANNELS,
    depth_inputs: bool = DEPTH_INPUTS,
    gravity_inputs: bool = GRAVITY_INPUTS,
    semantic_context: bool = SEMANTIC_CONTEXT,
    paint_classes: str = PAINT_CLASSES,
    trainable: str = TRAINABLE,
    class_balance: float = CLASS_BALANCE,
    patience: int = PATIENCE,
    seed: int = SEED,
    device: str = DEVICE,
    threads: int = THREADS,
    workers: int = WORKERS,
    max_iters: int = MAX_ITERS,
    repeat: int = REPEAT,
    augment: bool = AUGMENT,
    mirror: bool = MIRROR,
    resume: bool = RESUME,
    stop_after: int = STOP_AFTER,
    export: Path = EXPORT,
    blend: float = BLEND,
    dry_run: bool = DRY_RUN,
) -> None:
    """Train the YOLACT segmenter on a COCO-format data set (e.g. COCO 2017 pretraining, or the synthetic set)."""
    values = dict(locals())
    for key in ("resume", "dry_run", "export", "model_config", "stop_after", "blend"):
        values.pop(key)
    values.update(model_name=model_config, classes=_split(classes) or None, lr_steps=[int(s) for s in _split(lr_steps)])
    values["paint_classes"] = None if paint_classes is None else _split(paint_classes)
    values["extra_data"] = values.pop("add_data") or None
    _run(values, resume=resume, dry_run=dry_run, export=export, stop_after=stop_after, blend=blend)


def finetune_command(
    init_from: Path = FROM_REQUIRED,
    data: Path = DATA,
    add_data: list[Path] = ADD_DATA,
    out: Path = OUT_FINETUNE,
    classes: str = CLASSES,
    epochs: int = EPOCHS,
    batch_size: int = BATCH,
    lr: float = LR_FINETUNE,
    optimizer: str = OPTIM,
    schedule: str = SCHEDULE,
    lr_steps: str = LR_STEPS,
    warmup_iters: int = WARMUP,
    input_size: int = SIZE,
    depth_inputs: bool = DEPTH_INPUTS,
    gravity_inputs: bool = GRAVITY_INPUTS,
    patience: int = PATIENCE,
    seed: int = SEED,
    device: str = DEVICE,
    threads: int = THREADS,
    workers: int = WORKERS,
    max_iters: int = MAX_ITERS,
    repeat: int = REPEAT,
    augment: bool = AUGMENT,
    resume: bool = RESUME,
    stop_after: int = STOP_AFTER,
    export: Path = EXPORT,
    dry_run: bool = DRY_RUN,
) -> None:
    """Finetune a checkpoint on a new class list: shared classes (e.g. person) keep their head weights, the others
    start fresh; trains on the train split and keeps the best epoch on val as best.pt."""
    values = dict(locals())
    for key in ("resume", "dry_run", "export", "stop_after"):
        values.pop(key)
    values.update(classes=_split(classes) or None, lr_steps=[int(s) for s in _split(lr_steps)])
    values["extra_data"] = values.pop("add_data") or None
    _run(values, resume=resume, dry_run=dry_run, export=export, stop_after=stop_after)
