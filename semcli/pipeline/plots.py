"""The pictures of a map (height, classes, a height profile) as matplotlib figures, and the class colors.

Figures are built with matplotlib's object API (``matplotlib.figure.Figure``, no pyplot state, no display
needed); export.py writes them. Map pictures use the map's own orientation: x right, y up.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from matplotlib.figure import Figure
from matplotlib.patches import Patch

from semcli.classes import MAP_CLASSES, UNOBSERVED
from semcli.pipeline.grid import ElevationMap, GridGeometry


def hex_rgb(color: str) -> tuple[int, int, int]:
    """(r, g, b) of a #rrggbb color."""
    return int(color[1:3], 16), int(color[3:5], 16), int(color[5:7], 16)


def class_colors(colors: dict[str, str]) -> dict[int, str]:
    """Config colors (class name -> #rrggbb) keyed by map class id."""
    return {int(c): colors[c.name.lower()] for c in MAP_CLASSES}


def class_palette(colors: dict[str, str], other: tuple[int, int, int] = (128, 128, 128)) -> np.ndarray:
    """(256, 3) uint8 RGB per class id from the config colors (class name -> #rrggbb); ``other`` elsewhere."""
    palette = np.full((256, 3), other, np.uint8)
    for cid, color in class_colors(colors).items():
        palette[cid] = hex_rgb(color)
    return palette


def observed_extent(mask: np.ndarray, geometry: GridGeometry, margin_cells: int = 10) -> tuple[float, ...]:
    """(x0, x1, y0, y1) of the bounding box of ``mask`` plus a margin, or the whole grid if nothing is set."""
    rows, cols = np.nonzero(mask)
    r0, r1, c0, c1 = 0, geometry.rows, 0, geometry.cols
    if rows.size:
        r0, r1 = max(0, rows.min() - margin_cells), min(geometry.rows, rows.max() + 1 + margin_cells)
        c0, c1 = max(0, cols.min() - margin_cells), min(geometry.cols, cols.max() + 1 + margin_cells)
    x0, y0 = geometry.origin_xy
    res = geometry.resolution
    return x0 + c0 * res, x0 + c1 * res, y0 + r0 * res, y0 + r1 * res


def _map_axes(title: str) -> tuple[Figure, Any]:
    fig = Figure(figsize=(8, 7), dpi=110)
    ax = fig.add_subplot()
    ax.set_title(title)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_aspect("equal")
    return fig, ax


PICTURE_MAX_CELLS = 2000
"""Map pictures show at most this many cells a side: a larger map is drawn from every k-th cell (k the smallest
stride that fits), which is all a figure of a few thousand pixels can show anyway."""


def picture_stride(g: GridGeometry, max_cells: int = PICTURE_MAX_CELLS) -> int:
    """The cell stride at which a map picture samples the grid (1 up to ``max_cells`` a side)."""
    return max(1, -(-max(g.rows, g.cols) // max_cells))


def picture_layer(layer: np.ndarray, g: GridGeometry) -> tuple[np.ndarray, tuple[float, float, float, float]]:
    """The layer as drawn (every k-th cell, see picture_stride) and the extent its sampled cells cover."""
    k = picture_stride(g)
    x0, y0 = g.origin_xy
    shown = layer[::k, ::k]
    return shown, (x0, x0 + shown.shape[1] * k * g.resolution, y0, y0 + shown.shape[0] * k * g.resolution)


def _path(ax: Any, trajectory_xy: np.ndarray, color: str) -> None:
    """The camera path (its start marked) in a map picture."""
    if len(trajectory_xy):
        ax.plot(trajectory_xy[:, 0], trajectory_xy[:, 1], "-", color=color, lw=1.5, label="camera path")
        ax.plot(*trajectory_xy[0], "o", color=color, ms=5)


def _limits(ax: Any, extent: tuple[float, ...], trajectory_xy: np.ndarray, margin: float = 0.2) -> None:
    """Zoom to the observed part of the map and the camera path."""
    x0, x1, y0, y1 = extent
    if len(trajectory_xy):
        x0, x1 = min(x0, trajectory_xy[:, 0].min() - margin), max(x1, trajectory_xy[:, 0].max() + margin)
        y0, y1 = min(y0, trajectory_xy[:, 1].min() - margin), max(y1, trajectory_xy[:, 1].max() + margin)
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)


def height_figure(emap: ElevationMap, trajectory_xy: np.ndarray) -> Figure:
    """The height layer with a colorbar and the camera path."""
    fig, ax = _map_axes("Elevation (red: camera path)")
    shown, extent = picture_layer(emap.height, emap.geometry)
    im = ax.imshow(shown, origin="lower", extent=extent, cmap="viridis")
    fig.colorbar(im, ax=ax, label="height [m]", shrink=0.8)
    _path(ax, trajectory_xy, "tab:red")
    _limits(ax, observed_extent(emap.count > 0, emap.geometry), trajectory_xy)
    return fig


def semantic_figure(
    classes: np.ndarray, geometry: GridGeometry, colors: dict[str, str], trajectory_xy: np.ndarray
) -> Figure:
    """The class layer (unobserved white) with a legend of the map classes and the camera path."""
    shown, extent = picture_layer(classes, geometry)
    rgb = class_palette(colors, other=(255, 255, 255))[shown]
    fig, ax = _map_axes("Semantic classes")
    ax.imshow(rgb, origin="lower", extent=extent, interpolation="nearest")
    _path(ax, trajectory_xy, "k")
    handles = [Patch(color=colors[c.name.lower()], label=c.name.lower()) for c in MAP_CLASSES]
    handles.append(Patch(facecolor="white", edgecolor="black", label="unobserved"))
    ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=9)
    _limits(ax, observed_extent(classes != UNOBSERVED, geometry), trajectory_xy)
    return fig


def profile_line(trajectory_xy: np.ndarray, forward_xy: np.ndarray, ahead: float = 2.0) -> tuple[np.ndarray, ...]:
    """Start and end of the profile: along the camera path (extended ``ahead`` m beyond its end), or, for a
    camera that hardly moved, 3·``ahead`` m along its first horizontal viewing direction."""
    start = np.asarray(trajectory_xy[0], float)
    travel = np.asarray(trajectory_xy[-1], float) - start
    length = float(np.linalg.norm(travel))
    if length > 0.5:
        return start, start + travel * (length + ahead) / length
    f = np.asarray(forward_xy[0], float)
    norm = float(np.linalg.norm(f))
    direction = f / norm if norm > 1e-9 else np.array([1.0, 0.0])
    return start, start + direction * 3 * ahead


def sample_line(
    geometry: GridGeometry, start: np.ndarray, end: np.ndarray, layers: Sequence[np.ndarray]
) -> tuple[np.ndarray, list[np.ndarray]]:
    """Distances along start→end (half-cell steps, inside the grid) and each layer's value there (nearest cell)."""
    length = float(np.linalg.norm(end - start))
    s = np.arange(0.0, length + 1e-9, geometry.resolution / 2)
    xy = start + np.outer(s / max(length, 1e-12), end - start)
    row, col = geometry.cell_of(xy[:, 0], xy[:, 1])
    inside = (row >= 0) & (row < geometry.rows) & (col >= 0) & (col < geometry.cols)
    return s[inside], [np.asarray(a, np.float64)[row[inside], col[inside]] for a in layers]


def profile_figure(
    emap: ElevationMap, start: np.ndarray, end: np.ndarray, ground_truth_height: np.ndarray | None
) -> Figure:
    """Height along the line start→end with its ±2σ band and, where known, the true height."""
    layers = [emap.height, emap.variance] + ([ground_truth_height] if ground_truth_height is not None else [])
    s, values = sample_line(emap.geometry, start, end, layers)
    h, sigma = values[0], np.sqrt(values[1])
    fig = Figure(figsize=(9, 4), dpi=110)
    ax = fig.add_subplot()
    if ground_truth_height is not None:
        ax.plot(s, values[2], "k--", lw=1, label="ground truth")
    ax.fill_between(s, h - 2 * sigma, h + 2 * sigma, color="tab:blue", alpha=0.3, lw=0, label="±2σ")
    ax.plot(s, h, color="tab:blue", lw=1.2, label="fused height")
    ax.set_xlabel("distance along the line [m]")
    ax.set_ylabel("height [m]")
    ax.set_title(f"Height profile from ({start[0]:.2f}, {start[1]:.2f}) to ({end[0]:.2f}, {end[1]:.2f}) m")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return fig
