"""Where a camera (a person holding it) may stand: a 2D clearance map of the floor plan.

The map rasterises the cells of a layout (rooms and door openings) on a square grid and marks the
footprint of every furniture primitive as an obstacle, whatever its height (nobody walks over a
table). ``clearance`` is the distance from a grid cell to the nearest wall or obstacle; cameras keep a
minimum clearance, so they are never inside furniture or walls. Furniture placement uses the same map
to check that a room's doors stay connected.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.ndimage import distance_transform_edt

from model.data.synthetic.layout import Layout
from model.data.synthetic.primitives import Primitives

# Flat things (rugs) are walked over.
MIN_OBSTACLE_TOP = 0.05


@dataclass(frozen=True, eq=False)
class FreeSpace:
    """A clearance map.

    origin: (x, y) of the centre of grid cell [0, 0], metres; resolution: metres per grid cell.
    inside: [Gy x Gx] bool, cell centre inside a room or door cell.
    clearance: [Gy x Gx] float32 metres to the nearest wall or obstacle (0 outside and on obstacles).
    """

    origin: tuple[float, float]
    resolution: float
    inside: np.ndarray
    clearance: np.ndarray

    def index(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Grid (row, column) of points xy [N x 2], clipped to the grid."""
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        col = np.clip(np.round((xy[:, 0] - self.origin[0]) / self.resolution), 0, self.inside.shape[1] - 1)
        row = np.clip(np.round((xy[:, 1] - self.origin[1]) / self.resolution), 0, self.inside.shape[0] - 1)
        return row.astype(np.int64), col.astype(np.int64)

    def point(self, row: np.ndarray, col: np.ndarray) -> np.ndarray:
        """World xy [N x 2] of grid cells."""
        return np.stack(
            [
                self.origin[0] + np.asarray(col) * self.resolution,
                self.origin[1] + np.asarray(row) * self.resolution,
            ],
            axis=-1,
        )

    def clearance_at(self, xy: np.ndarray) -> np.ndarray:
        """Clearance [N] of points xy [N x 2] (nearest grid cell)."""
        row, col = self.index(xy)
        return self.clearance[row, col]


def _grid(layout: Layout, resolution: float) -> tuple[tuple[float, float], np.ndarray, np.ndarray]:
    # A border of outside cells, so the distance transform sees the outer walls.
    b, pad = layout.bounds, 2 * resolution
    xs = np.arange(b.x0 - pad + resolution / 2, b.x1 + pad, resolution)
    ys = np.arange(b.y0 - pad + resolution / 2, b.y1 + pad, resolution)
    return (float(xs[0]), float(ys[0])), xs, ys


def obstacle_mask(prims: Primitives, xs: np.ndarray, ys: np.ndarray, inflate: float = 0.0) -> np.ndarray:
    """[len(ys) x len(xs)] bool: grid points covered by a primitive footprint (grown by ``inflate``)."""
    mask = np.zeros((len(ys), len(xs)), dtype=bool)
    res = xs[1] - xs[0] if len(xs) > 1 else 1.0

    def window(x0: float, y0: float, x1: float, y1: float) -> tuple[slice, slice]:
        c0, c1 = np.searchsorted(xs, x0 - res), np.searchsorted(xs, x1 + res)
        r0, r1 = np.searchsorted(ys, y0 - res), np.searchsorted(ys, y1 + res)
        return slice(r0, r1), slice(c0, c1)

    for k in range(len(prims.box_yaw)):
        (cx, cy, cz), (hx, hy, hz) = prims.box_centre[k], prims.box_half[k]
        if cz + hz < MIN_OBSTACLE_TOP:
            continue
        hx, hy = hx + inflate, hy + inflate
        reach = float(np.hypot(hx, hy))
        rows, cols = window(cx - reach, cy - reach, cx + reach, cy + reach)
        gx, gy = xs[cols][None, :] - cx, ys[rows][:, None] - cy
        c, s = np.cos(prims.box_yaw[k]), np.sin(prims.box_yaw[k])
        lx, ly = c * gx + s * gy, -s * gx + c * gy
        mask[rows, cols] |= (np.abs(lx) <= hx) & (np.abs(ly) <= hy)
    for k in range(len(prims.cyl_radius)):
        (cx, cy), r = prims.cyl_centre[k], prims.cyl_radius[k] + inflate
        if prims.cyl_z[k, 1] < MIN_OBSTACLE_TOP:
            continue
        rows, cols = window(cx - r, cy - r, cx + r, cy + r)
        gx, gy = xs[cols][None, :] - cx, ys[rows][:, None] - cy
        mask[rows, cols] |= gx * gx + gy * gy <= r * r
    return mask


def build_free_space(layout: Layout, prims: Primitives, resolution: float = 0.05) -> FreeSpace:
    """The clearance map of a scene (layout + furniture)."""
    origin, xs, ys = _grid(layout, resolution)
    inside = np.zeros((len(ys), len(xs)), dtype=bool)
    for x0, y0, _, x1, y1, _ in layout.cell_bounds:
        inside[np.ix_((ys >= y0) & (ys <= y1), (xs >= x0) & (xs <= x1))] = True
    free = inside & ~obstacle_mask(prims, xs, ys)
    # The transform measures between cell centres; the true boundary is half a cell nearer.
    clearance = np.maximum(distance_transform_edt(free) * resolution - resolution / 2, 0.0).astype(np.float32)
    return FreeSpace(origin, resolution, inside, clearance)
