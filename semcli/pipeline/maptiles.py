"""map_tiles.npz: the map as its tiles only (the per-tile map file), and the loader that reads it back.

The file holds the map's allocated tiles (tiles.TiledMap's pool: height, variance, count, class evidence) and the
derived layers (classes, traversability, terrain, ground truth where known) cut into the same tiles, so its size
and the memory it loads into follow the observed area, not the bounding box that map.npz stores. Tile (tr, tc)
holds the map cells (row, col) = (tr·tile + i, tc·tile + j), i, j < tile, where cell (row, col) covers
x in [x0 + col·res, x0 + (col+1)·res), y in [y0 + row·res, ...) from ``origin_xy`` (x0, y0): row 0 is the
smallest y, as in map.npz. Cells outside the stored tiles hold each layer's fill (``layer_fill``: nan, 0, False
or 255 = unobserved class). ``box`` (row0, col0, rows, cols) is the dense view the run exported (map.npz's
extent), the default window of :meth:`MapTiles.dense`.

Keys: format, format_version, resolution, origin_xy, tile_size, map_frame, class_names (class id order), box,
tiles (n, 2) int64 tile (row, col), layer_names, layer_fill, one (n, tile, tile[, k]) array per layer name,
extra_names with one array each (the camera trajectory), metadata_json (config and report).
"""

from __future__ import annotations

import json
import zipfile
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from semcli.atomic import atomic_path, json_safe
from semcli.classes import UNOBSERVED, SemanticClass
from semcli.errors import InputError
from semcli.pipeline.grid import GridGeometry
from semcli.pipeline.tiles import TiledMap
from semcli.session.topics import MAP_FRAME

TILES_FILE = "map_tiles.npz"
FORMAT = "semcli.map_tiles"
FORMAT_VERSION = 1
POOL_MAP_LAYERS = ("height", "variance", "count", "class_evidence")
"""The layers taken from the tile pool (the fused map itself)."""
CHUNK_TILES = 4096
"""Tiles scattered or gathered at a time (index arrays of ~1 M cells at 16-cell tiles)."""
Window = tuple[int, int, int, int]
"""(row0, col0, rows, cols) in the map's cells."""


def fill_value(name: str, dtype: np.dtype) -> float:
    """What a layer holds outside the stored tiles: 0 evidence and counts, False, 255 (unobserved class), nan."""
    if name == "class_evidence" or dtype.kind == "b" or (dtype.kind in "iu" and dtype != np.uint8):
        return 0.0
    return float(UNOBSERVED) if dtype == np.uint8 else float("nan")


def _axis(keys: np.ndarray, tile: int, start: int, size: int) -> tuple[np.ndarray, np.ndarray]:
    """(k, tile) cell index along one axis of each tile's cells relative to ``start``, and which lie in [0, size)."""
    idx = keys[:, None] * tile + np.arange(tile) - start
    return idx, (idx >= 0) & (idx < size)


def _cells(keys: np.ndarray, tile: int, window: Window) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For tiles ``keys`` (k, 2): which of their (k, tile, tile) cells lie in ``window``, and those cells' row
    and column in the window."""
    r, r_ok = _axis(keys[:, 0], tile, window[0], window[2])
    c, c_ok = _axis(keys[:, 1], tile, window[1], window[3])
    inside = r_ok[:, :, None] & c_ok[:, None, :]
    return (
        inside,
        np.broadcast_to(r[:, :, None], inside.shape)[inside],
        np.broadcast_to(c[:, None, :], inside.shape)[inside],
    )


def gather(dense: np.ndarray, window: Window, keys: np.ndarray, tile: int, fill: float) -> np.ndarray:
    """The (k, tile, tile[, ...]) tiles ``keys`` of a layer given densely over ``window`` (``fill`` outside it)."""
    out = np.full((len(keys), tile, tile, *dense.shape[2:]), fill, dense.dtype)
    for s in range(0, len(keys), CHUNK_TILES):
        inside, rows, cols = _cells(keys[s : s + CHUNK_TILES], tile, window)
        out[s : s + CHUNK_TILES][inside] = dense[rows, cols]
    return out


def scatter(tiles: np.ndarray, keys: np.ndarray, tile: int, window: Window, fill: float) -> np.ndarray:
    """A layer's tiles (k, tile, tile[, ...]) placed densely over ``window`` (``fill`` elsewhere)."""
    r0, c0, rows, cols = window
    out = np.full((rows, cols, *tiles.shape[3:]), fill, tiles.dtype)
    meets = (keys[:, 0] * tile < r0 + rows) & ((keys[:, 0] + 1) * tile > r0)
    meets &= (keys[:, 1] * tile < c0 + cols) & ((keys[:, 1] + 1) * tile > c0)
    idx = np.flatnonzero(meets)
    for s in range(0, len(idx), CHUNK_TILES):
        part = idx[s : s + CHUNK_TILES]
        inside, r, c = _cells(keys[part], tile, window)
        out[r, c] = tiles[part][inside]
    return out


def box_window(geometry: GridGeometry, origin_xy: tuple[float, float]) -> Window:
    """A dense grid's extent as a window of the cells of the map whose cell (0, 0) is at ``origin_xy``."""
    row0 = round((geometry.origin_xy[1] - origin_xy[1]) / geometry.resolution)
    col0 = round((geometry.origin_xy[0] - origin_xy[0]) / geometry.resolution)
    return row0, col0, geometry.rows, geometry.cols


def _data_tiles(layers: dict[str, np.ndarray], window: Window, tile: int) -> np.ndarray:
    """(k, 2) tiles holding a cell where some dense layer differs from its fill (an inpainted hole, say)."""
    held = np.zeros(window[2:], bool)
    for name, layer in layers.items():
        fill = fill_value(name, layer.dtype)
        differs = ~np.isnan(layer) if np.isnan(fill) else layer != np.asarray(fill).astype(layer.dtype)
        held |= differs.reshape(*window[2:], -1).any(axis=2)
    rows, cols = np.nonzero(held)
    keys = np.stack([(rows + window[0]) // tile, (cols + window[1]) // tile], axis=1)
    return np.unique(keys, axis=0).astype(np.int64)


def write_map_tiles(
    path: Path,
    tmap: TiledMap,
    geometry: GridGeometry,
    layers: dict[str, np.ndarray],
    *,
    scene: dict[str, np.ndarray],
    extras: dict[str, np.ndarray],
    metadata: dict[str, Any],
    frame: str = MAP_FRAME,
) -> int:
    """Write map_tiles.npz atomically: ``tmap``'s allocated tiles, the dense ``layers`` over ``geometry`` (the run's
    dense view) cut into tiles, and ``extras`` (non-grid arrays). A tile the pool lacks but a layer has data in is
    stored too (unobserved in the fused layers), so that the file's dense view of the box is the run's. ``scene``
    layers (the ground truth, which covers the scene rather than the map) are kept on those tiles only. Returns
    the number of tiles written."""
    t, window = tmap.tile, box_window(geometry, tmap.origin_xy)
    allocated = tmap.tiles[: tmap.n_tiles]
    extra = _data_tiles(layers, window, t)
    if len(extra):
        known = set(map(tuple, allocated.tolist()))
        extra = extra[[tuple(k) not in known for k in extra.tolist()]]
    keys = np.concatenate([allocated, extra.reshape(-1, 2)]).astype(np.int64)
    arrays: dict[str, np.ndarray] = {}
    for name in POOL_MAP_LAYERS:
        pool = getattr(tmap, name)[: tmap.n_tiles]
        missing = np.full((len(extra), *pool.shape[1:]), fill_value(name, pool.dtype), pool.dtype)
        arrays[name] = np.concatenate([pool, missing])
    for name, layer in {**layers, **scene}.items():
        arrays[name] = gather(layer, window, keys, t, fill_value(name, layer.dtype))
    names = list(arrays)
    meta = {
        "format": np.asarray(FORMAT),
        "format_version": np.int64(FORMAT_VERSION),
        "resolution": np.float64(tmap.resolution),
        "origin_xy": np.asarray(tmap.origin_xy, np.float64),
        "tile_size": np.int64(t),
        "map_frame": np.asarray(frame),
        "class_names": np.asarray([c.name.lower() for c in SemanticClass]),
        "box": np.asarray(window, np.int64),
        "tiles": keys,
        "layer_names": np.asarray(names),
        "layer_fill": np.asarray([fill_value(n, arrays[n].dtype) for n in names], np.float64),
        "extra_names": np.asarray(list(extras), dtype=str),
        "metadata_json": np.asarray(json.dumps(json_safe(metadata), default=str)),
    }
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        np.savez_compressed(f, **meta, **arrays, **extras)
    return len(keys)


@dataclass(frozen=True)
class MapTiles:
    """A map_tiles.npz read back: the map's tiles and what places them, with dense views of any window."""

    resolution: float
    origin_xy: tuple[float, float]
    tile: int
    frame: str
    class_names: tuple[str, ...]
    box: Window
    """The run's dense view (map.npz's extent) in the map's cells."""
    keys: np.ndarray
    """(n, 2) int64 tile (row, col) of each stored tile."""
    layers: dict[str, np.ndarray]
    """Layer name -> (n, tile, tile[, k]) per stored tile."""
    fill: dict[str, float]
    extras: dict[str, np.ndarray]
    metadata: dict[str, Any]

    def geometry(self, window: Window | None = None) -> GridGeometry:
        """The dense grid of ``window`` (default: the run's box)."""
        r0, c0, rows, cols = self.box if window is None else window
        res, (x0, y0) = self.resolution, self.origin_xy
        return GridGeometry(rows, cols, res, (x0 + c0 * res, y0 + r0 * res))

    def window(self, x0: float, y0: float, x1: float, y1: float) -> Window:
        """The cells that the map-frame rectangle x0..x1, y0..y1 (m) overlaps."""
        res, (ox, oy) = self.resolution, self.origin_xy
        c0, r0 = int(np.floor((x0 - ox) / res)), int(np.floor((y0 - oy) / res))
        c1, r1 = int(np.ceil((x1 - ox) / res)), int(np.ceil((y1 - oy) / res))
        return r0, c0, max(r1 - r0, 0), max(c1 - c0, 0)

    def dense(self, window: Window | None = None, names: tuple[str, ...] | None = None) -> dict[str, np.ndarray]:
        """Layers ``names`` (default: all) as (rows, cols[, k]) arrays over ``window`` (default: the run's box),
        row 0 the smallest y; cells outside the stored tiles hold the layer's fill."""
        win = self.box if window is None else window
        chosen = tuple(self.layers) if names is None else names
        return {n: scatter(self.layers[n], self.keys, self.tile, win, self.fill[n]) for n in chosen}


def _key(npz: Any, path: Path, key: str) -> np.ndarray:
    if key not in npz.files:
        raise InputError(f"{path}: key {key!r}: missing (not a complete {TILES_FILE})")
    try:
        return npz[key]
    except (ValueError, OSError, zipfile.BadZipFile, EOFError, zlib.error) as exc:
        raise InputError(f"{path}: key {key!r}: cannot be read ({str(exc).splitlines()[0]})") from exc


def _check(ok: bool, path: Path, key: str, what: str) -> None:
    if not ok:
        raise InputError(f"{path}: key {key!r}: {what}")


def _scalar(npz: Any, path: Path, key: str, kind: str) -> Any:
    value = _key(npz, path, key)
    _check(value.shape == () and value.dtype.kind in kind, path, key, f"expected a scalar of kind {kind!r}")
    return value.item()


def _names(npz: Any, path: Path, key: str) -> tuple[str, ...]:
    value = _key(npz, path, key)
    _check(value.ndim == 1 and value.dtype.kind == "U", path, key, "expected a list of names")
    return tuple(str(v) for v in value)


def load_map_tiles(path: Path) -> MapTiles:
    """Read and validate a map_tiles.npz; a missing, damaged or inconsistent file is a one-line InputError naming
    the file and, where it is one key's fault, the key."""
    if not path.is_file():
        raise InputError(f"{path}: {'is a folder, not a map file' if path.is_dir() else 'map file not found'}")
    try:
        npz = np.load(path, allow_pickle=False)
    except (ValueError, OSError, zipfile.BadZipFile, EOFError, zlib.error) as exc:
        raise InputError(f"{path}: not a {TILES_FILE} (not a NumPy .npz archive)") from exc
    with npz:
        return _read(npz, path)


def _read(npz: Any, path: Path) -> MapTiles:
    """The validated content of an open map_tiles.npz."""
    _check(_scalar(npz, path, "format", "U") == FORMAT, path, "format", f"not {FORMAT!r}")
    version = _scalar(npz, path, "format_version", "iu")
    _check(version == FORMAT_VERSION, path, "format_version", f"{version} (this semcli reads {FORMAT_VERSION})")
    res = float(_scalar(npz, path, "resolution", "f"))
    _check(np.isfinite(res) and res > 0, path, "resolution", f"{res} is not a positive cell size")
    origin = _key(npz, path, "origin_xy")
    _check(origin.shape == (2,) and origin.dtype.kind == "f", path, "origin_xy", "expected 2 floats")
    _check(bool(np.isfinite(origin).all()), path, "origin_xy", "not finite")
    t = int(_scalar(npz, path, "tile_size", "iu"))
    _check(t >= 1 and t & (t - 1) == 0, path, "tile_size", f"{t} is not a power of two")
    box = _key(npz, path, "box")
    _check(box.shape == (4,) and box.dtype.kind == "i" and bool((box[2:] >= 0).all()), path, "box", "expected 4 ints")
    keys = _key(npz, path, "tiles")
    _check(keys.ndim == 2 and keys.shape[1] == 2 and keys.dtype.kind == "i", path, "tiles", "expected (n, 2) ints")
    _check(len(np.unique(keys, axis=0)) == len(keys), path, "tiles", "a tile is listed twice")
    classes = _names(npz, path, "class_names")
    names = _names(npz, path, "layer_names")
    fills = _key(npz, path, "layer_fill")
    _check(fills.shape == (len(names),), path, "layer_fill", f"expected one fill per layer ({len(names)})")
    for name in POOL_MAP_LAYERS:
        _check(name in names, path, "layer_names", f"lacks {name!r}")
    layers: dict[str, np.ndarray] = {}
    for name in names:
        layer = _key(npz, path, name)
        _check(layer.shape[:3] == (len(keys), t, t), path, name, f"expected ({len(keys)}, {t}, {t}) tiles")
        layers[name] = layer
    evidence = layers["class_evidence"].shape
    _check(len(evidence) == 4 and evidence[3] == len(classes), path, "class_evidence", "not one layer per class")
    extras = {name: _key(npz, path, name) for name in _names(npz, path, "extra_names")}
    try:
        metadata = json.loads(str(_scalar(npz, path, "metadata_json", "U")))
    except json.JSONDecodeError as exc:
        raise InputError(f"{path}: key 'metadata_json': not JSON ({exc.msg})") from exc
    return MapTiles(
        resolution=res,
        origin_xy=(float(origin[0]), float(origin[1])),
        tile=t,
        frame=str(_scalar(npz, path, "map_frame", "U")),
        class_names=classes,
        box=(int(box[0]), int(box[1]), int(box[2]), int(box[3])),
        keys=keys.astype(np.int64),
        layers=layers,
        fill={n: float(f) for n, f in zip(names, fills, strict=True)},
        extras=extras,
        metadata=metadata,
    )
