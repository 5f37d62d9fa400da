"""The terrain layers for the outputs: the float32 layers a planner reads (inpainted elevation, slope, step,
roughness, traversability; export.py writes them as traversability.tif), report.json's summary and the picture
of them (traversability.png)."""

from __future__ import annotations

import numpy as np
from matplotlib.colors import ListedColormap
from matplotlib.figure import Figure
from matplotlib.patches import Patch

from semcli.classes import UNOBSERVED
from semcli.pipeline.grid import GridGeometry
from semcli.pipeline.inpaint import Inpainting
from semcli.pipeline.plots import observed_extent, picture_layer
from semcli.pipeline.traversability import Terrain

TERRAIN_BANDS: tuple[tuple[str, str], ...] = (
    ("elevation_inpainted", "m"),
    ("inpainted", "1 = height inpainted"),
    ("slope", "rad"),
    ("step", "m"),
    ("roughness", "m"),
    ("traversability", "1 = traversable, 0 = not, nan = unknown"),
)
"""Bands of traversability.tif, in order (also the extra GridMap layers and NPZ keys)."""


def traversability_layer(traversable: np.ndarray, classes: np.ndarray) -> np.ndarray:
    """float32: 1 where traversable, 0 where known not to be, nan where the cell's class is unobserved."""
    return np.where(classes == UNOBSERVED, np.nan, traversable.astype(np.float32)).astype(np.float32)


def terrain_layers(terrain: Terrain, inpainting: Inpainting, classes: np.ndarray) -> dict[str, np.ndarray]:
    """The TERRAIN_BANDS layers as float32 (rows ordered as in the map)."""
    layers = {
        "elevation_inpainted": inpainting.elevation,
        "inpainted": inpainting.inpainted.astype(np.float32),
        "slope": terrain.slope,
        "step": terrain.step,
        "roughness": terrain.roughness,
        "traversability": traversability_layer(terrain.traversable, classes),
    }
    return {name: np.asarray(layers[name], np.float32) for name, _ in TERRAIN_BANDS}


def terrain_summary(terrain: Terrain, inpainting: Inpainting, resolution: float) -> dict[str, float | int]:
    """report.json's terrain entry: traversable cells and area, and how many cells were inpainted."""
    cells = int(np.count_nonzero(terrain.traversable))
    return {
        "traversable_cells": cells,
        "traversable_area_m2": cells * resolution**2,
        "geometry_allows_cells": int(np.count_nonzero(terrain.geometric)),
        "inpainted_cells": int(np.count_nonzero(inpainting.inpainted)),
    }


TRAVERSABILITY_COLORS = ("#ffffff", "#2ca02c", "#ff7f0e", "#d62728")
TRAVERSABILITY_LABELS = ("unobserved", "traversable", "class allows, geometry does not", "class does not")


def traversability_figure(
    terrain: Terrain, classes: np.ndarray, class_ok: np.ndarray, geometry: GridGeometry, trajectory_xy: np.ndarray
) -> Figure:
    """Four panels: traversability (why a cell is not), slope, step and roughness, with the camera path."""
    g = geometry
    shown_classes, extent = picture_layer(classes, g)  # a large map: every k-th cell, as in the other pictures
    code = np.where(picture_layer(terrain.traversable, g)[0], 1, np.where(picture_layer(class_ok, g)[0], 2, 3))
    code[shown_classes == UNOBSERVED] = 0
    x_lo, x_hi, y_lo, y_hi = observed_extent(classes != UNOBSERVED, g)
    fig = Figure(figsize=(13, 11.5), dpi=100, layout="constrained")
    axes = fig.subplots(2, 2)
    panels = (
        ("Traversability", code, ListedColormap(TRAVERSABILITY_COLORS), None, (0, 3)),
        ("Slope [deg]", np.degrees(picture_layer(terrain.slope, g)[0]), "magma", "deg", (0, 60)),
        ("Step [m]", picture_layer(terrain.step, g)[0], "viridis", "m", (0, 0.5)),
        ("Roughness [m]", picture_layer(terrain.roughness, g)[0], "cividis", "m", (0, 0.05)),
    )
    for ax, (title, data, cmap, unit, (lo, hi)) in zip(axes.ravel(), panels, strict=True):
        im = ax.imshow(data, origin="lower", extent=extent, cmap=cmap, vmin=lo, vmax=hi, interpolation="nearest")
        if unit is not None:
            fig.colorbar(im, ax=ax, label=unit, shrink=0.8)
        if len(trajectory_xy):
            ax.plot(trajectory_xy[:, 0], trajectory_xy[:, 1], "-", color="k", lw=1.2)
        ax.set_title(title)
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.set_aspect("equal")
        ax.set_xlim(x_lo, x_hi)
        ax.set_ylim(y_lo, y_hi)
    legend = zip(TRAVERSABILITY_COLORS, TRAVERSABILITY_LABELS, strict=True)
    handles = [Patch(facecolor=c, edgecolor="black", label=n) for c, n in legend]
    fig.legend(handles=handles, loc="outside lower center", ncol=4, fontsize=9)
    return fig
