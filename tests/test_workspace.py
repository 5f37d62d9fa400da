"""The reusable stage workspace: buffers are reused, grown when needed, and a run through one workspace maps
analytic scenes exactly while its memory stays that of one frame and one map."""

from __future__ import annotations

import numpy as np
from map_scenes import DenseView, StepScene, assert_exact_step_map

from semcli.config import FusionConfig, SensorConfig
from semcli.pipeline.cloud import semantic_cloud
from semcli.pipeline.fusion import fuse
from semcli.pipeline.grid import GridGeometry
from semcli.pipeline.height import compute_heights
from semcli.pipeline.workspace import Workspace


def test_array_reuses_grows_and_fills_only_new_buffers() -> None:
    ws = Workspace()
    a = ws.array("a", (2, 5), np.int32, fill=-1)
    assert a.shape == (2, 5) and np.all(a == -1)
    a[0, 0] = 7
    b = ws.array("a", (3,), np.int32, fill=-1)  # smaller: the same memory, content kept
    assert np.shares_memory(a, b) and b[0] == 7
    c = ws.array("a", (20,), np.int32, fill=-1)  # larger: a new, filled buffer
    assert not np.shares_memory(a, c) and np.all(c == -1)
    d = ws.array("a", (20,), np.float32)  # another dtype: a new buffer
    assert d.dtype == np.float32 and ws.nbytes == d.nbytes


def test_records_keep_their_rows_as_they_grow() -> None:
    ws = Workspace()
    for rows in range(1, 10):
        rec = ws.records("r", rows, (3,), np.int64)
        rec[rows - 1] = rows  # the newest row; the earlier ones must still hold theirs
        np.testing.assert_array_equal(rec, np.repeat(np.arange(1, rows + 1)[:, None], 3, axis=1))
    assert ws.nbytes == 16 * 3 * 8  # doubled 1 -> 2 -> 4 -> 8 -> 16 rows


def test_frames_through_one_workspace_map_the_step_exactly_with_constant_memory() -> None:
    scenes = [
        StepScene(camera_height=1.0, pitch=0.6, step_x=2.0, step_height=0.15),
        StepScene(camera_height=1.3, pitch=0.8, step_x=2.0, step_height=0.15),  # another view: other point counts
    ]
    frames = [s.frame() for s in scenes]
    emap = DenseView(GridGeometry(rows=100, cols=120, resolution=0.05, origin_xy=(0.0, -2.5)))
    ws = Workspace()
    sizes = []
    for k in range(6):
        frame = frames[k % 2]
        cloud = semantic_cloud(frame, frame.ground_truth.class_image, max_depth=8.0, workspace=ws)
        meas = compute_heights(cloud, frame.pose, np.zeros((3, 3)), SensorConfig(), frame.depth_to_color, ws)
        fuse(emap.tiles, meas, FusionConfig(), workspace=ws)
        sizes.append(ws.nbytes)
        slot = emap.tiles.slot[: emap.tiles.n_tiles]
        assert np.all(slot == -1)  # the kernels leave the cell slots as they found them
    assert sizes[2:] == [sizes[1]] * 4  # grown to the larger frame once, then reused
    assert_exact_step_map(emap, scenes[0])
