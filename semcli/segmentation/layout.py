"""Where a synthetic data set keeps each image's depth: DIR/depth/{split}/{image stem}.png beside DIR/{split}/
(16-bit millimetres, 0 unknown; written by `semcli synth --dataset`, read by the training and eval loaders). Kept
free of torch so that the writer does not load it."""

from __future__ import annotations

from pathlib import Path

DEPTH_FOLDER = "depth"


def depth_folder(images: Path) -> Path:
    """The depth folder of a split whose images are in ``images`` (DIR/{split} -> DIR/depth/{split})."""
    return images.parent / DEPTH_FOLDER / images.name


def depth_file(images: Path, file_name: str) -> Path:
    """The depth image of an image record's ``file_name`` in the split folder ``images``."""
    return depth_folder(images) / f"{Path(file_name).stem}.png"
