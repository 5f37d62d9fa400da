"""The map container shared by fusion (which fills it) and export (which writes it).

Cell (row i, col j) covers x in [x0 + j·res, x0 + (j+1)·res) and y in [y0 + i·res, y0 + (i+1)·res) of
the gravity-aligned map frame; row 0 is the smallest y. Memory depends on the mapped area only.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy import ndimage

from semcli.classes import NUM_CLASSES, TRAVERSABLE, UNOBSERVED, SemanticClass


@dataclass(frozen=True)
class GridGeometry:
    """Size, resolution (m per cell) and origin (x0, y0 of the cell corner at row 0, col 0)."""

    rows: int
    cols: int
    resolution: float
    origin_xy: tuple[float, float]

    def cell_of(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Row and column indices of map-frame points (may fall outside the grid)."""
        col = np.floor((x - self.origin_xy[0]) / self.resolution).astype(np.int64)
        row = np.floor((y - self.origin_xy[1]) / self.resolution).astype(np.int64)
        return row, col

    def cell_centres(self) -> tuple[np.ndarray, np.ndarray]:
        """x (cols,) and y (rows,) coordinates of the cell centres."""
        x = self.origin_xy[0] + (np.arange(self.cols) + 0.5) * self.resolution
        y = self.origin_xy[1] + (np.arange(self.rows) + 0.5) * self.resolution
        return x, y


@dataclass
class ElevationMap:
    """Fused layers: height and its variance (nan where unobserved), measurement counts and class evidence."""

    geometry: GridGeometry
    height: np.ndarray = field(init=False)
    """(rows, cols) float32 fused height, nan where unobserved."""
    variance: np.ndarray = field(init=False)
    """(rows, cols) float32 height variance σh², nan where unobserved."""
    count: np.ndarray = field(init=False)
    """(rows, cols) uint32 number of height measurements fused into the cell."""
    class_evidence: np.ndarray = field(init=False)
    """(rows, cols, NUM_CLASSES) float32 per-class observation weights (decayed counts)."""

    def __post_init__(self) -> None:
        shape = (self.geometry.rows, self.geometry.cols)
        self.height = np.full(shape, np.nan, np.float32)
        self.variance = np.full(shape, np.nan, np.float32)
        self.count = np.zeros(shape, np.uint32)
        self.class_evidence = np.zeros((*shape, NUM_CLASSES), np.float32)

    def classes(
        self,
        dominance: float,
        *,
        merge_walkable: bool = False,
        dynamic: Sequence[int] = (),
        dynamic_share: float | None = None,
        dynamic_closing: float = 0.0,
    ) -> np.ndarray:
        """(rows, cols) uint8 class layer: the dominant class where its share of the evidence exceeds
        ``dominance`` (0.8 in the paper), OBSTACLE where no class dominates, UNOBSERVED where nothing was seen.
        With ``merge_walkable`` a cell where no class dominates but the walkable classes (ground, stairs) together
        do takes the larger of them (ground on a tie): mixing up two walkable classes does not make an obstacle.
        With ``dynamic_share`` a cell still obstacle, whose largest class is not background and where the strongest
        of the ``dynamic`` class ids (never walkable: config.FusionConfig) and the walkable classes together exceed
        ``dominance``, takes that dynamic class if it holds at least ``dynamic_share``: a person standing on the floor
        that some views saw under them is not a mixed surface. With ``dynamic_closing`` (m, rounded to the nearest
        whole cell) each dynamic class's cells are closed by a square of that half-width, and the walkable cells the
        closing adds take the class: the floor seen through a gap up to twice as wide (along a row or a column)
        between a person's cells (between the legs, under an arm) lies under the person."""
        total = self.class_evidence.sum(axis=2)
        best = self.class_evidence.argmax(axis=2).astype(np.uint8)
        share = np.divide(self.class_evidence.max(axis=2), total, out=np.zeros_like(total), where=total > 0)
        out = np.where(share > dominance, best, np.uint8(SemanticClass.OBSTACLE)).astype(np.uint8)
        out[best == SemanticClass.BACKGROUND] = SemanticClass.OBSTACLE
        walkable = np.array(sorted(TRAVERSABLE), np.uint8)
        evidence = self.class_evidence[..., walkable]
        walk_total = evidence.sum(axis=2)
        if merge_walkable:
            walk_share = np.divide(walk_total, total, out=np.zeros_like(total), where=total > 0)
            merged = (out == SemanticClass.OBSTACLE) & (walk_share > dominance)
            out[merged] = walkable[evidence.argmax(axis=2)][merged]
        if dynamic_share is not None and len(dynamic):
            ids = np.asarray(dynamic, np.uint8)
            moving = self.class_evidence[..., ids]
            strongest = moving.max(axis=2)
            moving_share = np.divide(strongest, total, out=np.zeros_like(total), where=total > 0)
            standing = (
                (out == SemanticClass.OBSTACLE)
                & (best != SemanticClass.BACKGROUND)
                & (moving_share >= dynamic_share)
                & (strongest + walk_total > dominance * total)
            )
            out[standing] = ids[moving.argmax(axis=2)][standing]
        radius = math.floor(dynamic_closing / self.geometry.resolution + 0.5 + 1e-9)
        if radius > 0:
            square = np.ones((2 * radius + 1, 2 * radius + 1), np.bool_)
            inner = (slice(radius, -radius), slice(radius, -radius))
            for c in dynamic:
                mask = out == c
                closed = ndimage.binary_closing(np.pad(mask, radius), structure=square)[inner]  # the map's edge
                out[closed & ~mask & np.isin(out, walkable)] = c  # does not erode what lies along it
        out[total <= 0] = UNOBSERVED
        return out


def traversable(classes: np.ndarray) -> np.ndarray:
    """Boolean mask of the cells of a class layer that can be walked on (ground or stairs)."""
    return np.isin(classes, [int(c) for c in TRAVERSABLE])
