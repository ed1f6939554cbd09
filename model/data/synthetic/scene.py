"""A synthetic scene: a floor plan, furniture sets placed in its rooms and its lighting, all from a seed.

Scene ``index`` of run ``seed`` is named ``synth_<index:04d>``; its variants ``synth_<index:04d>_b``,
``_c``, ... share the floor plan and the choice of furniture sets and differ in one way:

* ``rearranged``: about half of the sets are moved elsewhere in their room (a set that no longer fits
  is dropped), chairs are nudged differently; lighting unchanged.
* ``relit``: the same furniture in the same places under other lights, ambient level and white balance.

Every random choice comes from its own stream, ``SeedSequence([seed, index, stream, variant])``, so a
variant redraws exactly what it changes and nothing else.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.ndimage import distance_transform_edt, label

from model.data.synthetic.freespace import obstacle_mask
from model.data.synthetic.furniture import FurnitureSet, column_set, furniture_library
from model.data.synthetic.layout import Layout, LayoutConfig, Room, generate_layout
from model.data.synthetic.lighting import Lighting, generate_lighting
from model.data.synthetic.primitives import Part, Primitives, move_part
from model.data.synthetic.textures import MaterialLibrary, material_library

VARIANT_KINDS = ("base", "rearranged", "relit")

# Random streams.
_LAYOUT, _CHOICE, _PLACE, _JITTER, _LIGHT, _VARIANT = 1, 2, 3, 4, 5, 6

# Which sets a room of each kind may hold: (set kind, probability), tried in order (large sets first).
ROOM_SETS: dict[str, tuple[tuple[str, float], ...]] = {
    "living": (("sofa", 1.0), ("tv", 0.9), ("bookshelf", 0.6), ("lounge", 0.5), ("dining", 0.3), ("painting", 0.8), ("painting", 0.4), ("plant", 0.7), ("lamp", 0.3)),
    "kitchen": (("kitchen", 1.0), ("dining", 0.7), ("boxes", 0.3), ("painting", 0.4), ("plant", 0.3)),
    "bedroom": (("bed", 1.0), ("wardrobe", 0.8), ("desk", 0.3), ("painting", 0.7), ("plant", 0.3), ("boxes", 0.3)),
    "study": (("desk", 1.0), ("bookshelf", 0.9), ("lounge", 0.4), ("desk", 0.3), ("painting", 0.6), ("plant", 0.5), ("lamp", 0.4)),
    "dining": (("dining", 1.0), ("storage", 0.5), ("tv", 0.2), ("painting", 0.8), ("plant", 0.5)),
    "storage": (("storage", 1.0), ("storage", 0.7), ("wardrobe", 0.5), ("boxes", 0.8), ("boxes", 0.6)),
    "office": (("desk", 1.0), ("desk", 0.8), ("desk", 0.5), ("bookshelf", 0.6), ("whiteboard", 0.5), ("plant", 0.5), ("painting", 0.3)),
    "open_office": (("desk", 1.0), ("desk", 1.0), ("desk", 0.9), ("desk", 0.8), ("desk", 0.6), ("meeting", 0.3), ("storage", 0.6), ("whiteboard", 0.6), ("plant", 0.7), ("plant", 0.5)),
    "meeting": (("meeting", 1.0), ("whiteboard", 0.8), ("tv", 0.4), ("plant", 0.5), ("painting", 0.4)),
    "kitchenette": (("kitchen", 1.0), ("dining", 0.6), ("plant", 0.4), ("boxes", 0.3)),
    "corridor": (("bookshelf", 0.3), ("plant", 0.6), ("painting", 0.6), ("painting", 0.4), ("boxes", 0.3)),
}  # fmt: skip


# Rooms large enough to have structural columns (corridors would be blocked by them).
COLUMN_ROOMS = ("open_office", "living", "meeting", "dining")
# Kinds a rearranged variant never moves.
FIXED_KINDS = ("column",)


@dataclass(frozen=True)
class PlacementConfig:
    """Spacing rules of furniture placement (metres)."""

    # Cameras keep this far from walls and furniture; placement keeps rooms walkable at this clearance.
    clearance: float = 0.4
    # A free strip this wide stays around centre sets, so one can walk around a table.
    walkway: float = 0.6
    # Nothing stands in front of a door: this deep into the room, this much wider than the door.
    door_keepout: tuple[float, float] = (1.0, 0.3)
    wall_gap: float = 0.02
    attempts: int = 40
    # Share of sets moved in a rearranged variant.
    move_fraction: float = 0.5
    # A room needs at least this much walkable floor (m^2) connected to its doors.
    min_walkable_area: float = 1.5


@dataclass(frozen=True)
class Placement:
    """A library set placed in a room: world position of its frame origin and yaw (radians)."""

    set: FurnitureSet
    room: int
    x: float
    y: float
    yaw: float


@dataclass(frozen=True, eq=False)
class Scene:
    """Everything the renderer and the trajectory need; ``prims`` holds the placed parts in world frame."""

    name: str
    seed: int
    index: int
    variant: int
    variant_kind: str
    layout: Layout
    materials: MaterialLibrary
    placements: tuple[Placement, ...]
    prims: Primitives
    lighting: Lighting
    config: PlacementConfig = field(default_factory=PlacementConfig)


def scene_name(index: int, variant: int = 0) -> str:
    """``synth_0003`` for a base scene, ``synth_0003_b`` for its first variant, ``_c`` for the second..."""
    return f"synth_{index:04d}" if variant == 0 else f"synth_{index:04d}_{chr(ord('a') + variant)}"


def stream(seed: int, index: int, kind: int, variant: int = 0) -> np.random.Generator:
    """The random generator of one stream of one scene (see the module docstring)."""
    return np.random.default_rng(np.random.SeedSequence([seed, index, kind, variant]))


def variant_kind(seed: int, index: int, variant: int) -> str:
    """ "base" for variant 0, else "rearranged" (60 %) or "relit"."""
    if variant == 0:
        return "base"
    return "rearranged" if stream(seed, index, _VARIANT, variant).random() < 0.6 else "relit"


# ---------------------------------------------------------------------------------------------------
# Placement


def _aabb(fs: FurnitureSet, x: float, y: float, yaw: float) -> tuple[float, float, float, float]:
    c, s = abs(math.cos(yaw)), abs(math.sin(yaw))
    hx, hy = 0.5 * (c * fs.width + s * fs.depth), 0.5 * (s * fs.width + c * fs.depth)
    return x - hx, y - hy, x + hx, y + hy


def _overlap(a: tuple[float, ...], b: tuple[float, ...]) -> bool:
    """Boxes (x0, y0, x1, y1, z0, z1) overlap."""
    return a[0] < b[2] and b[0] < a[2] and a[1] < b[3] and b[1] < a[3] and a[4] < b[5] and b[4] < a[5]


def _door_keepouts(layout: Layout, room: Room, cfg: PlacementConfig) -> list[tuple[float, ...]]:
    depth, wide = cfg.door_keepout
    r = room.rect
    zones = []
    for _, door in layout.neighbours(room.index):
        d, top = door.rect, door.height + 0.1
        if door.axis == 0:
            x0, x1 = (r.x1 - depth, r.x1) if door.room_a == room.index else (r.x0, r.x0 + depth)
            zones.append((x0, d.y0 - wide, x1, d.y1 + wide, 0.0, top))
        else:
            y0, y1 = (r.y1 - depth, r.y1) if door.room_a == room.index else (r.y0, r.y0 + depth)
            zones.append((d.x0 - wide, y0, d.x1 + wide, y1, 0.0, top))
    return zones


def _propose(
    fs: FurnitureSet, room: Room, rng: np.random.Generator, cfg: PlacementConfig
) -> tuple[float, float, float] | None:
    """A random pose (x, y, yaw) for a set in a room following its placement rule, or None."""
    r = room.rect
    if fs.placement == "centre":
        yaw = rng.integers(4) * math.pi / 2 + rng.uniform(-0.14, 0.14)
        x0, y0, x1, y1 = _aabb(fs, 0.0, 0.0, yaw)
        lo_x, hi_x = r.x0 - x0 + cfg.walkway, r.x1 - x1 - cfg.walkway
        lo_y, hi_y = r.y0 - y0 + cfg.walkway, r.y1 - y1 - cfg.walkway
        if lo_x > hi_x or lo_y > hi_y:
            return None
        # Centre sets gather towards the middle of the room, as tables do.
        return (
            float(rng.uniform(lo_x, hi_x) * 0.5 + 0.25 * (lo_x + hi_x)),
            float(rng.uniform(lo_y, hi_y) * 0.5 + 0.25 * (lo_y + hi_y)),
            float(yaw),
        )
    lengths = np.array([r.depth, r.depth, r.width, r.width])
    wall = int(rng.choice(4, p=lengths / lengths.sum()))
    length = lengths[wall]
    if fs.width > length - 0.1:
        return None
    gap = 0.005 if fs.placement == "mounted" else cfg.wall_gap
    half = fs.width / 2 + cfg.wall_gap
    if fs.placement == "corner":
        along = half if rng.random() < 0.5 else length - half
    else:
        along = float(rng.uniform(half, length - half))
    off = fs.depth / 2 + gap
    if wall == 0:
        return r.x0 + off, r.y0 + along, -math.pi / 2
    if wall == 1:
        return r.x1 - off, r.y0 + along, math.pi / 2
    if wall == 2:
        return r.x0 + along, r.y0 + off, 0.0
    return r.x0 + along, r.y1 - off, math.pi


def _parts(p: Placement, jitter: np.random.Generator | None) -> list[Part]:
    """World parts of a placement; movable pieces are nudged by the jitter stream."""
    out: list[Part] = []
    for piece in p.set.pieces:
        parts = list(piece.parts)
        if piece.movable and jitter is not None:
            ax, ay = piece.anchor
            dyaw, dx, dy = (
                jitter.uniform(-0.25, 0.25),
                jitter.uniform(-0.08, 0.08),
                jitter.uniform(-0.08, 0.08),
            )
            parts = [move_part(move_part(q, -ax, -ay, 0.0), ax + dx, ay + dy, dyaw) for q in parts]
        out += [move_part(q, p.x, p.y, p.yaw) for q in parts]
    return out


class _RoomGrid:
    """A 0.1 m grid over one room that answers "are the doors still connected?" as sets are added."""

    def __init__(self, layout: Layout, room: Room, cfg: PlacementConfig, res: float = 0.1) -> None:
        r = room.rect
        self.room, self.cfg, self.res = room, cfg, res
        self.xs = np.arange(r.x0 + res / 2, r.x1, res)
        self.ys = np.arange(r.y0 + res / 2, r.y1, res)
        self.blocked = np.zeros((len(self.ys), len(self.xs)), dtype=bool)
        inside = cfg.clearance + 0.15
        self.entries = []
        for _, door in layout.neighbours(room.index):
            cx, cy = door.centre
            if door.axis == 0:
                cx = r.x1 - inside if door.room_a == room.index else r.x0 + inside
            else:
                cy = r.y1 - inside if door.room_a == room.index else r.y0 + inside
            row = min(max(int((cy - r.y0) / res), 0), len(self.ys) - 1)
            col = min(max(int((cx - r.x0) / res), 0), len(self.xs) - 1)
            self.entries.append((row + 1, col + 1))

    def mask(self, parts: list[Part]) -> np.ndarray:
        prims = Primitives.from_parts([(q, self.room.index) for q in parts])
        return obstacle_mask(prims, self.xs, self.ys)

    def walkable(self, blocked: np.ndarray) -> bool:
        """True when all doors are connected by floor with the camera clearance, with room to stand."""
        free = np.zeros((blocked.shape[0] + 2, blocked.shape[1] + 2), dtype=bool)  # a border of wall
        free[1:-1, 1:-1] = ~blocked
        walk = distance_transform_edt(free) * self.res - self.res / 2 >= self.cfg.clearance
        labels, _ = label(walk)
        ids = {int(labels[e]) for e in self.entries}
        if not ids or 0 in ids or len(ids) > 1:
            return False
        return float((labels == ids.pop()).sum()) * self.res**2 >= self.cfg.min_walkable_area


def _place_room(
    layout: Layout,
    room: Room,
    sets: list[FurnitureSet],
    fixed: list[Placement],
    rng: np.random.Generator,
    cfg: PlacementConfig,
    library: dict[str, tuple[FurnitureSet, ...]] | None = None,
) -> list[Placement]:
    """Place sets in a room after the ``fixed`` placements (kept as they are); sets that fit nowhere are dropped."""
    occupied: list[tuple[float, ...]] = []
    placed: list[Placement] = []
    grid = _RoomGrid(layout, room, cfg)
    for p in fixed:
        occupied.append((*_aabb(p.set, p.x, p.y, p.yaw), *p.set.z_range))
        placed.append(p)
        grid.blocked |= grid.mask(_parts(p, None))
    keepouts = _door_keepouts(layout, room, cfg)
    for wanted in sets:
        # A set that fits nowhere is replaced by a smaller library set of the same kind, if one fits.
        options = [wanted] + sorted(
            (
                s
                for s in (library or {}).get(wanted.kind, ())
                if s is not wanted and s.width * s.depth < wanted.width * wanted.depth
            ),
            key=lambda s: s.width * s.depth,
        )
        for fs in options:
            if _try_place(fs, room, rng, cfg, grid, occupied, keepouts, placed):
                break
    return placed


def _try_place(
    fs: FurnitureSet,
    room: Room,
    rng: np.random.Generator,
    cfg: PlacementConfig,
    grid: _RoomGrid,
    occupied: list[tuple[float, ...]],
    keepouts: list[tuple[float, ...]],
    placed: list[Placement],
) -> bool:
    """Up to cfg.attempts random poses for one set; the first that collides with nothing and keeps the
    room walkable is appended to ``placed`` (and its space to ``occupied`` and the grid)."""
    z0, z1 = fs.z_range
    for _ in range(cfg.attempts):
        pose = _propose(fs, room, rng, cfg)
        if pose is None:
            continue
        box = (*_aabb(fs, *pose), z0, z1)
        if any(_overlap(box, o) for o in occupied + keepouts):
            continue
        candidate = Placement(fs, room.index, *pose)
        blocked = grid.blocked | grid.mask(_parts(candidate, None))
        if fs.placement != "mounted" and not grid.walkable(blocked):
            continue
        occupied.append(box)
        placed.append(candidate)
        grid.blocked = blocked
        return True
    return False


def _choose_sets(
    layout: Layout, library: dict[str, tuple[FurnitureSet, ...]], rng: np.random.Generator
) -> list[list[FurnitureSet]]:
    """Per room, the library sets it will try to hold (the same instance is often reused within a room);
    large rooms may first get a column or two."""
    chosen = []
    column_material = int(rng.choice([r.wall_material for r in layout.rooms]))
    round_columns = bool(rng.random() < 0.5)
    for room in layout.rooms:
        sets, instance = [], {}
        if room.kind in COLUMN_ROOMS and room.rect.area > 24.0 and rng.random() < 0.6:
            size = float(np.round(rng.uniform(0.3, 0.5), 2))
            column = column_set(layout.height, column_material, round_columns, size)
            sets += [column] * int(rng.integers(1, 3))
        for kind, probability in ROOM_SETS[room.kind]:
            if rng.random() >= probability:
                continue
            if kind not in instance or rng.random() < 0.25:
                instance[kind] = library[kind][int(rng.integers(len(library[kind])))]
            sets.append(instance[kind])
        chosen.append(sets)
    return chosen


def build_scene(
    seed: int,
    index: int,
    variant: int = 0,
    *,
    layout_cfg: LayoutConfig | None = None,
    cfg: PlacementConfig | None = None,
) -> Scene:
    """Scene ``index`` (variant ``variant``) of the run ``seed``; the same arguments give the same scene."""
    cfg = cfg or PlacementConfig()
    materials = material_library(seed)
    library = furniture_library(materials, seed)
    layout = generate_layout(stream(seed, index, _LAYOUT), materials, layout_cfg)
    chosen = _choose_sets(layout, library, stream(seed, index, _CHOICE))
    kind = variant_kind(seed, index, variant)
    place_rng = stream(seed, index, _PLACE)
    base = [
        _place_room(layout, room, chosen[room.index], [], place_rng, cfg, library) for room in layout.rooms
    ]
    placements: list[Placement] = [p for room in base for p in room]
    if kind == "rearranged":
        rng = stream(seed, index, _PLACE, variant)
        movable = np.array([p.set.kind not in FIXED_KINDS for p in placements], dtype=bool)
        move = (rng.random(len(placements)) < cfg.move_fraction) & movable
        if movable.any() and not move.any():
            move[rng.choice(np.flatnonzero(movable))] = True
        placements = []
        start = 0
        for room, room_base in zip(layout.rooms, base, strict=True):
            flags = move[start : start + len(room_base)]
            start += len(room_base)
            kept = [p for p, m in zip(room_base, flags, strict=True) if not m]
            moved = [p.set for p, m in zip(room_base, flags, strict=True) if m]
            placements += _place_room(layout, room, moved, kept, rng, cfg, library)
    jitter = stream(seed, index, _JITTER, variant if kind == "rearranged" else 0)
    parts = [(q, p.room) for p in placements for q in _parts(p, jitter)]
    lighting = generate_lighting(layout, stream(seed, index, _LIGHT, variant if kind == "relit" else 0))
    return Scene(
        name=scene_name(index, variant),
        seed=seed,
        index=index,
        variant=variant,
        variant_kind=kind,
        layout=layout,
        materials=materials,
        placements=tuple(placements),
        prims=Primitives.from_parts(parts),
        lighting=lighting,
        config=cfg,
    )


def scene_from_parts(
    name: str, layout: Layout, materials: MaterialLibrary, parts: list[tuple[Part, int]], lighting: Lighting
) -> Scene:
    """A hand-made scene (tests, examples): a layout and world parts with their rooms."""
    return Scene(name, 0, 0, 0, "base", layout, materials, (), Primitives.from_parts(parts), lighting)
