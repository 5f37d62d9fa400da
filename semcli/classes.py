"""Semantic class ids shared by segmentation, synthetic ground truth and the map.

Segmentation predicts the four object classes (ids 1-4, 0 is background). The map adds OBSTACLE for
cells whose observations are mixed (other than ground/stairs mixtures, with fusion.merge_walkable, or a person over
walkable evidence, with fusion.dynamic_share) or unlabelled (walls, loose objects): unknown surfaces are unsafe.
"""

from enum import IntEnum


class SemanticClass(IntEnum):
    """Pixel / point / cell class id."""

    BACKGROUND = 0
    GROUND = 1
    STAIRS = 2
    PERSON = 3
    DOOR = 4
    OBSTACLE = 5


UNOBSERVED = 255
"""Map class value of a cell that received no observation."""

SEGMENTATION_CLASSES: tuple[str, ...] = ("ground", "stairs", "person", "door")
"""Category names of the segmentation data sets, in id order (COCO category id = index + 1)."""

MAP_CLASSES: tuple[SemanticClass, ...] = (
    SemanticClass.GROUND,
    SemanticClass.STAIRS,
    SemanticClass.PERSON,
    SemanticClass.DOOR,
    SemanticClass.OBSTACLE,
)
TRAVERSABLE: frozenset[SemanticClass] = frozenset({SemanticClass.GROUND, SemanticClass.STAIRS})
NUM_CLASSES = len(SemanticClass)
