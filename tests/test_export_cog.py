"""Exports that scale: the GeoTIFFs are cloud-optimised (tiled, overviews, GDAL's COG layout) and hold the
layers unchanged; pictures of large maps are drawn from a sampled grid and stay bounded."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import rasterio
from PIL import Image
from rasterio.transform import Affine

from semcli.classes import UNOBSERVED, SemanticClass
from semcli.pipeline.export import save_png, write_classes_tif, write_map_tif
from semcli.pipeline.grid import ElevationMap, GridGeometry
from semcli.pipeline.plots import PICTURE_MAX_CELLS, height_figure, semantic_figure
from semcli.pipeline.terrain_outputs import traversability_figure
from semcli.pipeline.traversability import Terrain

ROWS, COLS, RES, ORIGIN = 700, 530, 0.02, (-3.0, 4.5)
"""Not a multiple of the 256-pixel tile in either direction; overviews at 1/2 (350 x 265) and 1/4 (175 x 133)."""
COLORS = {"ground": "#101010", "stairs": "#2040ff", "person": "#ff0000", "door": "#00ff00", "obstacle": "#ffa500"}


def _map() -> ElevationMap:
    """Heights varying along both axes, a third of the cells unobserved (nan, count 0)."""
    rng = np.random.default_rng(4)
    emap = ElevationMap(GridGeometry(ROWS, COLS, RES, ORIGIN))
    i, j = np.mgrid[0:ROWS, 0:COLS]
    seen = rng.random((ROWS, COLS)) > 0.33
    emap.height[seen] = (0.001 * i + 0.002 * j)[seen]
    emap.variance[seen] = rng.uniform(1e-6, 1e-4, seen.sum())
    emap.count[seen] = rng.integers(1, 50, seen.sum())
    return emap


def _blocks(a: np.ndarray, k: int) -> np.ndarray:
    """(rows/k, cols/k, k*k) blocks of an array whose sides divide by k."""
    r, c = a.shape
    return a.reshape(r // k, k, c // k, k).transpose(0, 2, 1, 3).reshape(r // k, c // k, k * k)


def _assert_cog(ds: rasterio.DatasetReader) -> None:
    assert ds.tags(ns="IMAGE_STRUCTURE").get("LAYOUT") == "COG"  # GDAL's own check of the COG layout
    assert ds.profile["tiled"] and set(ds.block_shapes) == {(256, 256)}
    assert all(ds.overviews(b) == [2, 4] for b in ds.indexes)
    assert (ds.width, ds.height) == (COLS, ROWS)
    assert ds.transform == Affine(RES, 0.0, ORIGIN[0], 0.0, -RES, ORIGIN[1] + ROWS * RES)  # north-up, unchanged
    assert 'LOCAL_CS["map"' in ds.crs.to_wkt()


def test_map_tif_is_a_cog_with_the_layers_and_averaging_overviews(tmp_path: Path) -> None:
    emap = _map()
    path = tmp_path / "map.tif"
    write_map_tif(path, emap, {"FRAMES_MAPPED": "7"})
    assert sorted(p.name for p in tmp_path.iterdir()) == ["map.tif"]  # no scratch file left
    with rasterio.open(path) as ds:
        _assert_cog(ds)
        assert ds.descriptions == ("elevation", "variance", "count") and ds.tags()["FRAMES_MAPPED"] == "7"
        np.testing.assert_array_equal(ds.read(1), np.flipud(emap.height))
        np.testing.assert_array_equal(ds.read(2), np.flipud(emap.variance))
        np.testing.assert_array_equal(ds.read(3), np.flipud(emap.count).astype(np.float32))
        half = ds.read(1, out_shape=(ROWS // 2, COLS // 2))  # served from the first overview
    blocks = _blocks(np.flipud(emap.height).astype(np.float64), 2)
    seen = np.isfinite(blocks).sum(axis=2)
    total = np.nansum(blocks, axis=2)
    expected = np.where(seen > 0, total / np.maximum(seen, 1), np.nan)  # the mean of each block's observed cells
    np.testing.assert_allclose(half, expected, rtol=1e-6, atol=1e-7)


def test_classes_tif_is_a_cog_with_majority_overviews(tmp_path: Path) -> None:
    """Each 2x2 block has one class in three of its cells and another in the fourth; some blocks are unobserved."""
    rng = np.random.default_rng(5)
    major = rng.choice([1, 2, 3, 4, 5], (ROWS // 2, COLS // 2)).astype(np.uint8)
    major[rng.random(major.shape) < 0.2] = UNOBSERVED
    classes = np.repeat(np.repeat(major, 2, axis=0), 2, axis=1)
    classes[::2, ::2] = np.where(major == UNOBSERVED, UNOBSERVED, SemanticClass.OBSTACLE - major + 1)
    path = tmp_path / "classes.tif"
    geometry = GridGeometry(ROWS, COLS, RES, ORIGIN)
    write_classes_tif(path, classes, geometry, {int(c): "#123456" for c in SemanticClass if c})
    with rasterio.open(path) as ds:
        _assert_cog(ds)
        assert ds.nodata == UNOBSERVED and ds.colormap(1)[2] == (0x12, 0x34, 0x56, 255)
        np.testing.assert_array_equal(ds.read(1), np.flipud(classes))
        half = ds.read(1, out_shape=(ROWS // 2, COLS // 2))
    mixed = major != SemanticClass.OBSTACLE - major + 1  # class 3 blocks hold a single class
    np.testing.assert_array_equal(half[np.flipud(mixed)], np.flipud(major)[np.flipud(mixed)])


def test_pictures_of_a_large_map_are_drawn_from_a_sampled_grid() -> None:
    rows, cols = 5 * PICTURE_MAX_CELLS + 1, 300
    emap = ElevationMap(GridGeometry(rows, cols, 0.05, (0.0, 0.0)))
    emap.height[:] = np.arange(rows, dtype=np.float32)[:, None]
    emap.count[:] = 1
    path = np.array([[1.0, 1.0], [10.0, 500.0]])
    image = height_figure(emap, path).axes[0].images[0]
    k = 6  # the smallest stride that fits 10,001 rows into PICTURE_MAX_CELLS
    assert image.get_array().shape == (-(-rows // k), -(-cols // k))
    np.testing.assert_array_equal(image.get_array()[:, 0], np.arange(0, rows, k))
    assert image.get_extent() == [0.0, 50 * k * 0.05, 0.0, 1667 * k * 0.05]
    classes = np.full((rows, cols), SemanticClass.GROUND, np.uint8)
    assert semantic_figure(classes, emap.geometry, COLORS, path).axes[0].images[0].get_array().shape[:2] == (1667, 50)
    small = ElevationMap(GridGeometry(40, 30, 0.05, (0.0, 0.0)))
    assert height_figure(small, path[:1]).axes[0].images[0].get_array().shape == (40, 30)


def test_pictures_of_a_large_sparse_map_stay_bounded(tmp_path: Path) -> None:
    """A 600 m long map with two observed patches at its ends: every picture draws at most PICTURE_MAX_CELLS a
    side (both patches in it) and its PNG stays the size of the figure."""
    rows, cols = 400, 12000
    g = GridGeometry(rows, cols, 0.05, (0.0, 0.0))
    emap = ElevationMap(g)
    seen = np.zeros((rows, cols), bool)
    seen[100:200, 50:250] = seen[150:300, 11700:11950] = True
    emap.height[seen], emap.variance[seen], emap.count[seen] = 0.3, 1e-4, 5
    classes = np.where(seen, SemanticClass.GROUND, UNOBSERVED).astype(np.uint8)
    layer = np.where(seen, 0.1, np.nan).astype(np.float32)
    ground = Terrain(layer, layer, layer, seen, seen)
    path = np.array([[5.0, 7.5], [590.0, 11.0]])
    figures = {
        "height.png": height_figure(emap, path),
        "semantic.png": semantic_figure(classes, g, COLORS, path),
        "traversability.png": traversability_figure(ground, classes, seen, g, path),
    }
    for name, fig in figures.items():
        for image in (im for ax in fig.axes for im in ax.images):
            drawn = np.ma.filled(image.get_array(), np.nan).astype(float)
            assert max(drawn.shape[:2]) <= PICTURE_MAX_CELLS, name
            shown = (drawn != 255).any(axis=2) if drawn.ndim == 3 else np.isfinite(drawn) & (drawn != 0)  # 0: code
            tenth = drawn.shape[1] // 10
            assert shown[:, :tenth].any() and shown[:, -tenth:].any(), name  # both patches
        save_png(tmp_path / name, fig)
        with Image.open(tmp_path / name) as png:
            assert png.width <= 1400 and png.height <= 1200, (name, png.size)
