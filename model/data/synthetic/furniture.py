"""Furniture: item builders (tables, chairs, shelves, ...) and the seeded library of furniture sets.

A *set* is a group of pieces that belong together (a dining table with its chairs, a desk with chair,
monitor and bin, a bed with nightstands), built once per seed in its own frame: x along the wall it
stands against, y from its back (y = -depth/2, at the wall) to its front, z up from the floor. Scenes
place library sets in their rooms, so the very same set (sizes and materials) appears in many scenes:
the repeated structures that make hard negatives. A piece marked movable (chairs) is nudged a little
every time its set is placed, like chairs in a real room.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from functools import lru_cache

import numpy as np

from model.data.synthetic.primitives import (
    BoxPart,
    CylinderPart,
    Part,
    move_part,
    part_footprint,
    part_height,
)
from model.data.synthetic.textures import MaterialLibrary


@dataclass(frozen=True)
class Piece:
    """One item of a set (a chair, a table): its parts in the set frame; movable ones get jittered."""

    parts: tuple[Part, ...]
    movable: bool = False

    @property
    def anchor(self) -> tuple[float, float]:
        """Mean xy of the part centres: the point a jitter rotates about."""
        return (
            float(np.mean([p.centre[0] for p in self.parts])),
            float(np.mean([p.centre[1] for p in self.parts])),
        )


@dataclass(frozen=True)
class FurnitureSet:
    """A library set: footprint width x depth in its own frame, where it goes, and its pieces.

    placement: "wall" (back against a wall), "corner" (against a wall, at one end), "centre" (free in
    the room, any multiple of 90 degrees plus a small angle) or "mounted" (hung on a wall: only the
    z range of its parts is occupied, so it may hang above a sofa).
    """

    name: str
    kind: str
    placement: str
    width: float
    depth: float
    pieces: tuple[Piece, ...]

    @property
    def z_range(self) -> tuple[float, float]:
        heights = [part_height(p) for piece in self.pieces for p in piece.parts]
        return min(h[0] for h in heights), max(h[1] for h in heights)


# ---------------------------------------------------------------------------------------------------
# Item builders: parts of one item in its own frame (front towards +y, standing on z = 0).


def box(x: float, y: float, z0: float, sx: float, sy: float, sz: float, material: int) -> BoxPart:
    """An axis-aligned box with its footprint centred on (x, y), from z0 up by sz."""
    return BoxPart((x, y, z0 + sz / 2), (sx, sy, sz), material)


def table(w: float, d: float, h: float, top: int, legs: int, round_legs: bool = False) -> list[Part]:
    """A top of w x d at height h on four legs set in from the corners."""
    thick = 0.04
    parts: list[Part] = [box(0, 0, h - thick, w, d, thick, top)]
    for sx in (-1, 1):
        for sy in (-1, 1):
            x, y = sx * (w / 2 - 0.07), sy * (d / 2 - 0.07)
            if round_legs:
                parts.append(CylinderPart((x, y), 0.025, 0.0, h - thick, legs))
            else:
                parts.append(box(x, y, 0.0, 0.05, 0.05, h - thick, legs))
    return parts


def chair(seat: int, frame: int, w: float = 0.45, seat_h: float = 0.46, back_h: float = 0.88) -> list[Part]:
    """A chair facing +y: seat, four legs, backrest at -y."""
    d = w
    parts: list[Part] = [box(0, 0, seat_h - 0.05, w, d, 0.05, seat)]
    for sx in (-1, 1):
        for sy in (-1, 1):
            parts.append(
                box(sx * (w / 2 - 0.03), sy * (d / 2 - 0.03), 0.0, 0.035, 0.035, seat_h - 0.05, frame)
            )
    parts.append(box(0, -d / 2 + 0.02, seat_h, w, 0.04, back_h - seat_h, seat))
    return parts


def cabinet(w: float, d: float, h: float, body: int, handle: int, doors: int = 2) -> list[Part]:
    """A closed cabinet with door handles on its front."""
    parts: list[Part] = [box(0, 0, 0.0, w, d, h, body)]
    for k in range(doors):
        x = -w / 2 + (k + 0.5) * w / doors + (0.08 if k % 2 == 0 else -0.08) * (doors > 1)
        parts.append(box(x, d / 2 + 0.01, h * 0.55, 0.02, 0.02, 0.15, handle))
    return parts


def shelf(
    rng: np.random.Generator, w: float, d: float, h: float, frame: int, books: list[int], boards: int
) -> list[Part]:
    """An open shelf: sides, back, boards, and rows of books/boxes on some boards."""
    t = 0.025
    parts: list[Part] = [box(sx * (w / 2 - t / 2), 0, 0.0, t, d, h, frame) for sx in (-1, 1)]
    parts.append(box(0, -d / 2 + 0.005, 0.0, w - 2 * t, 0.01, h, frame))
    gap = h / boards
    for k in range(boards + 1):
        z = min(k * gap, h - t)
        parts.append(box(0, 0, z, w - 2 * t, d, t, frame))
        if k < boards and rng.random() < 0.8:
            fill = rng.uniform(0.4, 0.95) * (w - 2 * t)
            x = -w / 2 + t + fill / 2 + rng.uniform(0, (w - 2 * t) - fill)
            bh = min(gap - t - 0.03, rng.uniform(0.18, 0.3))
            parts.append(box(x, 0.0, z + t, fill, d - 0.06, bh, int(rng.choice(books))))
    return parts


def sofa(w: float, d: float, fabric: int, cushion: int) -> list[Part]:
    """A sofa facing +y: base, backrest, arms and seat cushions."""
    arm = 0.2
    parts: list[Part] = [box(0, 0, 0.0, w, d, 0.40, fabric)]
    parts.append(box(0, -d / 2 + 0.1, 0.40, w, 0.2, 0.45, fabric))
    parts += [box(sx * (w / 2 - arm / 2), 0.05, 0.40, arm, d - 0.1, 0.22, fabric) for sx in (-1, 1)]
    seats = max(1, round((w - 2 * arm) / 0.65))
    sw = (w - 2 * arm) / seats
    for k in range(seats):
        parts.append(box(-w / 2 + arm + (k + 0.5) * sw, 0.1, 0.40, sw - 0.02, d - 0.25, 0.12, cushion))
    return parts


def lamp(
    x: float, y: float, z0: float, height: float, base: int, shade: int, radius: float = 0.18
) -> list[Part]:
    """A lamp: foot, pole and a cylindrical shade."""
    return [
        CylinderPart((x, y), radius * 0.7, z0, z0 + 0.03, base),
        CylinderPart((x, y), 0.015, z0, z0 + height - 0.25, base),
        CylinderPart((x, y), radius, z0 + height - 0.3, z0 + height, shade),
    ]


def plant(x: float, y: float, pot: int, leaves: int, pot_r: float, height: float) -> list[Part]:
    """A potted plant: pot and a cylinder of foliage."""
    return [
        CylinderPart((x, y), pot_r, 0.0, 0.35, pot),
        CylinderPart((x, y), pot_r * 1.6, 0.35, height, leaves),
    ]


def monitor(x: float, y: float, z0: float, screen_m: int, frame: int, w: float = 0.55) -> list[Part]:
    """A monitor on a desk at height z0 facing +y."""
    return [
        box(x, y - 0.05, z0, 0.2, 0.15, 0.015, frame),
        box(x, y - 0.08, z0, 0.04, 0.03, 0.2, frame),
        box(x, y - 0.05, z0 + 0.12, w, 0.03, w * 0.58, screen_m),
    ]


# ---------------------------------------------------------------------------------------------------
# Set templates.


def _make_set(kind: str, placement: str, pieces: tuple[Piece, ...]) -> FurnitureSet:
    """A set whose footprint is the bounds of its parts, shifted so they are centred on the origin
    (the back, at the wall, then lies at y = -depth / 2)."""
    bounds = np.array([part_footprint(p) for piece in pieces for p in piece.parts])
    x0, y0 = bounds[:, 0].min(), bounds[:, 1].min()
    x1, y1 = bounds[:, 2].max(), bounds[:, 3].max()
    cx, cy = 0.5 * (x0 + x1), 0.5 * (y0 + y1)
    moved = tuple(
        Piece(tuple(move_part(p, -cx, -cy, 0.0) for p in piece.parts), piece.movable) for piece in pieces
    )
    return FurnitureSet(kind, kind, placement, float(x1 - x0), float(y1 - y0), moved)


class _Palette:
    """Random material choices by family, drawn from one rng."""

    def __init__(self, materials: MaterialLibrary, rng: np.random.Generator) -> None:
        self.materials, self.rng = materials, rng

    def __call__(self, *families: str) -> int:
        ids = [i for f in families for i in self.materials.family(f)]
        return int(self.rng.choice(ids))

    def all(self, family: str) -> list[int]:
        return self.materials.family(family)


def _u(rng: np.random.Generator, lo: float, hi: float) -> float:
    return float(np.round(rng.uniform(lo, hi), 2))


def clutter(rng: np.random.Generator, m: _Palette, w: float, d: float, z: float, count: int) -> list[Part]:
    """Up to ``count`` small things (cups, vases, books, a laptop) on a w x d surface at height z."""
    parts: list[Part] = []
    for _ in range(int(rng.integers(0, count + 1))):
        x, y = rng.uniform(-0.4, 0.4) * (w - 0.15), rng.uniform(-0.35, 0.35) * (d - 0.15)
        kind = rng.random()
        if kind < 0.35:
            parts.append(
                CylinderPart(
                    (x, y), _u(rng, 0.035, 0.06), z, z + _u(rng, 0.08, 0.12), m("plastic", "glass", "metal")
                )
            )
        elif kind < 0.55:
            parts.append(
                CylinderPart((x, y), _u(rng, 0.05, 0.09), z, z + _u(rng, 0.18, 0.35), m("plastic", "glass"))
            )
        elif kind < 0.85:
            parts.append(
                BoxPart(
                    (x, y, z + 0.02),
                    (_u(rng, 0.15, 0.25), _u(rng, 0.2, 0.3), 0.04),
                    m("books", "plastic"),
                    _u(rng, -0.5, 0.5),
                )
            )
        else:
            parts.append(
                BoxPart((x, y, z + 0.01), (0.34, 0.24, 0.02), m("metal", "plastic"), _u(rng, -0.3, 0.3))
            )
    return parts


def _dining(rng: np.random.Generator, m: _Palette, big: bool) -> FurnitureSet:
    small = not big and rng.random() < 0.35  # a table for two, for small kitchens
    w = _u(rng, 2.4, 3.4) if big else _u(rng, 0.75, 0.95) if small else _u(rng, 1.2, 1.8)
    d = _u(rng, 1.0, 1.2) if big else _u(rng, 0.7, 0.8) if small else _u(rng, 0.8, 1.0)
    top, legs, seat, frame = (
        m("wood", "plastic"),
        m("wood", "metal"),
        m("fabric", "plastic", "wood"),
        m("metal", "wood"),
    )
    pieces = [Piece(tuple(table(w, d, 0.75, top, legs, rng.random() < 0.4)))]
    if things := clutter(rng, m, w, d, 0.75, 2 if big else 4):
        pieces.append(Piece(tuple(things)))
    per_side = max(1, int(w / 0.7))
    for side in (-1, 1):
        for k in range(per_side):
            x = -w / 2 + (k + 0.5) * w / per_side
            parts = [
                move_part(p, x, side * (d / 2 + 0.12), 0.0 if side < 0 else math.pi)
                for p in chair(seat, frame)
            ]
            pieces.append(Piece(tuple(parts), movable=True))
    ends = not small and rng.random() < 0.5
    if ends:
        for side in (-1, 1):
            parts = [move_part(p, side * (w / 2 + 0.12), 0.0, side * math.pi / 2) for p in chair(seat, frame)]
            pieces.append(Piece(tuple(parts), movable=True))
    kind = "meeting" if big else "dining"
    return _make_set(kind, "centre", tuple(pieces))


def _desk(rng: np.random.Generator, m: _Palette) -> FurnitureSet:
    w, d, h = _u(rng, 1.2, 1.6), _u(rng, 0.65, 0.8), 0.74
    top, frame = m("wood", "plastic"), m("metal", "plastic")
    parts: list[Part] = [box(0, 0, h - 0.03, w, d, 0.03, top)]
    parts += [box(sx * (w / 2 - 0.02), 0, 0.0, 0.03, d - 0.04, h - 0.03, frame) for sx in (-1, 1)]
    if rng.random() < 0.6:
        parts.append(box(w / 2 - 0.25, 0, 0.0, 0.4, d - 0.1, 0.6, m("plastic", "wood")))
    pieces = [Piece(tuple(parts))]
    screens = 2 if rng.random() < 0.3 else 1
    for k in range(screens):
        x = 0.0 if screens == 1 else (k - 0.5) * 0.6
        pieces.append(Piece(tuple(monitor(x, -d / 2 + 0.15, h, m("screen"), frame))))
    if things := clutter(rng, m, w * 0.8, d * 0.6, h, 3):
        pieces.append(Piece(tuple(move_part(p, 0.0, d * 0.15, 0.0) for p in things)))
    seat = m("fabric", "plastic")
    chair_parts = [
        move_part(p, _u(rng, -0.2, 0.2), d / 2 + 0.2, math.pi) for p in chair(seat, frame, 0.5, 0.48, 1.0)
    ]
    pieces.append(Piece(tuple(chair_parts), movable=True))
    pieces.append(
        Piece((CylinderPart((-w / 2 - 0.13, -d / 2 + 0.2), 0.11, 0.0, 0.35, m("plastic", "metal")),))
    )
    return _make_set("desk", "wall", tuple(pieces))


def _sofa(rng: np.random.Generator, m: _Palette) -> FurnitureSet:
    w, d = _u(rng, 1.8, 2.5), _u(rng, 0.85, 1.0)
    fabric = m("fabric")
    pieces = [Piece(tuple(sofa(w, d, fabric, m("fabric"))))]
    table_w, table_d = _u(rng, 0.9, 1.3), _u(rng, 0.5, 0.7)
    y_table = d / 2 + 0.45 + table_d / 2
    pieces.append(
        Piece(
            tuple(
                move_part(p, 0.0, y_table, 0.0)
                for p in table(table_w, table_d, 0.42, m("wood", "glass"), m("wood", "metal"))
            )
        )
    )
    if things := clutter(rng, m, table_w, table_d, 0.42, 3):
        pieces.append(Piece(tuple(move_part(p, 0.0, y_table, 0.0) for p in things)))
    rug = box(0.0, y_table - 0.2, 0.0, w + 0.4, table_d + 1.4, 0.01, m("carpet", "fabric"))
    pieces.append(Piece((rug,)))
    if rng.random() < 0.6:
        pieces.append(
            Piece(tuple(lamp(w / 2 + 0.3, -d / 2 + 0.25, 0.0, 1.6, m("metal"), m("fabric", "plastic"))))
        )
        w += 0.4
    return _make_set("sofa", "wall", tuple(pieces))


def _tv(rng: np.random.Generator, m: _Palette) -> FurnitureSet:
    w = _u(rng, 1.2, 1.8)
    body = m("wood", "plastic")
    pieces = [Piece(tuple(cabinet(w, 0.42, 0.5, body, m("metal"), doors=3)))]
    tw = min(w - 0.1, _u(rng, 0.9, 1.3))
    pieces.append(
        Piece(
            (
                box(0, -0.05, 0.5, 0.3, 0.2, 0.03, m("plastic")),
                box(0, -0.06, 0.56, tw, 0.05, tw * 0.58, m("screen")),
            )
        )
    )
    return _make_set("tv", "wall", tuple(pieces))


def _bed(rng: np.random.Generator, m: _Palette) -> FurnitureSet:
    single = rng.random() < 0.35
    w, length = (_u(rng, 0.9, 1.0) if single else _u(rng, 1.4, 1.8)), _u(rng, 2.0, 2.15)
    frame, sheet = m("wood", "fabric"), m("fabric")
    parts: list[Part] = [
        box(0, 0, 0.0, w, length, 0.3, frame),
        box(0, 0.02, 0.3, w - 0.06, length - 0.1, 0.22, sheet),
    ]
    parts.append(box(0, -length / 2 + 0.03, 0.0, w + 0.04, 0.06, _u(rng, 0.9, 1.2), frame))
    parts.append(box(0, length / 2 - 0.65, 0.52, w - 0.04, 1.2, 0.04, m("fabric")))
    pillow = m("fabric", "plastic")
    pieces = [Piece(tuple(parts))]
    for sx in (-1, 1):
        pieces.append(Piece((box(sx * w / 4, -length / 2 + 0.3, 0.52, w / 2 - 0.1, 0.35, 0.12, pillow),)))
    stand_m, lamp_m = m("wood", "plastic"), m("fabric", "plastic")
    for sx in (1,) if single else (-1, 1):
        x = sx * (w / 2 + 0.3)
        parts = [box(x, -length / 2 + 0.22, 0.0, 0.45, 0.4, 0.5, stand_m)]
        if rng.random() < 0.7:
            parts += lamp(x, -length / 2 + 0.22, 0.5, 0.45, m("metal"), lamp_m, 0.12)
        pieces.append(Piece(tuple(parts)))
    return _make_set("bed", "wall", tuple(pieces))


def _wardrobe(rng: np.random.Generator, m: _Palette) -> FurnitureSet:
    w, h = _u(rng, 0.9, 1.8), _u(rng, 1.9, 2.2)
    doors = 2 if w < 1.3 else 3
    return _make_set(
        "wardrobe", "wall", (Piece(tuple(cabinet(w, 0.6, h, m("wood", "plastic"), m("metal"), doors))),)
    )


def _kitchen(rng: np.random.Generator, m: _Palette) -> FurnitureSet:
    w = _u(rng, 1.8, 3.2)
    body, top, handle = m("wood", "plastic"), m("tile", "concrete", "plastic"), m("metal")
    counter = [box(0, 0, 0.0, w, 0.6, 0.86, body), box(0, 0.015, 0.86, w + 0.02, 0.63, 0.04, top)]
    counter += [
        box(-w / 2 + (k + 0.5) * w / max(2, int(w / 0.6)), 0.31, 0.6, 0.15, 0.02, 0.02, handle)
        for k in range(max(2, int(w / 0.6)))
    ]
    counter += clutter(rng, m, w, 0.5, 0.9, 4)
    upper = [box(0, -0.3 + 0.175, 1.45, w, 0.35, 0.7, body)]
    fridge = [
        box(w / 2 + 0.4, 0, 0.0, 0.7, 0.65, _u(rng, 1.75, 2.0), m("metal", "plastic")),
        box(w / 2 + 0.1, 0.34, 0.9, 0.03, 0.03, 0.5, handle),
    ]
    return _make_set("kitchen", "wall", (Piece(tuple(counter)), Piece(tuple(upper)), Piece(tuple(fridge))))


def _storage(rng: np.random.Generator, m: _Palette, units: int) -> FurnitureSet:
    w, d, h = _u(rng, 0.8, 1.2), _u(rng, 0.3, 0.45), _u(rng, 1.6, 2.1)
    frame = m("wood", "metal", "plastic")
    contents = m.all("books") if rng.random() < 0.6 else [m("plastic", "wood"), m("plastic")]
    boards = int(rng.integers(3, 6))
    pieces = []
    for k in range(units):
        x = (k - (units - 1) / 2) * w
        pieces.append(
            Piece(tuple(move_part(p, x, 0.0, 0.0) for p in shelf(rng, w, d, h, frame, contents, boards)))
        )
    kind = "storage" if units > 1 else "bookshelf"
    return _make_set(kind, "wall", tuple(pieces))


def _lounge(rng: np.random.Generator, m: _Palette) -> FurnitureSet:
    fabric = m("fabric")
    chair_parts = [move_part(p, -0.35, 0.0, 0.0) for p in sofa(0.85, 0.85, fabric, m("fabric"))]
    pieces = [Piece(tuple(chair_parts), movable=True)]
    pieces.append(
        Piece(
            tuple(
                move_part(p, 0.45, -0.1, 0.0) for p in table(0.45, 0.45, 0.5, m("wood", "glass"), m("metal"))
            )
        )
    )
    pieces.append(
        Piece(tuple(plant(0.45, 0.35, m("plastic", "concrete"), m("plant"), 0.16, _u(rng, 0.8, 1.4))))
    )
    return _make_set("lounge", "corner", tuple(pieces))


def _whiteboard(rng: np.random.Generator, m: _Palette) -> FurnitureSet:
    w, h = _u(rng, 1.4, 2.4), _u(rng, 0.9, 1.2)
    frame = m("metal")
    parts = (box(0, -0.01, 0.9, w, 0.03, h, m("plastic")), box(0, 0.01, 0.88, w, 0.07, 0.03, frame))
    return _make_set("whiteboard", "mounted", (Piece(parts),))


def _painting(rng: np.random.Generator, m: _Palette) -> FurnitureSet:
    w, h = _u(rng, 0.4, 1.2), _u(rng, 0.35, 0.9)
    art = m("wallpaper", "fabric", "books", "brick", "tile", "plant")
    parts = (
        box(0, 0.0, 1.75 - h / 2, w + 0.06, 0.03, h + 0.06, m("wood", "metal", "plastic")),
        box(0, 0.016, 1.75 - h / 2 + 0.03, w, 0.01, h, art),
    )
    return _make_set("painting", "mounted", (Piece(parts),))


def _plant(rng: np.random.Generator, m: _Palette) -> FurnitureSet:
    r = _u(rng, 0.14, 0.24)
    parts = plant(0.0, 0.0, m("plastic", "concrete", "wood"), m("plant"), r, _u(rng, 0.9, 1.7))
    return _make_set("plant", "corner", (Piece(tuple(parts)),))


def _lamp(rng: np.random.Generator, m: _Palette) -> FurnitureSet:
    parts = lamp(0.0, 0.0, 0.0, _u(rng, 1.4, 1.8), m("metal"), m("fabric", "plastic"), _u(rng, 0.15, 0.25))
    return _make_set("lamp", "corner", (Piece(tuple(parts)),))


def _boxes(rng: np.random.Generator, m: _Palette) -> FurnitureSet:
    card = m("plastic", "wood")
    parts: list[Part] = []
    z = 0.0
    for _ in range(int(rng.integers(1, 4))):
        s = _u(rng, 0.3, 0.55)
        parts.append(
            BoxPart(
                (_u(rng, -0.05, 0.05), _u(rng, -0.05, 0.05), z + s * 0.35),
                (s, s, s * 0.7),
                card,
                _u(rng, -0.3, 0.3),
            )
        )
        z += s * 0.7
    return _make_set("boxes", "wall", (Piece(tuple(parts)),))


def column_set(height: float, material: int, round_column: bool, size: float) -> FurnitureSet:
    """A floor-to-ceiling column (structure, not a library set: its height is the room's)."""
    part: Part = (
        CylinderPart((0.0, 0.0), size / 2, 0.0, height, material)
        if round_column
        else box(0, 0, 0.0, size, size, height, material)
    )
    return replace(_make_set("column", "centre", (Piece((part,)),)), name="column")


SET_KINDS = (
    "dining", "meeting", "desk", "sofa", "tv", "bed", "wardrobe", "kitchen", "storage", "bookshelf",
    "lounge", "whiteboard", "painting", "plant", "lamp", "boxes",
)  # fmt: skip
# Instances of each kind per library: few enough that scenes share them.
INSTANCES_PER_KIND = 3


@lru_cache(maxsize=4)
def furniture_library(materials: MaterialLibrary, seed: int) -> dict[str, tuple[FurnitureSet, ...]]:
    """INSTANCES_PER_KIND sets of every kind in SET_KINDS, a function of the seed only."""
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0xF0F0]))
    m = _Palette(materials, rng)
    builders = {
        "dining": lambda: _dining(rng, m, False),
        "meeting": lambda: _dining(rng, m, True),
        "desk": lambda: _desk(rng, m),
        "sofa": lambda: _sofa(rng, m),
        "tv": lambda: _tv(rng, m),
        "bed": lambda: _bed(rng, m),
        "wardrobe": lambda: _wardrobe(rng, m),
        "kitchen": lambda: _kitchen(rng, m),
        "storage": lambda: _storage(rng, m, int(rng.integers(2, 4))),
        "bookshelf": lambda: _storage(rng, m, 1),
        "lounge": lambda: _lounge(rng, m),
        "whiteboard": lambda: _whiteboard(rng, m),
        "painting": lambda: _painting(rng, m),
        "plant": lambda: _plant(rng, m),
        "lamp": lambda: _lamp(rng, m),
        "boxes": lambda: _boxes(rng, m),
    }
    library = {}
    for kind in SET_KINDS:
        sets = []
        for k in range(INSTANCES_PER_KIND):
            fs = builders[kind]()
            sets.append(replace(fs, name=f"{kind}_{k}"))
        library[kind] = tuple(sets)
    return library
