"""map_tiles.npz: a fused map with two clusters 50 m apart written per tile reads back as the tiled map's dense
view (every layer, bit for bit), any window of it matches that view, it loads into a small fraction of map.npz's
memory; damaged files are one-line errors naming the file and key; build-map picks the file by the box size."""

from __future__ import annotations

import json
import shutil
import zipfile
from pathlib import Path

import numpy as np
import pytest
from rich.console import Console
from source_fixtures import semcli_exit
from synth_sessions import small_session

from semcli.classes import NUM_CLASSES, UNOBSERVED, SemanticClass
from semcli.config import FusionConfig, OutputsConfig
from semcli.errors import InputError
from semcli.pipeline.export import DENSE_FILE, choose_map_file, output_files, write_npz
from semcli.pipeline.fusion import fuse
from semcli.pipeline.grid import GridGeometry, traversable
from semcli.pipeline.height import HeightMeasurements
from semcli.pipeline.maptiles import TILES_FILE, load_map_tiles, write_map_tiles
from semcli.pipeline.report import summary_table
from semcli.pipeline.tiles import TiledMap

RES = 0.05
CLUSTERS = ((0.0, 0.0), (40.0, 30.0))
"""Two observed discs 50 m apart: the dense box (45 x 35 m) is 99% unobserved."""
FUSED = ("height", "variance", "count", "class_evidence")


def _extent(g: GridGeometry) -> tuple[float, float, float, float]:
    x0, y0 = g.origin_xy
    return x0, x0 + g.cols * g.resolution, y0, y0 + g.rows * g.resolution


def _two_clusters() -> TiledMap:
    """Three frames of points fused into each 1.5 m disc: a sloped floor with a 15 cm step, random labels."""
    rng = np.random.default_rng(1)
    tmap = TiledMap(RES, (0.0, 0.0))
    for cx, cy in CLUSTERS:
        for _ in range(3):
            n = 20000
            r, a = 1.5 * np.sqrt(rng.uniform(0, 1, n)), rng.uniform(0, 2 * np.pi, n)
            x, y = cx + r * np.cos(a), cy + r * np.sin(a)
            h = 0.05 * (x - cx) + np.where(x > cx, 0.15, 0.0) + rng.normal(0, 0.01, n)
            f32 = [np.asarray(v, np.float32) for v in (x, y, h, rng.uniform(1e-5, 1e-3, n))]
            labels = rng.integers(0, NUM_CLASSES, n).astype(np.uint8)
            meas = HeightMeasurements(*f32, labels, np.array([cx, cy, 1.0]), np.diag([1e-4, 1e-5, 1e-5]))
            fuse(tmap, meas, FusionConfig())
    return tmap


@pytest.fixture(scope="module")
def written(tmp_path_factory: pytest.TempPathFactory) -> tuple[TiledMap, dict[str, np.ndarray], Path]:
    """The two-cluster map, its derived layers on the dense view, and map_tiles.npz and map.npz written of them."""
    tmap = _two_clusters()
    view = tmap.dense()
    classes = view.classes(0.8)
    layers = {"classes": classes, "traversable_class": traversable(classes)}
    folder = tmp_path_factory.mktemp("tiles")
    trajectory = np.array([[0.0, 0.0, 1.0], [40.0, 30.0, 1.0]])
    meta = {"report": {"frames": 6}}
    write_map_tiles(
        folder / TILES_FILE, tmap, view.geometry, layers, scene={}, extras={"trajectory": trajectory}, metadata=meta
    )
    write_npz(folder / DENSE_FILE, view, {**layers, "trajectory": trajectory}, meta)
    return tmap, layers, folder


def test_the_file_reads_back_as_the_dense_view(written: tuple[TiledMap, dict[str, np.ndarray], Path]) -> None:
    tmap, layers, folder = written
    view = tmap.dense()
    loaded = load_map_tiles(folder / TILES_FILE)
    assert loaded.geometry() == view.geometry  # the same box, origin to the last bit
    dense = loaded.dense()
    for name in FUSED:
        assert dense[name].dtype == getattr(view, name).dtype
        np.testing.assert_array_equal(dense[name], getattr(view, name))  # nan where nan
    for name, layer in layers.items():
        assert dense[name].dtype == layer.dtype
        np.testing.assert_array_equal(dense[name], layer)
    assert len(loaded.keys) == tmap.n_tiles and loaded.tile == 16
    assert loaded.class_names == ("background", "ground", "stairs", "person", "door", "obstacle")
    assert (loaded.frame, loaded.metadata) == ("map", {"report": {"frames": 6}})
    np.testing.assert_array_equal(loaded.extras["trajectory"], [[0.0, 0.0, 1.0], [40.0, 30.0, 1.0]])
    observed = np.count_nonzero(view.count)
    assert observed == tmap.observed_cells() > 4000 and observed < 0.02 * view.count.size


def test_a_window_is_the_dense_view_cut_or_padded(written: tuple[TiledMap, dict[str, np.ndarray], Path]) -> None:
    """A window across the second cluster's edge and beyond the box: the view's cells, unobserved outside."""
    tmap, _, folder = written
    view = tmap.dense()
    loaded = load_map_tiles(folder / TILES_FILE)
    r0, c0 = loaded.box[:2]
    x_edge, y_edge = CLUSTERS[1][0] + 1.0, CLUSTERS[1][1] - 0.7
    window = loaded.window(x_edge + 0.01, y_edge + 0.01, x_edge + 2.99, y_edge + 1.99)
    assert window[2:] == (40, 60)  # the cells of the rectangle, its corners inside its first and last cells
    assert loaded.window(40.0, 30.0, 41.0, 30.5) == (600, 800, 10, 20)  # edges on cell borders: no extra cell
    x0, x1, y0, y1 = _extent(loaded.geometry(window))
    assert (x0, y0) == pytest.approx((x_edge, y_edge)) and (x1, y1) == pytest.approx((x_edge + 3.0, y_edge + 2.0))
    beyond = (r0 - 7, c0 - 5, 30, 20)  # the box's lower-left corner, from outside it
    for win in (window, beyond):
        got = loaded.dense(win, names=("height", "count"))
        padded = np.pad(view.height, ((100, 100), (100, 100)), constant_values=np.nan)
        counts = np.pad(view.count, ((100, 100), (100, 100)))
        cut = np.s_[win[0] - r0 + 100 : win[0] - r0 + 100 + win[2], win[1] - c0 + 100 : win[1] - c0 + 100 + win[3]]
        np.testing.assert_array_equal(got["height"], padded[cut])
        np.testing.assert_array_equal(got["count"], counts[cut])
    assert np.count_nonzero(loaded.dense(window, names=("count",))["count"]) > 200  # the cluster is in it


def test_the_file_loads_into_a_fraction_of_map_npz(written: tuple[TiledMap, dict[str, np.ndarray], Path]) -> None:
    """np.load hands back whole arrays: map.npz's cover the box, map_tiles.npz's the observed tiles only."""
    _, _, folder = written
    loaded_bytes = {}
    for name in (TILES_FILE, DENSE_FILE):
        with np.load(folder / name) as npz:
            loaded_bytes[name] = sum(npz[key].nbytes for key in npz.files)
    assert loaded_bytes[TILES_FILE] * 50 < loaded_bytes[DENSE_FILE]
    assert (folder / TILES_FILE).stat().st_size < (folder / DENSE_FILE).stat().st_size


def test_data_outside_the_allocated_tiles_is_kept_and_ground_truth_is_cut(tmp_path: Path) -> None:
    """An inpainted cell in a tile the pool lacks adds that tile (unobserved in the fused layers); scene layers
    (ground truth) are kept on the file's tiles only."""
    tmap = TiledMap(0.1, (0.0, 0.0), 8)
    x = np.array([0.05, 0.15], np.float32)
    meas = HeightMeasurements(x, x, np.zeros(2, np.float32), np.full(2, 1e-4, np.float32), np.ones(2, np.uint8))
    fuse(tmap, meas, FusionConfig())
    geo = GridGeometry(24, 24, 0.1, (-0.8, -0.8))  # tiles -1..1 each way
    inpainted = np.zeros((24, 24), bool)
    inpainted[20, 3] = True  # cell (12, -5): tile (1, -1)
    truth = np.zeros((24, 24), np.float32)
    path = tmp_path / TILES_FILE
    n = write_map_tiles(path, tmap, geo, {"inpainted": inpainted}, scene={"gt": truth}, extras={}, metadata={})
    loaded = load_map_tiles(path)
    assert n == 2 and sorted(map(tuple, loaded.keys.tolist())) == [(0, 0), (1, -1)]
    dense = loaded.dense(loaded.box)
    np.testing.assert_array_equal(dense["inpainted"], inpainted)
    assert np.count_nonzero(dense["count"]) == 2 and np.isnan(dense["height"][16:, :8]).all()
    on_tiles = np.zeros((24, 24), bool)
    on_tiles[8:16, 8:16] = on_tiles[16:24, 0:8] = True
    np.testing.assert_array_equal(np.isfinite(dense["gt"]), on_tiles)


def _rewrite(src: Path, dst: Path, **changes: np.ndarray | None) -> Path:
    """A copy of the npz ``src`` with keys replaced (None: removed)."""
    with np.load(src) as npz:
        arrays = {k: npz[k] for k in npz.files}
    for key, value in changes.items():
        if value is None:
            arrays.pop(key)
        else:
            arrays[key] = value
    np.savez_compressed(dst, **arrays)
    return dst


@pytest.mark.parametrize(
    ("changes", "expected"),
    [
        ({"tiles": None}, "key 'tiles': missing"),
        ({"format": np.asarray("something.else")}, "key 'format': not 'semcli.map_tiles'"),
        ({"format_version": np.int64(7)}, "key 'format_version': 7 (this semcli reads 1)"),
        ({"resolution": np.float64(-1.0)}, "key 'resolution': -1.0 is not a positive cell size"),
        ({"origin_xy": np.array([0.0, np.nan])}, "key 'origin_xy': not finite"),
        ({"tile_size": np.int64(12)}, "key 'tile_size': 12 is not a power of two"),
        ({"height": np.zeros((3, 16, 16), np.float32)}, "key 'height': expected ("),
        ({"layer_fill": np.zeros(2)}, "key 'layer_fill': expected one fill per layer"),
        ({"metadata_json": np.asarray("{not json")}, "key 'metadata_json': not JSON"),
    ],
)
def test_a_damaged_file_names_the_file_and_key(
    written: tuple[TiledMap, dict[str, np.ndarray], Path], tmp_path: Path, changes: dict, expected: str
) -> None:
    path = _rewrite(written[2] / TILES_FILE, tmp_path / "bad.npz", **changes)
    with pytest.raises(InputError) as info:
        load_map_tiles(path)
    msg = str(info.value)
    assert msg.startswith(f"{path}: ") and expected in msg and "\n" not in msg


def test_duplicate_tiles_and_files_that_are_no_map(
    written: tuple[TiledMap, dict[str, np.ndarray], Path], tmp_path: Path
) -> None:
    with np.load(written[2] / TILES_FILE) as npz:
        keys = npz["tiles"].copy()
    keys[1] = keys[0]
    with pytest.raises(InputError, match=r"bad\.npz: key 'tiles': a tile is listed twice$"):
        load_map_tiles(_rewrite(written[2] / TILES_FILE, tmp_path / "bad.npz", tiles=keys))
    text = tmp_path / "text.npz"
    text.write_text("hello")
    with pytest.raises(InputError, match=r"text\.npz: not a map_tiles\.npz \(not a NumPy \.npz archive\)$"):
        load_map_tiles(text)
    with pytest.raises(InputError, match=r"nope\.npz: map file not found$"):
        load_map_tiles(tmp_path / "nope.npz")
    cut = tmp_path / "cut.npz"
    with zipfile.ZipFile(written[2] / TILES_FILE) as src, zipfile.ZipFile(cut, "w") as dst:
        for item in src.infolist():
            data = src.read(item)
            dst.writestr(item, data[: len(data) // 2] if item.filename == "height.npy" else data)
    with pytest.raises(InputError, match=r"cut\.npz: key 'height': cannot be read"):
        load_map_tiles(cut)


def test_the_choice_of_map_file() -> None:
    box = GridGeometry(2048, 2048, 0.02, (0.0, 0.0))  # 4,194,304 cells: the default limit, inclusive
    assert choose_map_file(OutputsConfig(), box) == DENSE_FILE
    assert choose_map_file(OutputsConfig(), GridGeometry(2048, 2049, 0.02, (0.0, 0.0))) == TILES_FILE
    assert choose_map_file(OutputsConfig(map_file="tiles"), box) == TILES_FILE
    big = GridGeometry(20000, 20000, 0.02, (0.0, 0.0))
    assert choose_map_file(OutputsConfig(map_file="dense"), big) == DENSE_FILE
    assert output_files(TILES_FILE).count(TILES_FILE) == 1 and DENSE_FILE not in output_files(TILES_FILE)


def test_build_map_writes_the_tile_file_above_the_limit(tmp_path: Path) -> None:
    """A session mapped with a limit below its box writes map_tiles.npz in place of map.npz (replacing an earlier
    dense run's folder), with the same layers as map.npz, and report.json names the file."""
    session = small_session(tmp_path, "s", seed=3, frames=3)
    args = ("build-map", str(session), "--segmenter", "recorded", "--set", "map.resolution=0.04", "-q")
    dense, tiled = tmp_path / "dense", tmp_path / "tiled"
    assert semcli_exit(*args, "--out", str(dense)) == 0
    shutil.copytree(dense, tiled)  # a dense run's folder, which the tile run replaces
    assert semcli_exit(*args, "--out", str(tiled), "--set", "outputs.dense_max_cells=1000") == 0
    assert sorted(p.name for p in tiled.iterdir()) == sorted(output_files(TILES_FILE))
    report = json.loads((tiled / "report.json").read_text())
    assert report["map_file"]["name"] == TILES_FILE and report["map_file"]["choice"] == "auto"
    assert TILES_FILE in report["outputs"] and DENSE_FILE not in report["outputs"]
    console = Console(record=True, width=200)
    console.print(summary_table(report))
    text = console.export_text()
    assert "│ map file " in text and "map_tiles.npz (per tile; map box" in text
    assert json.loads((dense / "report.json").read_text())["map_file"]["name"] == DENSE_FILE
    loaded = load_map_tiles(tiled / TILES_FILE)
    layers = loaded.dense()
    with np.load(dense / DENSE_FILE) as npz:
        assert report["map_file"]["box_cells"] == npz["count"].size > 1000
        map_layers = [k for k in npz.files if npz[k].shape[:2] == npz["count"].shape and "ground_truth" not in k]
        assert set(map_layers) | {"ground_truth_height", "ground_truth_classes"} == set(layers)
        assert len(map_layers) == 13
        for key in map_layers:
            np.testing.assert_array_equal(layers[key], npz[key], err_msg=key)
        np.testing.assert_array_equal(loaded.extras["trajectory"], npz["trajectory"])
        truth = layers["ground_truth_classes"]
        kept = truth != UNOBSERVED
        np.testing.assert_array_equal(truth[kept], npz["ground_truth_classes"][kept])
    assert np.count_nonzero(layers["classes"] == SemanticClass.STAIRS) > 100
