"""Procedural floor plans: apartments (recursive splits) and offices (a corridor with rooms on both sides).

World frame of every synthetic scene: metres, **z up**, the floor at z = 0, x and y horizontal; the
whole plan lies in x, y >= 0. Walls are vertical and axis-aligned.

The plan is a set of *cells*, axis-aligned boxes [x0, x1] x [y0, y1] x [0, top]: one per room (its
interior, between the wall faces; top = ceiling height) and one per door (the opening through the wall
thickness; top = door height). A cell face is either solid (a wall, the floor, a ceiling, a door jamb
or lintel) or holds *portals*, rectangles through which the neighbouring cell is seen. The renderer
walks rays from cell to cell through portals, so walls, floors, jambs and lintels need no primitives.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from model.data.synthetic.textures import MaterialLibrary

# Face numbering of a cell: 2 * axis + (1 if the face is on the max side). 4 = floor, 5 = ceiling.
FACE_NAMES = ("-x", "+x", "-y", "+y", "floor", "ceiling")
EPS = 1e-6


@dataclass(frozen=True)
class Rect:
    """An axis-aligned rectangle of the floor plan, metres."""

    x0: float
    y0: float
    x1: float
    y1: float

    @property
    def width(self) -> float:
        return self.x1 - self.x0

    @property
    def depth(self) -> float:
        return self.y1 - self.y0

    @property
    def area(self) -> float:
        return self.width * self.depth

    @property
    def centre(self) -> tuple[float, float]:
        return 0.5 * (self.x0 + self.x1), 0.5 * (self.y0 + self.y1)

    def inset(self, margin: float) -> Rect:
        return Rect(self.x0 + margin, self.y0 + margin, self.x1 - margin, self.y1 - margin)

    def contains(self, x: float, y: float, margin: float = 0.0) -> bool:
        return self.x0 + margin <= x <= self.x1 - margin and self.y0 + margin <= y <= self.y1 - margin


@dataclass(frozen=True)
class Room:
    """A room: its interior rectangle (wall faces), kind ("living", "office", ...) and surface materials."""

    index: int
    rect: Rect
    kind: str
    wall_material: int
    floor_material: int
    ceiling_material: int
    # A skirting board: walls below this height (metres; 0 = none) show skirting_material instead.
    skirting_height: float = 0.0
    skirting_material: int = -1


@dataclass(frozen=True)
class Door:
    """An opening between rooms a and b: its footprint through the wall, the passage axis, its height.

    axis 0: the wall is a plane x = const and one walks through along x (room a at smaller x);
    axis 1: the wall is a plane y = const (room a at smaller y).
    """

    index: int
    room_a: int
    room_b: int
    rect: Rect
    axis: int
    height: float
    # Jambs and lintel; -1 uses room a's wall material.
    frame_material: int = -1

    @property
    def centre(self) -> tuple[float, float]:
        return self.rect.centre


@dataclass(frozen=True)
class Portal:
    """A rectangle on face ``face`` of ``cell`` through which ``neighbour`` is seen.

    lo, hi: its extent along the face's horizontal axis (y for x faces, x for y faces); top: its upper
    edge (it starts at the floor).
    """

    cell: int
    face: int
    lo: float
    hi: float
    top: float
    neighbour: int


@dataclass(frozen=True, eq=False)
class Layout:
    """A floor plan. Cells 0..R-1 are the rooms, R..R+D-1 the doors (cell R + d is door d)."""

    kind: str
    rooms: tuple[Room, ...]
    doors: tuple[Door, ...]
    height: float
    wall_thickness: float

    @cached_property
    def cell_bounds(self) -> np.ndarray:
        """[C x 6] float64 (x0, y0, 0, x1, y1, top) of every cell."""
        rows = [(r.rect.x0, r.rect.y0, 0.0, r.rect.x1, r.rect.y1, self.height) for r in self.rooms]
        rows += [(d.rect.x0, d.rect.y0, 0.0, d.rect.x1, d.rect.y1, d.height) for d in self.doors]
        return np.array(rows, dtype=np.float64)

    @cached_property
    def cell_room(self) -> np.ndarray:
        """[C] int64: the room whose walls, floor and lights a cell uses (a door cell: its room a)."""
        return np.array([r.index for r in self.rooms] + [d.room_a for d in self.doors], dtype=np.int64)

    @cached_property
    def portals(self) -> tuple[Portal, ...]:
        """All portals, both directions of every door."""
        out: list[Portal] = []
        for door in self.doors:
            cell = len(self.rooms) + door.index
            r = door.rect
            lo, hi = (r.y0, r.y1) if door.axis == 0 else (r.x0, r.x1)
            face_a = 2 * door.axis + 1  # room a's max face touches the door's min face
            out.append(Portal(door.room_a, face_a, lo, hi, door.height, cell))
            out.append(Portal(cell, face_a - 1, lo, hi, door.height, door.room_a))
            out.append(Portal(cell, face_a, lo, hi, door.height, door.room_b))
            out.append(Portal(door.room_b, face_a - 1, lo, hi, door.height, cell))
        return tuple(out)

    @property
    def bounds(self) -> Rect:
        """The footprint covered by the cells."""
        b = self.cell_bounds
        return Rect(float(b[:, 0].min()), float(b[:, 1].min()), float(b[:, 3].max()), float(b[:, 4].max()))

    def cell_at(self, x: float, y: float) -> int:
        """Index of a cell containing (x, y) (rooms win over doors on a shared face), or -1."""
        b = self.cell_bounds
        inside = np.flatnonzero((b[:, 0] <= x) & (x <= b[:, 3]) & (b[:, 1] <= y) & (y <= b[:, 4]))
        return int(inside[0]) if len(inside) else -1

    def neighbours(self, room: int) -> list[tuple[int, Door]]:
        """(other room, door) for every door of a room."""
        out = []
        for d in self.doors:
            if d.room_a == room:
                out.append((d.room_b, d))
            elif d.room_b == room:
                out.append((d.room_a, d))
        return out


# ---------------------------------------------------------------------------------------------------
# Generation. Plans are first drawn as rectangles in wall-centre coordinates ("blocks"), which share
# edges; room interiors are the blocks inset by half a wall.


@dataclass(frozen=True)
class LayoutConfig:
    """Ranges the generator draws from (metres)."""

    apartment_size: tuple[tuple[float, float], tuple[float, float]] = ((8.0, 13.0), (6.0, 10.0))
    apartment_rooms: tuple[int, int] = (4, 7)
    office_size: tuple[tuple[float, float], tuple[float, float]] = ((12.0, 18.0), (8.5, 11.0))
    corridor_width: tuple[float, float] = (1.8, 2.4)
    min_room_side: float = 2.6
    height: tuple[float, float] = (2.5, 3.0)
    wall_thickness: tuple[float, float] = (0.10, 0.16)
    door_width: tuple[float, float] = (0.95, 1.25)
    door_height: tuple[float, float] = (2.0, 2.2)
    # Doors keep this far from the room corners, so furniture fits beside them.
    door_margin: float = 0.3
    extra_door_probability: float = 0.3
    office_probability: float = 0.4


def _split_blocks(rng: np.random.Generator, footprint: Rect, count: int, min_side: float) -> list[Rect]:
    """Recursively split the largest splittable block until there are ``count`` blocks."""
    blocks = [footprint]
    while len(blocks) < count:
        order = sorted(range(len(blocks)), key=lambda i: -blocks[i].area)
        for i in order:
            b = blocks[i]
            can_x, can_y = b.width >= 2 * min_side, b.depth >= 2 * min_side
            if not (can_x or can_y):
                continue
            # Mostly split across the long side so rooms stay roughly square.
            along_x = can_x and (not can_y or (b.width >= b.depth) == (rng.random() < 0.8))
            length = b.width if along_x else b.depth
            lo, hi = max(min_side, 0.3 * length), min(length - min_side, 0.7 * length)
            cut = float(np.round(rng.uniform(lo, hi), 2))
            if along_x:
                new = [Rect(b.x0, b.y0, b.x0 + cut, b.y1), Rect(b.x0 + cut, b.y0, b.x1, b.y1)]
            else:
                new = [Rect(b.x0, b.y0, b.x1, b.y0 + cut), Rect(b.x0, b.y0 + cut, b.x1, b.y1)]
            blocks[i : i + 1] = new
            break
        else:
            break  # nothing left to split
    return blocks


def _office_blocks(rng: np.random.Generator, cfg: LayoutConfig) -> tuple[list[Rect], int]:
    """A corridor along x with rooms on both sides; returns (blocks, index of the corridor)."""
    length = float(np.round(rng.uniform(*cfg.office_size[0]), 2))
    depth = float(np.round(rng.uniform(*cfg.office_size[1]), 2))
    corridor = float(np.round(rng.uniform(*cfg.corridor_width), 2))
    south = float(np.round(rng.uniform(0.4, 0.6) * (depth - corridor), 2))
    blocks = [Rect(0.0, south, length, south + corridor)]
    for y0, y1 in ((0.0, south), (south + corridor, depth)):
        x = 0.0
        while x < length - 1e-9:
            width = float(np.round(rng.uniform(cfg.min_room_side, 6.0), 2))
            if length - (x + width) < cfg.min_room_side:
                width = length - x
            blocks.append(Rect(x, y0, x + width, y1))
            x += width
    return blocks, 0


def _shared_edge(a: Rect, b: Rect) -> tuple[int, float, float, float] | None:
    """(axis, wall coordinate, overlap lo, overlap hi) when blocks a and b share a wall, a before b."""
    if abs(a.x1 - b.x0) < EPS:
        lo, hi = max(a.y0, b.y0), min(a.y1, b.y1)
        return (0, a.x1, lo, hi) if hi > lo else None
    if abs(a.y1 - b.y0) < EPS:
        lo, hi = max(a.x0, b.x0), min(a.x1, b.x1)
        return (1, a.y1, lo, hi) if hi > lo else None
    return None


def _choose_doors(
    rng: np.random.Generator, blocks: list[Rect], cfg: LayoutConfig, hub: int | None
) -> list[tuple[int, int, int, float, float, float]]:
    """Doors as (a, b, axis, wall coordinate, lo, hi of the opening) on a random spanning tree + extras.

    hub: an office corridor; every room gets a door to it first, so every office opens on the corridor.
    """
    need = cfg.door_width[1] + 2 * cfg.door_margin
    edges = []
    for i, a in enumerate(blocks):
        for j, b in enumerate(blocks):
            shared = _shared_edge(a, b)
            if shared is not None and shared[3] - shared[2] >= need + cfg.door_margin:
                edges.append((i, j, *shared))
    order = rng.permutation(len(edges))
    if hub is not None:  # corridor edges first, so the tree is a star on the corridor
        order = sorted(order, key=lambda k: 0 if hub in edges[k][:2] else 1)
    parent = list(range(len(blocks)))

    def root(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    chosen = []
    for k in order:
        i, j = edges[k][:2]
        ri, rj = root(i), root(j)
        if ri != rj:
            parent[ri] = rj
            chosen.append(edges[k])
        elif rng.random() < cfg.extra_door_probability:
            chosen.append(edges[k])
    doors = []
    for i, j, axis, wall, lo, hi in chosen:
        width = float(rng.uniform(*cfg.door_width))
        # The opening must also clear the room corners (blocks are inset by half a wall).
        start = float(rng.uniform(lo + cfg.door_margin + 0.1, hi - cfg.door_margin - 0.1 - width))
        doors.append((i, j, axis, wall, start, start + width))
    return doors


# Apartment rooms after the living room (the largest), in the order they are handed out.
_APARTMENT_KINDS = ("kitchen", "bedroom", "study", "bedroom", "dining", "storage")
_OFFICE_KINDS = ("office", "office", "office", "meeting", "storage", "kitchenette")
_FLOOR_FOR_KIND = {
    "living": ("wood",),
    "kitchen": ("tile",),
    "bedroom": ("wood", "carpet"),
    "study": ("wood", "carpet"),
    "dining": ("wood", "tile"),
    "storage": ("concrete", "tile"),
    "office": ("carpet", "concrete"),
    "open_office": ("carpet", "concrete"),
    "meeting": ("carpet", "wood"),
    "kitchenette": ("tile",),
    "corridor": ("tile", "concrete", "carpet"),
}


def _room_kinds(rng: np.random.Generator, blocks: list[Rect], office: bool, hub: int | None) -> list[str]:
    order = sorted(range(len(blocks)), key=lambda i: -blocks[i].area)
    kinds = [""] * len(blocks)
    for rank, i in enumerate(order):
        if i == hub:
            kinds[i] = "corridor"
        elif not office:
            # Distinct kinds, kitchen and a bedroom first, the rest in random order; the smallest room of
            # a big apartment is a storage room.
            rest = [*_APARTMENT_KINDS[:2], *rng.permutation(list(_APARTMENT_KINDS[2:-1])).tolist()]
            kinds[i] = "living" if rank == 0 else rest[(rank - 1) % len(rest)]
            if rank == len(blocks) - 1 and len(blocks) >= 6:
                kinds[i] = "storage"
        else:
            first = rank == (1 if hub == order[0] else 0)
            kinds[i] = (
                str(rng.choice(("open_office", "meeting"))) if first else str(rng.choice(_OFFICE_KINDS))
            )
    return kinds


def generate_layout(
    rng: np.random.Generator, materials: MaterialLibrary, cfg: LayoutConfig | None = None
) -> Layout:
    """Draw an apartment or an office floor plan (rooms, doors, materials)."""
    cfg = cfg or LayoutConfig()
    office = bool(rng.random() < cfg.office_probability)
    if office:
        blocks, hub = _office_blocks(rng, cfg)
    else:
        (wlo, whi), (dlo, dhi) = cfg.apartment_size
        footprint = Rect(
            0.0, 0.0, float(np.round(rng.uniform(wlo, whi), 2)), float(np.round(rng.uniform(dlo, dhi), 2))
        )
        count = int(rng.integers(cfg.apartment_rooms[0], cfg.apartment_rooms[1] + 1))
        blocks, hub = _split_blocks(rng, footprint, count, cfg.min_room_side), None
    wall = float(np.round(rng.uniform(*cfg.wall_thickness), 3))
    height = float(np.round(rng.uniform(*cfg.height), 2))
    door_height = float(np.round(rng.uniform(*cfg.door_height), 2))
    kinds = _room_kinds(rng, blocks, office, hub)
    walls = (
        materials.family("paint")
        + materials.family("wallpaper")
        + materials.family("brick")
        + materials.family("panel")
    )
    ceilings = materials.family("ceiling")
    # An office shares one wall and ceiling finish; an apartment mixes them room by room.
    office_wall, office_ceiling = int(rng.choice(materials.family("paint"))), int(rng.choice(ceilings))
    # Skirting boards and door frames: wood, or white/grey paint-like plastic.
    trims = materials.family("wood") + materials.family("plastic")[:3] + materials.family("paint")[:2]
    frame_style = int(rng.choice(trims))
    rooms = []
    for i, block in enumerate(blocks):
        floors = [m for f in _FLOOR_FOR_KIND[kinds[i]] for m in materials.family(f)]
        wall_m = office_wall if office and rng.random() < 0.7 else int(rng.choice(walls))
        ceil_m = office_ceiling if office else int(rng.choice(ceilings))
        skirting = float(np.round(rng.uniform(0.06, 0.12), 2)) if rng.random() < 0.7 else 0.0
        skirting_m = int(rng.choice(trims))
        rooms.append(
            Room(
                i,
                block.inset(wall / 2),
                kinds[i],
                wall_m,
                int(rng.choice(floors)),
                ceil_m,
                skirting,
                skirting_m,
            )
        )
    doors = []
    for k, (i, j, axis, coord, lo, hi) in enumerate(_choose_doors(rng, blocks, cfg, hub)):
        if axis == 0:
            rect = Rect(coord - wall / 2, lo, coord + wall / 2, hi)
        else:
            rect = Rect(lo, coord - wall / 2, hi, coord + wall / 2)
        frame = frame_style if rng.random() < 0.8 else int(rng.choice(trims))
        doors.append(Door(k, i, j, rect, axis, min(door_height, height - 0.2), frame))
    return Layout("office" if office else "apartment", tuple(rooms), tuple(doors), height, wall)


def single_room_layout(width: float, depth: float, height: float, materials: MaterialLibrary) -> Layout:
    """One closed room [0, width] x [0, depth] x [0, height] (for tests and examples)."""
    walls, floors = materials.family("paint"), materials.family("wood")
    room = Room(0, Rect(0.0, 0.0, width, depth), "study", walls[0], floors[0], materials.family("ceiling")[0])
    return Layout("apartment", (room,), (), height, 0.12)
