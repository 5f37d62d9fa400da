"""Stage 5: write the map and its reports: GeoTIFFs, NPZ, pictures (plots.py), JSON; each file atomically.

GeoTIFFs are north-up: raster row 0 is the map row with the largest y (the map's own row 0 is the smallest y),
so the transform is rasterio's ``from_origin(x0, y0 + rows·res, res, res)``. The map frame is a local
engineering frame (x east, y north, metres; no EPSG code): it is written as a LOCAL_CS named after the frame
and as the tag ``MAP_FRAME``. The NPZ keeps the map's own row order.

Both GeoTIFFs are cloud-optimised (GDAL's COG layout: 256x256 internal tiles, deflate, overviews by factors of 2
down to about one tile, the overviews before the full-resolution data), so a viewer reads only the tiles and the
zoom level it shows. They are written in two passes that never hold more than one uncompressed tile beyond the
map's own layers: tile by tile (windowed writes) into a tiled scratch GeoTIFF, whose overviews GDAL
builds, then GDAL's COG driver copies it block by block into the final file. Both passes run in GDAL's memory
files (compressed, so much smaller than the layers) and Python writes the result atomically: a full disk is then
an OSError naming the file, not libtiff lines on stderr.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import rasterio.shutil
from matplotlib.figure import Figure
from rasterio.crs import CRS
from rasterio.enums import Resampling
from rasterio.io import MemoryFile
from rasterio.transform import Affine
from rasterio.windows import Window

from semcli.atomic import atomic_path, json_safe, write_atomically, write_json
from semcli.classes import MAP_CLASSES, UNOBSERVED
from semcli.config import OutputsConfig
from semcli.pipeline.grid import ElevationMap, GridGeometry, traversable
from semcli.pipeline.gridmap import write_map_mcap
from semcli.pipeline.inpaint import Inpainting
from semcli.pipeline.maptiles import TILES_FILE, write_map_tiles
from semcli.pipeline.navmap import write_nav_map
from semcli.pipeline.plots import (
    class_colors,
    class_palette,
    height_figure,
    hex_rgb,
    profile_figure,
    profile_line,
    semantic_figure,
)
from semcli.pipeline.run import RunResult
from semcli.pipeline.terrain_outputs import TERRAIN_BANDS, terrain_layers, traversability_figure
from semcli.pipeline.traversability import Terrain
from semcli.session.topics import MAP_FRAME

CLASSES_NODATA = UNOBSERVED
TILE = 256
"""Internal tile size (pixels) of the GeoTIFFs."""
MAP_BANDS: tuple[tuple[str, str], ...] = (
    ("elevation", "m"),
    ("variance", "m^2"),
    ("count", "measurements"),
)


def map_transform(geometry: GridGeometry) -> Affine:
    """North-up affine transform of the grid: pixel (col, row 0) is the cell row with the largest y."""
    x0, y0 = geometry.origin_xy
    res = geometry.resolution
    return Affine(res, 0.0, x0, 0.0, -res, y0 + geometry.rows * res)


def map_crs(frame: str = MAP_FRAME) -> CRS:
    """The local engineering CRS of the map frame (x east, y north, metres)."""
    return CRS.from_wkt(f'LOCAL_CS["{frame}",UNIT["metre",1],AXIS["X",EAST],AXIS["Y",NORTH]]')


def _common_tags(tags: dict[str, str]) -> dict[str, str]:
    return {"MAP_FRAME": MAP_FRAME, "ROW_ORDER": "north-up (raster row 0 = largest map y)", **tags}


def overview_factors(rows: int, cols: int, tile: int = TILE) -> list[int]:
    """Overview decimations 2, 4, 8, ... while the overview still spans more than one tile."""
    factors: list[int] = []
    while max(rows, cols) / (2 ** (len(factors) + 1)) > tile / 2:
        factors.append(2 ** (len(factors) + 1))
    return factors


def tile_windows(rows: int, cols: int, tile: int = TILE) -> list[Window]:
    """The raster's tiles in row-major order (the edge tiles cut to the raster)."""
    return [
        Window(c0, r0, min(tile, cols - c0), min(tile, rows - r0))
        for r0 in range(0, rows, tile)
        for c0 in range(0, cols, tile)
    ]


def north_up(layer: np.ndarray, window: Window) -> np.ndarray:
    """The part of a map layer (row 0 = smallest y) under a north-up raster window, as a view where possible."""
    rows = layer.shape[0]
    r0, r1 = int(window.row_off), int(window.row_off + window.height)
    c0, c1 = int(window.col_off), int(window.col_off + window.width)
    return layer[rows - r1 : rows - r0][::-1, c0:c1]


def write_cog(
    path: Path,
    layers: tuple[np.ndarray, ...],
    profile: dict[str, Any],
    resampling: Resampling,
    describe: Callable[[Any], None],
) -> None:
    """Write map layers (same shape, map row order) as the bands of a cloud-optimised GeoTIFF, atomically:
    tile by tile into a tiled scratch file beside ``path``, its overviews built by GDAL with ``resampling``, then
    copied by GDAL's COG driver reusing those overviews. ``describe`` sets descriptions, tags and colormaps."""
    rows, cols = layers[0].shape
    scratch = {
        "driver": "GTiff",
        "tiled": True,
        "blockxsize": TILE,
        "blockysize": TILE,
        "compress": "deflate",
        "zlevel": 1,
    }
    dtype = np.dtype(profile["dtype"])
    with MemoryFile() as staging, MemoryFile() as cog:
        with staging.open(width=cols, height=rows, count=len(layers), **profile, **scratch) as ds:
            for window in tile_windows(rows, cols):
                for band, layer in enumerate(layers, start=1):
                    ds.write(north_up(layer, window).astype(dtype, copy=False), band, window=window)
            describe(ds)
            if factors := overview_factors(rows, cols):
                ds.build_overviews(factors, resampling)
        rasterio.shutil.copy(
            staging.name,
            cog.name,
            driver="COG",
            BLOCKSIZE=TILE,
            COMPRESS="DEFLATE",
            OVERVIEWS="FORCE_USE_EXISTING",
            NUM_THREADS="1",
        )
        write_atomically(path, cog.read())


def write_float_bands(
    path: Path, bands: tuple[tuple[str, str, np.ndarray], ...], geometry: GridGeometry, tags: dict[str, str]
) -> None:
    """float32 cloud-optimised GeoTIFF of (name, unit, layer) bands on the map grid: nodata nan where unobserved,
    bands described with their units, overviews averaging the observed cells."""
    profile = {"dtype": "float32", "crs": map_crs(), "transform": map_transform(geometry), "nodata": float("nan")}

    def describe(dst: Any) -> None:
        for band, (name, unit, _) in enumerate(bands, start=1):
            dst.set_band_description(band, name)
            dst.update_tags(band, UNITS=unit)
        dst.update_tags(**_common_tags(tags))

    write_cog(path, tuple(layer for _, _, layer in bands), profile, Resampling.average, describe)


def write_map_tif(path: Path, emap: ElevationMap, tags: dict[str, str]) -> None:
    """map.tif: the elevation, variance and count bands (MAP_BANDS)."""
    layers = (emap.height, emap.variance, emap.count)
    bands = tuple((name, unit, layer) for (name, unit), layer in zip(MAP_BANDS, layers, strict=True))
    write_float_bands(path, bands, emap.geometry, tags)


def save_png(path: Path, fig: Figure) -> None:
    """A matplotlib figure as PNG, written atomically."""
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", bbox_inches="tight")


def write_classes_tif(path: Path, classes: np.ndarray, geometry: GridGeometry, colors: dict[int, str]) -> None:
    """uint8 cloud-optimised GeoTIFF of the class layer with a color table (class id -> color) and nodata 255
    (unobserved); overviews take the most frequent observed class."""
    profile = {"dtype": "uint8", "crs": map_crs(), "transform": map_transform(geometry), "nodata": CLASSES_NODATA}
    cmap = {i: (0, 0, 0, 0) for i in range(256)}
    cmap.update({cid: (*hex_rgb(c), 255) for cid, c in colors.items()})
    names = {f"CLASS_{int(c)}": c.name.lower() for c in MAP_CLASSES}

    def describe(dst: Any) -> None:
        dst.write_colormap(1, cmap)
        dst.set_band_description(1, "class")
        dst.update_tags(**_common_tags({**names, f"CLASS_{UNOBSERVED}": "unobserved"}))

    write_cog(path, (classes,), profile, Resampling.mode, describe)


def write_npz(path: Path, emap: ElevationMap, layers: dict[str, np.ndarray], metadata: dict[str, Any]) -> None:
    """Every map layer (rows ordered as in the map: row 0 = smallest y), the geometry and the metadata as JSON."""
    g = emap.geometry
    arrays = {
        "height": emap.height,
        "variance": emap.variance,
        "count": emap.count,
        "class_evidence": emap.class_evidence,
        **layers,
        "resolution": np.float64(g.resolution),
        "origin_xy": np.asarray(g.origin_xy, np.float64),
        "metadata_json": np.asarray(json.dumps(json_safe(metadata), default=str)),
    }
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        np.savez_compressed(f, **arrays)


DENSE_FILE = "map.npz"
OUTPUT_FILES = (
    "map.tif",
    "classes.tif",
    "map.npz",
    "height.png",
    "semantic.png",
    "profile.png",
    "traversability.tif",
    "traversability.png",
    "map.mcap",
    "navigation.pgm",
    "navigation.yaml",
    "timing.json",
    "report.json",
)
"""The files of a run that writes the dense map.npz (one that writes map_tiles.npz has it in map.npz's place)."""


def choose_map_file(cfg: OutputsConfig, geometry: GridGeometry) -> str:
    """The map file a run writes: map.npz or map_tiles.npz, by ``cfg.map_file`` and, for ``auto``, the size of the
    dense box (``cfg.dense_max_cells``)."""
    if cfg.map_file == "auto":
        return DENSE_FILE if geometry.rows * geometry.cols <= cfg.dense_max_cells else TILES_FILE
    return DENSE_FILE if cfg.map_file == "dense" else TILES_FILE


def output_files(map_file: str = DENSE_FILE) -> tuple[str, ...]:
    """The files of a run that writes ``map_file`` (map.npz or map_tiles.npz)."""
    return tuple(map_file if name == DENSE_FILE else name for name in OUTPUT_FILES)


def export_outputs(
    out_dir: Path,
    result: RunResult,
    classes: np.ndarray,
    *,
    colors: dict[str, str],
    config: dict[str, Any],
    report: dict[str, Any],
    timing: dict[str, Any],
    terrain: Terrain,
    inpainting: Inpainting,
    ground_truth: tuple[np.ndarray, np.ndarray] | None = None,
    map_file: str = DENSE_FILE,
) -> list[Path]:
    """Write every build-map output into ``out_dir`` (see output_files); ``terrain`` and ``inpainting`` are the
    traversability and inpainted layers; ``ground_truth`` is the GT height and class grids resampled to the map
    grid, when the session has them; ``map_file`` is map.npz or map_tiles.npz (choose_map_file). Returns the
    paths written."""
    emap = result.emap
    g = emap.geometry
    paths = {name: out_dir / name for name in output_files(map_file)}
    tags = {"CONFIG": json.dumps(config, default=str), "FRAMES_MAPPED": str(result.frames_mapped)}
    write_map_tif(paths["map.tif"], emap, tags)
    write_classes_tif(paths["classes.tif"], classes, g, class_colors(colors))
    extra = terrain_layers(terrain, inpainting, classes)
    terrain_bands = tuple((name, unit, extra[name]) for name, unit in TERRAIN_BANDS)
    write_float_bands(paths["traversability.tif"], terrain_bands, g, tags)
    class_ok = traversable(classes)
    layers = {
        "classes": classes,
        "traversable": terrain.traversable,
        "traversable_class": class_ok,
        "traversable_geometry": terrain.geometric,
        **{name: extra[name] for name in ("elevation_inpainted", "slope", "step", "roughness")},
        "inpainted": inpainting.inpainted,
    }
    scene: dict[str, np.ndarray] = {}
    if ground_truth is not None:
        scene["ground_truth_height"], scene["ground_truth_classes"] = ground_truth
    metadata = {"config": config, "report": report}
    if map_file == DENSE_FILE:
        write_npz(paths[DENSE_FILE], emap, {**layers, "trajectory": result.trajectory, **scene}, metadata)
    else:
        extras = {"trajectory": result.trajectory}
        write_map_tiles(paths[TILES_FILE], result.tiles, g, layers, scene=scene, extras=extras, metadata=metadata)
    path_xy = result.trajectory[:, :2]
    save_png(paths["height.png"], height_figure(emap, path_xy))
    save_png(paths["semantic.png"], semantic_figure(classes, g, colors, path_xy))
    start, end = profile_line(path_xy, result.view_xy)
    gt_height = None if ground_truth is None else ground_truth[0]
    save_png(paths["profile.png"], profile_figure(emap, start, end, gt_height))
    save_png(paths["traversability.png"], traversability_figure(terrain, classes, class_ok, g, path_xy))
    write_nav_map(paths["navigation.pgm"], terrain.traversable, classes != UNOBSERVED, g)
    write_map_mcap(paths["map.mcap"], result, classes, extra, class_palette(colors))
    profile = {"start_xy": start.tolist(), "end_xy": end.tolist()}
    write_json(paths["timing.json"], timing)
    written = list(paths)  # names in the folder: it is written aside and renamed into place (atomic.output_set)
    write_json(paths["report.json"], {**report, "profile_line": profile, "outputs": written})
    return list(paths.values())
