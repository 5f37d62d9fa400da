"""Where a synthetic data set keeps each image's depth: DIR/depth/{split}/{image stem}.png beside DIR/{split}/
(16-bit millimetres, 0 unknown; written by `semcli synth --dataset`, read by the training and eval loaders), and
the image record's fields that say how its camera saw the scene (which way is up, the pinhole). Kept free of torch
so that the writer does not load it."""

from __future__ import annotations

from pathlib import Path

DEPTH_FOLDER = "depth"
UP_FIELD = "up"
"""Image record field: the unit vector against gravity in the camera's optical frame (x right, y down, z ahead)."""
PINHOLE_FIELD = "pinhole"
"""Image record field: (fx, fy, cx, cy) in pixels of the image, the pixel-centre convention of CameraIntrinsics."""


def depth_folder(images: Path) -> Path:
    """The depth folder of a split whose images are in ``images`` (DIR/{split} -> DIR/depth/{split})."""
    return images.parent / DEPTH_FOLDER / images.name


def depth_file(images: Path, file_name: str) -> Path:
    """The depth image of an image record's ``file_name`` in the split folder ``images``."""
    return depth_folder(images) / f"{Path(file_name).stem}.png"
