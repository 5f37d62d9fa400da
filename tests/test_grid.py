"""The class-layer decision rule of the map container, on hand-made evidence."""

from __future__ import annotations

import numpy as np

from semcli.classes import UNOBSERVED, SemanticClass
from semcli.pipeline.grid import ElevationMap, GridGeometry, traversable


def _map() -> ElevationMap:
    return ElevationMap(GridGeometry(rows=1, cols=5, resolution=0.1, origin_xy=(-0.25, 0.0)))


def test_dominance_rule_is_strictly_more_than_80_percent() -> None:
    emap = _map()
    ev = emap.class_evidence
    ev[0, 0, SemanticClass.GROUND] = 9  # 90 % ground
    ev[0, 0, SemanticClass.PERSON] = 1
    ev[0, 1, SemanticClass.STAIRS] = 8  # exactly 80 %: not dominant -> obstacle
    ev[0, 1, SemanticClass.GROUND] = 2
    ev[0, 2, SemanticClass.BACKGROUND] = 10  # unlabelled surface -> obstacle
    ev[0, 3, SemanticClass.DOOR] = 5
    classes = emap.classes(0.8)
    assert classes.tolist() == [
        [SemanticClass.GROUND, SemanticClass.OBSTACLE, SemanticClass.OBSTACLE, SemanticClass.DOOR, UNOBSERVED]
    ]
    assert traversable(classes).tolist() == [[True, False, False, False, False]]


def test_cell_indexing() -> None:
    geo = GridGeometry(rows=4, cols=5, resolution=0.1, origin_xy=(-0.25, 1.0))
    row, col = geo.cell_of(np.array([-0.25, 0.249, -0.2501]), np.array([1.0, 1.399, 1.05]))
    assert row.tolist() == [0, 3, 0]
    assert col.tolist() == [0, 4, -1]
    x, y = geo.cell_centres()
    np.testing.assert_allclose(x, [-0.2, -0.1, 0.0, 0.1, 0.2], atol=1e-12)
    np.testing.assert_allclose(y, [1.05, 1.15, 1.25, 1.35], atol=1e-12)
