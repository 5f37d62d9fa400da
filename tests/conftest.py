"""Shared fixtures: the repository root, the read-only foreign data in ../shared/data, and thread settings."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

os.environ.setdefault("NUMBA_THREADING_LAYER", "omp")

REPO_ROOT = Path(__file__).resolve().parents[1]
SHARED_DATA = REPO_ROOT.parent / "shared" / "data"


@pytest.fixture(scope="session")
def repo_root() -> Path:
    return REPO_ROOT


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """../shared/data (read-only); tests that need it skip where it is absent."""
    if not SHARED_DATA.is_dir():
        pytest.skip(f"foreign test data not found at {SHARED_DATA}")
    return SHARED_DATA


@pytest.fixture(scope="session")
def realsense_bag(shared_data: Path) -> Path:
    bag = shared_data / "realsense" / "single_depth_color_640x480.bag"
    if not bag.is_file():
        pytest.skip(f"RealSense recording not found at {bag}")
    return bag


@pytest.fixture(scope="session")
def coco_tiny(shared_data: Path) -> Path:
    root = shared_data / "coco_tiny"
    if not (root / "annotations").is_dir():
        pytest.skip(f"tiny COCO subset not found at {root}")
    return root
