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


_CHAR = {
    "g": SemanticClass.GROUND, "s": SemanticClass.STAIRS, "P": SemanticClass.PERSON, "D": SemanticClass.DOOR,
    "o": SemanticClass.BACKGROUND,
}  # fmt: skip


def _drawn(rows: list[str], resolution: float) -> ElevationMap:
    """A map whose cells hold all their evidence in the class drawn at them (' ': unobserved)."""
    emap = ElevationMap(GridGeometry(rows=len(rows), cols=len(rows[0]), resolution=resolution, origin_xy=(0.0, 0.0)))
    for i, row in enumerate(rows):
        for j, ch in enumerate(row):
            if ch != " ":
                emap.class_evidence[i, j, _CHAR[ch]] = 1.0
    return emap


def _text(classes: np.ndarray) -> list[str]:
    back = {int(v): k for k, v in _CHAR.items() if k != "o"} | {SemanticClass.OBSTACLE: "o", UNOBSERVED: " "}
    return ["".join(back[int(c)] for c in row) for row in classes]


def test_dynamic_closing_gives_the_floor_in_a_narrow_gap_between_a_person_s_cells_to_the_person() -> None:
    """Each case in its own row, 5 rows from the next so that a 5x5 closing cannot join them: gaps of 4 and 5 floor
    cells, of 1 stairs cell, and gaps of wall, door and unobserved cells between person cells; the first and last
    rows lie along the map's top and bottom edges, the last row's gaps along its left and right edges."""
    p = SemanticClass.PERSON
    cases = ["gPggggPgPgggggPg".ljust(29, "g"), "gPsPgggggPoPgggggPDPgggggP Pg", "PggPgggggggggggggggggggggPggP"]
    drawn = cases[0:1] + ["g" * 29] * 5 + cases[1:2] + ["g" * 29] * 5 + cases[2:3]
    emap = _drawn(drawn, 0.02)
    closed = _text(emap.classes(0.8, dynamic=[p], dynamic_closing=0.04))
    assert closed[0] == "gPPPPPPPPgggggPg".ljust(29, "g")  # 4 cells (8 cm) and 1 filled, 5 not
    assert closed[6] == "gPPPgggggPoPgggggPDPgggggP Pg"  # stairs filled; wall, door and unobserved kept
    assert closed[12] == "PPPPgggggggggggggggggggggPPPP"
    assert all(row == "g" * 29 for i, row in enumerate(closed) if i % 6)  # the closing adds nothing beside a row
    assert _text(emap.classes(0.8, dynamic=[p])) == drawn
    assert _text(emap.classes(0.8, dynamic=[], dynamic_closing=0.04)) == drawn
    assert _text(emap.classes(0.8, dynamic=[p], dynamic_closing=0.03)) == closed  # 1.5 cells: to the nearest, 2
    assert _text(emap.classes(0.8, dynamic=[p], dynamic_closing=0.029))[0] == "gPggggPPPgggggPg".ljust(29, "g")
    coarse = _text(_drawn(drawn, 0.05).classes(0.8, dynamic=[p], dynamic_closing=0.04))
    assert coarse[0] == "gPggggPPPgggggPg".ljust(29, "g") and coarse[6] == closed[6]  # 0.8 cells -> 1: gaps <= 2
    assert _drawn(drawn, 0.1).classes(0.8, dynamic=[p], dynamic_closing=0.04).tolist() == (
        _drawn(drawn, 0.1).classes(0.8).tolist()
    )  # 0.4 cells -> 0: no closing


def test_dynamic_share_decides_from_the_evidence_without_a_rounding_tie() -> None:
    """Person 8 / ground 4 / wall 3 is exactly 80% person and walkable: obstacle; with ground 5, 81.25%: person (half
    the evidence). Where the wall is the largest class (dominance 0.3) the cell stays obstacle."""
    emap = _map()
    ev = emap.class_evidence
    ev[0, 0, [SemanticClass.PERSON, SemanticClass.GROUND, SemanticClass.BACKGROUND]] = [8, 4, 3]
    ev[0, 1, [SemanticClass.PERSON, SemanticClass.GROUND, SemanticClass.BACKGROUND]] = [8, 5, 3]
    ev[0, 2, [SemanticClass.BACKGROUND, SemanticClass.PERSON, SemanticClass.GROUND]] = [9, 7, 4]
    p, o = SemanticClass.PERSON, SemanticClass.OBSTACLE
    assert emap.classes(0.8, dynamic=[p], dynamic_share=0.5).tolist()[0][:3] == [o, p, o]
    assert emap.classes(0.3, dynamic=[p], dynamic_share=0.3).tolist()[0][2] == o
