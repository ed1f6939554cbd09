"""Furniture primitives: yaw-rotated boxes and vertical cylinders, and their packed arrays.

These are the only shapes the renderer knows besides the cells of the floor plan. Coordinates are
metres; a part's frame is whatever frame it is built in (an item's, a set's, or the world: z up).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np


@dataclass(frozen=True)
class BoxPart:
    """A box rotated by ``yaw`` (radians, about z): centre (x, y, z) and full size (sx, sy, sz), metres."""

    centre: tuple[float, float, float]
    size: tuple[float, float, float]
    material: int
    yaw: float = 0.0


@dataclass(frozen=True)
class CylinderPart:
    """A vertical cylinder: axis at (x, y), radius, from z0 up to z1, metres."""

    centre: tuple[float, float]
    radius: float
    z0: float
    z1: float
    material: int


Part = BoxPart | CylinderPart


def move_part(part: Part, x: float, y: float, yaw: float) -> Part:
    """The part rotated by yaw about the origin's vertical axis, then shifted by (x, y)."""
    c, s = math.cos(yaw), math.sin(yaw)
    px, py = part.centre[0], part.centre[1]
    nx, ny = x + c * px - s * py, y + s * px + c * py
    if isinstance(part, BoxPart):
        return replace(part, centre=(nx, ny, part.centre[2]), yaw=part.yaw + yaw)
    return replace(part, centre=(nx, ny))


def part_height(part: Part) -> tuple[float, float]:
    """(bottom, top) z of a part."""
    if isinstance(part, BoxPart):
        return part.centre[2] - part.size[2] / 2, part.centre[2] + part.size[2] / 2
    return part.z0, part.z1


def part_footprint(part: Part) -> tuple[float, float, float, float]:
    """(x0, y0, x1, y1) bounds of a part's footprint."""
    if isinstance(part, CylinderPart):
        (x, y), r = part.centre, part.radius
        return x - r, y - r, x + r, y + r
    c, s = abs(math.cos(part.yaw)), abs(math.sin(part.yaw))
    hx = 0.5 * (c * part.size[0] + s * part.size[1])
    hy = 0.5 * (s * part.size[0] + c * part.size[1])
    return part.centre[0] - hx, part.centre[1] - hy, part.centre[0] + hx, part.centre[1] + hy


@dataclass(frozen=True, eq=False)
class Primitives:
    """All furniture of a scene, packed for the renderer and the free-space map.

    box_centre [P x 3], box_half [P x 3] (half sizes), box_yaw [P] float64; box_material, box_room [P] int64.
    cyl_centre [Q x 2], cyl_radius [Q], cyl_z [Q x 2] (z0, z1) float64; cyl_material, cyl_room [Q] int64.
    """

    box_centre: np.ndarray
    box_half: np.ndarray
    box_yaw: np.ndarray
    box_material: np.ndarray
    box_room: np.ndarray
    cyl_centre: np.ndarray
    cyl_radius: np.ndarray
    cyl_z: np.ndarray
    cyl_material: np.ndarray
    cyl_room: np.ndarray

    @staticmethod
    def from_parts(parts: list[tuple[Part, int]]) -> Primitives:
        """Pack (world part, room index) pairs."""
        boxes = [(p, r) for p, r in parts if isinstance(p, BoxPart)]
        cyls = [(p, r) for p, r in parts if isinstance(p, CylinderPart)]
        return Primitives(
            box_centre=np.array([p.centre for p, _ in boxes], dtype=np.float64).reshape(-1, 3),
            box_half=np.array([p.size for p, _ in boxes], dtype=np.float64).reshape(-1, 3) / 2,
            box_yaw=np.array([p.yaw for p, _ in boxes], dtype=np.float64),
            box_material=np.array([p.material for p, _ in boxes], dtype=np.int64),
            box_room=np.array([r for _, r in boxes], dtype=np.int64),
            cyl_centre=np.array([p.centre for p, _ in cyls], dtype=np.float64).reshape(-1, 2),
            cyl_radius=np.array([p.radius for p, _ in cyls], dtype=np.float64),
            cyl_z=np.array([(p.z0, p.z1) for p, _ in cyls], dtype=np.float64).reshape(-1, 2),
            cyl_material=np.array([p.material for p, _ in cyls], dtype=np.int64),
            cyl_room=np.array([r for _, r in cyls], dtype=np.int64),
        )

    @property
    def count(self) -> int:
        return len(self.box_yaw) + len(self.cyl_radius)
