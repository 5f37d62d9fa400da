"""Seeded random indoor scenes: floor, a staircase, walls with doors, people (some walking) and loose obstacles.

Map frame: gravity-aligned, z up, floor at z = 0; the staircase climbs along +x. Every triangle carries a
semantic class, an instance id and a material, so ray casting yields exact per-pixel labels.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np

from semcli.classes import SemanticClass
from semcli.synth.mesh import LabelledMesh, box, labelled, merge, pose_matrix, transformed

WALL_HEIGHT = 2.6
DOOR_WIDTH, DOOR_HEIGHT = 0.9, 2.05
WALL_THICKNESS = 0.1
PATH_HALF_WIDTH = 0.8
"""Obstacles and people keep this far (m) from the camera path (the staircase centre line)."""


@dataclass(frozen=True)
class Material:
    """A procedural surface: texture kind, base linear RGB in 0..1 and texture scale (features per metre)."""

    kind: str
    color: tuple[float, float, float]
    scale: float


@dataclass(frozen=True)
class StairsParams:
    """A straight staircase climbing along +x from ``x0``, centred on y = ``y``, followed by a landing."""

    x0: float = 2.5
    y: float = 0.0
    width: float = 1.2
    riser: float = 0.15
    tread: float = 0.30
    steps: int = 8
    landing: float = 1.5

    @property
    def x_top(self) -> float:
        """x where the last tread ends and the landing begins."""
        return self.x0 + self.steps * self.tread


@dataclass(frozen=True)
class Person:
    """A simple articulated body; ``speed`` > 0 makes it walk back and forth along x over ``span`` m."""

    instance: int
    height: float
    x: float
    y: float
    yaw: float
    speed: float = 0.0
    span: float = 0.0
    materials: tuple[int, int, int] = (0, 0, 0)
    """Material indices of the top (torso, arms), the legs and the skin (head)."""

    def placement(self, t: float) -> tuple[float, float, float, float]:
        """(x, y, yaw, gait phase) at time t: a triangle wave along x for walkers."""
        if self.speed <= 0.0 or self.span <= 0.0:
            return self.x, self.y, self.yaw, 0.0
        s = (self.speed * t) % (2.0 * self.span)
        forward = s < self.span
        x = self.x + (s if forward else 2.0 * self.span - s)
        phase = 2.0 * np.pi * self.speed * t / (0.75 * self.height)
        return x, self.y, 0.0 if forward else np.pi, phase


@dataclass(frozen=True)
class Lighting:
    """Directional light (unit vector towards the light), its intensity, ambient level and an RGB tint."""

    direction: tuple[float, float, float]
    intensity: float
    ambient: float
    tint: tuple[float, float, float]


@dataclass
class Scene:
    """Static geometry, the walking people and everything needed to shade them."""

    stairs: StairsParams
    bounds: tuple[float, float, float, float]
    """Room interior (x_min, x_max, y_min, y_max)."""
    static: LabelledMesh
    walkers: list[Person]
    materials: list[Material]
    lighting: Lighting
    landmarks: list[tuple[float, float, float]] = field(default_factory=list)
    """Map points worth looking at (door centres, standing people, the staircase) for varied data set views."""
    params: dict[str, object] = field(default_factory=dict)
    """The parameters that produced the scene (for the session metadata)."""

    def mesh_at(self, t: float) -> LabelledMesh:
        """All triangles at time t (s): the static scene plus the walkers in their current pose."""
        return merge([self.static, *(body_mesh(p, t) for p in self.walkers)])


def body_mesh(p: Person, t: float) -> LabelledMesh:
    """The person's boxes (legs and arms swinging with the gait phase) placed in the map at time t."""
    x, y, yaw, phase = p.placement(t)
    s = p.height / 1.75
    swing = 0.45 * np.sin(phase) if p.speed > 0 else 0.0
    top, legs, skin = p.materials
    cls, inst = int(SemanticClass.PERSON), p.instance
    parts = [
        box([-0.11 * s, -0.2 * s, 0.85 * s], [0.11 * s, 0.2 * s, 1.45 * s], cls, inst, top),
        box([-0.1 * s, -0.09 * s, 1.47 * s], [0.1 * s, 0.09 * s, 1.75 * s], cls, inst, skin),
    ]
    limbs = ((0.1, 0.85, 0.85, 0.14, swing, legs), (-0.1, 0.85, 0.85, 0.14, -swing, legs))
    limbs += ((0.255, 1.42, 0.62, 0.09, -0.7 * swing, top), (-0.255, 1.42, 0.62, 0.09, 0.7 * swing, top))
    for side, pivot_z, length, thick, angle, mat in limbs:
        limb = box([-thick * s / 2, -thick * s / 2, -length * s], [thick * s / 2, thick * s / 2, 0.0], cls, inst, mat)
        parts.append(transformed(limb, pose_matrix(0.0, np.array([0.0, side * s, pivot_z * s]), pitch=angle)))
    dip = 0.85 * s * (1.0 - np.cos(swing)) - 0.07 * s * abs(np.sin(swing))  # the lower foot stays on the floor
    return transformed(merge(parts), pose_matrix(yaw, np.array([x, y, -dip])))


def _top_labelled_box(
    lo: list[float], hi: list[float], top_cls: int, side_cls: int, inst: int, mat: int
) -> LabelledMesh:
    """A box whose top face has ``top_cls`` and whose other faces have ``side_cls``."""
    b = box(np.array(lo), np.array(hi), side_cls, inst, mat)
    cls = b.tri_class.copy()
    cls[2:4] = top_cls
    return LabelledMesh(b.vertices, b.triangles, cls, b.tri_instance, b.tri_material)


class _Builder:
    """Accumulates meshes and materials while a scene is being laid out."""

    def __init__(self, rng: np.random.Generator) -> None:
        self.rng = rng
        self.meshes: list[LabelledMesh] = []
        self.materials: list[Material] = []
        self.next_instance = 1

    def material(self, kind: str, color: tuple[float, float, float] | None = None, scale: float = 1.0) -> int:
        """Register a material (random base colour unless given) and return its index."""
        c = color if color is not None else tuple(float(v) for v in self.rng.uniform(0.15, 0.85, 3))
        self.materials.append(Material(kind, c, scale))  # type: ignore[arg-type]
        return len(self.materials) - 1

    def instance(self) -> int:
        """A fresh instance id."""
        self.next_instance += 1
        return self.next_instance - 1


def _random_stairs(rng: np.random.Generator, kind: str, riser: float, tread: float, steps: int) -> StairsParams:
    if kind == "stairs":
        return StairsParams(riser=riser, tread=tread, steps=steps)
    return StairsParams(
        x0=float(rng.uniform(2.0, 3.5)),
        y=float(rng.uniform(-0.6, 0.6)),
        width=float(rng.uniform(0.9, 1.8)),
        riser=float(rng.uniform(0.12, 0.19)),
        tread=float(rng.uniform(0.25, 0.36)),
        steps=int(rng.integers(3, 12)),
        landing=float(rng.uniform(1.0, 2.0)),
    )


def _floor_landing_stairs(b: _Builder, st: StairsParams, bounds: tuple[float, float, float, float]) -> None:
    """The floor (reaching under the walls and doorways), the landing block and one box per step."""
    rng, (x_min, x_max, y_min, y_max), t = b.rng, bounds, WALL_THICKNESS
    ground, bg = int(SemanticClass.GROUND), int(SemanticClass.BACKGROUND)
    floor_v = np.array(
        [[x_min - t, y_min - t, 0], [x_max + t, y_min - t, 0], [x_max + t, y_max + t, 0], [x_min - t, y_max + t, 0]]
    )
    floor_mat = b.material("tiles", scale=float(rng.uniform(1.7, 3.0)))
    b.meshes.append(labelled(floor_v, np.array([[0, 1, 2], [0, 2, 3]]), ground, b.instance(), floor_mat))
    landing_mat = b.material("tiles", scale=float(rng.uniform(1.7, 3.0)))
    top = [x_max, y_max, st.steps * st.riser]
    b.meshes.append(_top_labelled_box([st.x_top, y_min, 0], top, ground, bg, b.instance(), landing_mat))
    stairs_mat = b.material(str(rng.choice(["wood", "concrete", "carpet"])), scale=float(rng.uniform(4, 12)))
    stairs_inst = b.instance()
    for k in range(1, st.steps + 1):
        lo = np.array([st.x0 + (k - 1) * st.tread, st.y - st.width / 2, 0.0])
        hi = np.array([st.x0 + k * st.tread, st.y + st.width / 2, k * st.riser])
        b.meshes.append(box(lo, hi, int(SemanticClass.STAIRS), stairs_inst, stairs_mat))


def _walls_with_doors(
    b: _Builder, st: StairsParams, bounds: tuple[float, float, float, float]
) -> list[tuple[float, float]]:
    """Four walls; one door beside the stairs and maybe another in the side walls. Returns the door centres."""
    rng, (x_min, x_max, y_min, y_max), t = b.rng, bounds, WALL_THICKNESS
    bg = int(SemanticClass.BACKGROUND)
    wall_mat = b.material("paint", scale=float(rng.uniform(5, 20)))
    door_mat = b.material("wood", scale=float(rng.uniform(6, 14)))
    wall_top = WALL_HEIGHT + st.steps * st.riser
    n_doors = int(rng.integers(1, 3))
    beside_stairs = rng.uniform(st.x0 + 0.3, max(st.x_top - 0.6, st.x0 + 0.3), 1)
    door_xs = np.sort(np.r_[beside_stairs, rng.uniform(x_min + 0.7, st.x_top - 0.6, n_doors - 1)])
    sides = rng.choice([-1, 1], len(door_xs))
    placed: list[tuple[float, float]] = []
    for side in (-1, 1):
        y_in = y_min if side < 0 else y_max
        y_lo, y_hi = (y_in - t, y_in) if side < 0 else (y_in, y_in + t)
        xs: list[float] = []
        for x, s in zip(door_xs, sides, strict=True):
            if s == side and (not xs or x - xs[-1] > DOOR_WIDTH + 0.3):
                xs.append(float(x))
                placed.append((float(x), y_in))
        edges = [x_min - t, *(e for x in xs for e in (x - DOOR_WIDTH / 2, x + DOOR_WIDTH / 2)), x_max + t]
        wall_inst = b.instance()
        for a, c in zip(edges[0::2], edges[1::2], strict=True):
            if c > a:
                b.meshes.append(box(np.array([a, y_lo, 0]), np.array([c, y_hi, wall_top]), bg, wall_inst, wall_mat))
        for x in xs:
            lintel_lo, lintel_hi = [x - DOOR_WIDTH / 2, y_lo, DOOR_HEIGHT], [x + DOOR_WIDTH / 2, y_hi, wall_top]
            b.meshes.append(box(np.array(lintel_lo), np.array(lintel_hi), bg, wall_inst, wall_mat))
            recess = 0.03 * side  # the panel sits 3 cm into the wall
            door_lo = [x - DOOR_WIDTH / 2, y_lo + recess + t * 0.3, 0.0]
            door_hi = [x + DOOR_WIDTH / 2, y_hi + recess - t * 0.3, DOOR_HEIGHT]
            b.meshes.append(box(np.array(door_lo), np.array(door_hi), int(SemanticClass.DOOR), b.instance(), door_mat))
    for x_lo, x_hi in ((x_min - t, x_min), (x_max, x_max + t)):
        lo, hi = np.array([x_lo, y_min - t, 0]), np.array([x_hi, y_max + t, wall_top])
        b.meshes.append(box(lo, hi, bg, b.instance(), wall_mat))
    return placed


def _off_path(
    b: _Builder, st: StairsParams, half_w: float, margin: float, x_range: tuple[float, float], side: float = 0.0
) -> tuple[float, float]:
    """A random floor position at least PATH_HALF_WIDTH + margin beside the camera path, inside the room, on
    the given side of it (-1 or +1; 0 picks one)."""
    side = side or float(b.rng.choice([-1.0, 1.0]))
    y = st.y + side * b.rng.uniform(PATH_HALF_WIDTH + margin, half_w - margin - 0.2)
    return float(b.rng.uniform(*x_range)), float(y)


def _loose_obstacles(b: _Builder, st: StairsParams, half_w: float, x_range: tuple[float, float]) -> float:
    """A long thin plank flat on the floor (2.5 cm high, 20 cm wide) on one side of the approach and up to two
    crates on the other. Returns the plank's length."""
    rng, bg = b.rng, int(SemanticClass.BACKGROUND)
    length = float(rng.uniform(1.8, 2.6))
    side = float(rng.choice([-1.0, 1.0]))
    reach = length / 2 + 0.1
    px, py = _off_path(b, st, half_w, 0.25, (x_range[0] + reach, max(x_range[1] - reach, x_range[0] + reach)), side)
    mat = b.material("wood", scale=float(rng.uniform(8, 16)))
    plank = box(np.array([-length / 2, -0.1, 0.0]), np.array([length / 2, 0.1, 0.025]), bg, b.instance(), mat)
    b.meshes.append(transformed(plank, pose_matrix(float(rng.uniform(-0.25, 0.25)), np.array([px, py, 0]))))
    for _ in range(int(rng.integers(0, 3))):
        cx, cy = _off_path(b, st, half_w, 0.35, x_range, -side)
        size = rng.uniform(0.25, 0.6, 3)
        mat = b.material(str(rng.choice(["wood", "paint"])), scale=float(rng.uniform(6, 14)))
        crate = box(-size / 2 * np.array([1, 1, 0]), size / 2 * np.array([1, 1, 2]), bg, b.instance(), mat)
        b.meshes.append(transformed(crate, pose_matrix(float(rng.uniform(0, np.pi)), np.array([cx, cy, 0]))))
    return length


def _person(b: _Builder, st: StairsParams, half_w: float, x_range: tuple[float, float], speed: float) -> Person:
    """A person of random height and clothing; a walker paces the whole ``x_range`` at its y."""
    rng = b.rng
    x, y = _off_path(b, st, half_w, 0.5, x_range)
    skin = tuple(float(v) for v in rng.uniform([0.35, 0.2, 0.12], [0.85, 0.6, 0.45]))
    mats = (b.material("fabric", scale=40.0), b.material("fabric", scale=40.0), b.material("skin", skin, 30.0))  # type: ignore[arg-type]
    height, yaw = float(rng.uniform(1.55, 1.9)), float(rng.uniform(-np.pi, np.pi))
    if speed > 0:
        return Person(b.instance(), height, x_range[0], y, 0.0, speed, x_range[1] - x_range[0], mats)
    return Person(b.instance(), height, x, y, yaw, 0.0, 0.0, mats)


def _lighting(rng: np.random.Generator) -> Lighting:
    """A directional light 40-80° above the horizon from any azimuth, with random ambient level and tint."""
    elevation = float(rng.uniform(np.radians(40), np.radians(80)))
    azimuth = float(rng.uniform(-np.pi, np.pi))
    return Lighting(
        direction=(np.cos(elevation) * np.cos(azimuth), np.cos(elevation) * np.sin(azimuth), np.sin(elevation)),
        intensity=float(rng.uniform(0.55, 0.9)),
        ambient=float(rng.uniform(0.2, 0.4)),
        tint=tuple(float(v) for v in rng.uniform(0.9, 1.1, 3)),  # type: ignore[arg-type]
    )


def make_scene(
    rng: np.random.Generator, kind: str = "stairs", *, riser: float = 0.15, tread: float = 0.30, steps: int = 8
) -> Scene:
    """A random room with a staircase; ``kind`` "stairs" fixes the staircase (given sizes, straight ahead),
    "random" also draws its size and position. Layout, people, materials and light all come from ``rng``."""
    b = _Builder(rng)
    st = _random_stairs(rng, kind, riser, tread, steps)
    half_w = float(rng.uniform(2.2, 2.8))
    bounds = (-3.0, st.x_top + st.landing, st.y - half_w, st.y + half_w)
    _floor_landing_stairs(b, st, bounds)
    doors = _walls_with_doors(b, st, bounds)
    # loose obstacles lie on the approach; people stand and walk where the camera sees them, beside the stairs
    plank_length = _loose_obstacles(b, st, half_w, (bounds[0] + 0.8, st.x0 - 0.5))
    beside = (max(st.x0 - 1.5, bounds[0] + 0.8), st.x_top - 0.5)
    n_static = 1 if kind == "stairs" else int(rng.integers(1, 4))
    n_walk = 1 if kind == "stairs" else int(rng.integers(0, 3))
    statics = [_person(b, st, half_w, beside, 0.0) for _ in range(n_static)]
    walkers = [_person(b, st, half_w, beside, float(rng.uniform(0.6, 1.3))) for _ in range(n_walk)]
    b.meshes.extend(body_mesh(p, 0.0) for p in statics)
    params: dict[str, object] = {
        "kind": kind,
        "stairs": asdict(st),
        "room": list(bounds),
        "doors": len(doors),
        "plank_length": plank_length,
        "static_people": n_static,
        "walking_people": n_walk,
    }
    landmarks = [(x, y, 1.0) for x, y in doors] + [(p.x, p.y, 1.2) for p in statics]
    landmarks.append((st.x0 + st.steps * st.tread / 2, st.y, st.steps * st.riser / 2))
    return Scene(st, bounds, merge(b.meshes), walkers, b.materials, _lighting(rng), landmarks, params)
