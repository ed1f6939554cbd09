"""A numpy ray caster for synthetic scenes: depth (camera z), textured Lambert colour, incidence angles.

Rays are the pixels of a pinhole camera with camera-frame direction (x/z, y/z, 1), so the ray
parameter t *is* the depth z. Three stages, each vectorised over pixels:

1. **Structure by cell traversal.** Walls, floors, ceilings, door jambs and lintels are the faces of the
   layout's cells (see layout.py). A ray inside a cell leaves it through the far slab of each axis, at
   t = min over axes of max((lo - o) / d, (hi - o) / d), whatever the origin; if the exit point lies in
   a portal the ray continues in the neighbouring cell, else it has hit that face. All rays start in the
   camera's cell, so the first step is over the whole image and later steps only over the rays seen
   through doors. This is exact and costs a few tens of array operations per frame.
2. **Furniture** (yaw-rotated boxes and vertical cylinders) against the depth buffer of stage 1. Only
   primitives of rooms that some ray reached are considered; each is clipped to the near plane and
   projected to its screen rectangle, skipped when it is behind everything already in that rectangle
   (nearest first, so near furniture hides far furniture), and otherwise slab/quadric-tested on the
   rays of its rectangle only.
3. **Deferred shading** from the per-pixel surface id: normal, texture coordinates (metres along the
   surface), a texel of the material's atlas at a blur level chosen from the pixel footprint, and
   ambient + Lambert lighting from the lights of the surface's room.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from model.data.synthetic.scene import Scene
from model.data.synthetic.textures import MIP_LEVELS, TEXTURE_SIZE
from model.geometry.frame import Intrinsics

# Box edges as corner index pairs (corner bits: x, y, z), for near-plane clipping.
_EDGES = np.array([(a, a | bit) for bit in (1, 2, 4) for a in range(8) if not a & bit], dtype=np.int64)
_CORNER_SIGNS = np.array([[(k >> i & 1) * 2 - 1 for i in range(3)] for k in range(8)], dtype=np.float64)
# Texture coordinates are shifted by this many repeats so they are positive before truncation.
_UV_OFFSET = 4096.0


@dataclass(frozen=True, eq=False)
class RenderResult:
    """What the camera sees, before sensor noise.

    depth: [H x W] float32 metres along the optical axis (0 where nothing is hit; never in a closed plan).
    color: [H x W x 3] float32 in [0, 1] (a view of channel-planar memory).
    cos_incidence: [H x W] float32, |cos| of the angle between the ray and the surface normal.
    surface: [H x W] int32 surface id (cell * 6 + face for structure, then boxes, then cylinders).
    """

    depth: np.ndarray
    color: np.ndarray
    cos_incidence: np.ndarray
    surface: np.ndarray


class Renderer:
    """Renders one scene for one camera (intrinsics and image size); reuse it for every frame.

    render(pose) takes a [4 x 4] camera->world pose (OpenCV camera axes, world z up); the camera must be
    inside a cell of the layout.
    """

    def __init__(
        self, scene: Scene, intrinsics: Intrinsics, width: int, height: int, near: float = 0.05
    ) -> None:
        self.scene = scene
        self.intrinsics = intrinsics
        self.width, self.height = width, height
        self.near = near  # furniture closer than this (metres) is not drawn
        u = (np.arange(width, dtype=np.float64) - intrinsics.cx) / intrinsics.fx
        v = (np.arange(height, dtype=np.float64) - intrinsics.cy) / intrinsics.fy
        rays = np.stack(np.broadcast_arrays(u[None, :], v[:, None], np.ones((1, 1))), axis=0).reshape(3, -1)
        self._rays = rays.astype(np.float32)  # [3 x N] camera frame
        self._inv_norm = (1.0 / np.linalg.norm(rays, axis=0)).astype(np.float32)
        self._build_structure_tables()
        self._build_primitive_tables()

    # -- tables --------------------------------------------------------------------------------------

    def _build_structure_tables(self) -> None:
        layout = self.scene.layout
        self._cells = layout.cell_bounds.astype(np.float64)
        self._cell_room = layout.cell_room
        self._num_rooms = len(layout.rooms)
        # portals[cell][face] -> list of (lo, hi, top, neighbour)
        self._portals: list[dict[int, list[tuple[float, float, float, int]]]] = [
            {} for _ in range(len(self._cells))
        ]
        for p in layout.portals:
            self._portals[p.cell].setdefault(p.face, []).append((p.lo, p.hi, p.top, p.neighbour))

    def _build_primitive_tables(self) -> None:
        scene, prims = self.scene, self.scene.prims
        cells = len(self._cells)
        self._box0 = 6 * cells
        self._cyl0 = self._box0 + len(prims.box_yaw)
        total = self._cyl0 + len(prims.cyl_radius)
        material = np.zeros(total, dtype=np.int32)
        room = np.zeros(total, dtype=np.int32)
        normal = np.zeros((3, total), dtype=np.float32)
        axis = np.zeros(total, dtype=np.int8)
        # -1 (not 0) where there is no skirting: floor hits have z = +-1e-7.
        skirt_height = np.full(total, -1.0, dtype=np.float32)
        skirt_material = np.zeros(total, dtype=np.int32)
        rooms = scene.layout.rooms
        for c in range(cells):
            r = rooms[int(self._cell_room[c])]
            frame = scene.layout.doors[c - len(rooms)].frame_material if c >= len(rooms) else -1
            for f in range(6):
                s = 6 * c + f
                material[s] = (
                    r.floor_material if f == 4 else r.ceiling_material if f == 5 else r.wall_material
                )
                if frame >= 0 and f != 4:
                    material[s] = frame  # door jambs and lintel
                elif f < 4 and r.skirting_height > 0:
                    skirt_height[s], skirt_material[s] = r.skirting_height, r.skirting_material
                room[s] = self._cell_room[c]
                axis[s] = f // 2
                normal[f // 2, s] = 1.0 if f % 2 == 0 else -1.0  # faces look into their cell
        self._skirt_height, self._skirt_material = skirt_height, skirt_material
        self._any_skirting = bool((skirt_height > 0).any())
        material[self._box0 : self._cyl0], room[self._box0 : self._cyl0] = prims.box_material, prims.box_room
        material[self._cyl0 :], room[self._cyl0 :] = prims.cyl_material, prims.cyl_room
        self._material, self._room, self._normal, self._axis = material, room, normal, axis
        # Per-primitive scalars for the intersection loop and the shading gathers.
        self._box_cos = np.cos(prims.box_yaw)
        self._box_sin = np.sin(prims.box_yaw)
        self._box_rotated = np.abs(np.sin(2 * prims.box_yaw)) > 1e-9
        # A box turned by a multiple of 90 degrees is an axis-aligned box with swapped half sizes.
        swap = np.abs(self._box_sin) > 0.5
        self._box_aabb_half = np.where(swap[:, None], prims.box_half[:, [1, 0, 2]], prims.box_half)
        # World corners of every primitive (the box itself, or a cylinder's bounding box): [K x 8 x 3].
        local = prims.box_half[:, None, :] * _CORNER_SIGNS[None]
        c, s = self._box_cos[:, None], self._box_sin[:, None]
        box_corners = np.stack(
            [c * local[..., 0] - s * local[..., 1], s * local[..., 0] + c * local[..., 1], local[..., 2]],
            axis=-1,
        )
        box_corners += prims.box_centre[:, None, :]
        cyl_centre = np.concatenate([prims.cyl_centre, prims.cyl_z.mean(axis=1, keepdims=True)], axis=1)
        cyl_half = np.concatenate(
            [prims.cyl_radius[:, None].repeat(2, 1), 0.5 * np.diff(prims.cyl_z, axis=1)], axis=1
        )
        cyl_corners = cyl_centre[:, None, :] + cyl_half[:, None, :] * _CORNER_SIGNS[None]
        self._corners = np.concatenate([box_corners, cyl_corners], axis=0).reshape(-1, 8, 3)
        self._prim_room = np.concatenate([prims.box_room, prims.cyl_room])
        # Per-surface gather tables for shading boxes and cylinders (float32, indexed by primitive).
        self._bc = prims.box_centre.astype(np.float32)
        self._bh = prims.box_half.astype(np.float32)
        self._bcs = np.stack([self._box_cos, self._box_sin]).astype(np.float32)
        self._cc = prims.cyl_centre.astype(np.float32)
        self._cr = prims.cyl_radius.astype(np.float32)
        self._cz = prims.cyl_z.astype(np.float32)

    # -- rendering -----------------------------------------------------------------------------------

    def render(self, pose: np.ndarray) -> RenderResult:
        """Render the view of a camera->world pose [4 x 4]."""
        pose = np.asarray(pose, dtype=np.float64)
        origin = pose[:3, 3]
        start = self.scene.layout.cell_at(float(origin[0]), float(origin[1]))
        if start < 0 or not 0.0 < origin[2] < self._cells[start, 5]:
            raise ValueError(f"camera at {origin.tolist()} is outside the floor plan of {self.scene.name}")
        d = pose[:3, :3].astype(np.float32) @ self._rays  # [3 x N] world directions
        with np.errstate(divide="ignore"):
            inv = 1.0 / np.where(np.abs(d) < 1e-12, np.float32(1e-12), d)
        depth, surface, visited = self._traverse(origin, d, inv, start)
        self._furniture(origin, pose[:3, :3], d, inv, depth, surface, visited)
        color, cos_inc = self._shade(origin, d, depth, surface)
        h, w = self.height, self.width
        # A [H x W x 3] view of the planar colour (np.ascontiguousarray it when interleaved memory matters).
        return RenderResult(
            depth.reshape(h, w),
            color.reshape(3, h, w).transpose(1, 2, 0),
            cos_inc.reshape(h, w),
            surface.reshape(h, w),
        )

    def _traverse(
        self, o: np.ndarray, d: np.ndarray, inv: np.ndarray, start: int
    ) -> tuple[np.ndarray, np.ndarray, set[int]]:
        """Stage 1: depth [N] and surface [N] of the structure, and the cells rays entered."""
        n = d.shape[1]
        depth = np.empty(n, dtype=np.float32)
        surface = np.empty(n, dtype=np.int32)
        ox, oy, oz = (float(v) for v in o)
        queue: list[tuple[int, np.ndarray | None]] = [(start, None)]
        visited: set[int] = set()
        steps = 0
        while queue and steps < 256:
            steps += 1
            cell, idx = queue.pop()
            visited.add(cell)
            x0, y0, z0, x1, y1, z1 = self._cells[cell]
            if idx is None:
                dx, dy, dz = d
                ix, iy, iz = inv
                tx = np.maximum((x0 - ox) * ix, (x1 - ox) * ix)
                ty = np.maximum((y0 - oy) * iy, (y1 - oy) * iy)
                tz = np.maximum((z0 - oz) * iz, (z1 - oz) * iz)
            else:
                # Dividing the gathered directions is cheaper than gathering the inverses too.
                dx, dy, dz = np.take(d, idx, axis=1)
                with np.errstate(divide="ignore", invalid="ignore"):
                    tx = np.maximum((x0 - ox) / dx, (x1 - ox) / dx)
                    ty = np.maximum((y0 - oy) / dy, (y1 - oy) / dy)
                    tz = np.maximum((z0 - oz) / dz, (z1 - oz) / dz)
            t = np.minimum(np.minimum(tx, ty), tz)
            is_x = tx == t
            is_y = (ty == t) & ~is_x
            positive = np.where(is_x, dx, np.where(is_y, dy, dz)) > 0
            face = (4 - 4 * is_x.view(np.int8) - 2 * is_y.view(np.int8) + positive.view(np.int8)).astype(
                np.int32
            )
            for f, portals in self._portals[cell].items():
                sel = np.flatnonzero(face == f)
                if len(sel) == 0:
                    continue
                ts = t[sel]
                along = oy + ts * dy[sel] if f < 2 else ox + ts * dx[sel]
                height = oz + ts * dz[sel]
                for lo, hi, top, neighbour in portals:
                    through = (along >= lo) & (along <= hi) & (height <= top)
                    passed = sel[through]
                    if len(passed):
                        queue.append((neighbour, passed if idx is None else idx[passed]))
            if idx is None:
                depth[:] = t
                surface[:] = face + 6 * cell
            else:
                depth[idx] = t
                surface[idx] = face + 6 * cell
        return depth, surface, visited

    def _screen_boxes(
        self, o: np.ndarray, rotation: np.ndarray, candidates: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Near depth [K] and pixel windows [K x 4] (r0, r1, c0, c1) of the near-clipped primitives."""
        k = self.intrinsics
        cam = (self._corners[candidates] - o) @ rotation  # [K x 8 x 3] camera frame
        a, b = cam[:, _EDGES[:, 0]], cam[:, _EDGES[:, 1]]
        za, zb = a[..., 2], b[..., 2]
        crossing = (za < self.near) != (zb < self.near)
        with np.errstate(divide="ignore", invalid="ignore"):
            s = np.where(crossing, (self.near - za) / (zb - za), 0.0)
        points = np.concatenate([cam, a + s[..., None] * (b - a)], axis=1)
        valid = np.concatenate([cam[..., 2] >= self.near, crossing], axis=1)
        z = np.where(valid, points[..., 2], 1.0)
        u = k.fx * points[..., 0] / z + k.cx
        v = k.fy * points[..., 1] / z + k.cy
        big = np.inf
        umin, umax = np.where(valid, u, big).min(1), np.where(valid, u, -big).max(1)
        vmin, vmax = np.where(valid, v, big).min(1), np.where(valid, v, -big).max(1)
        near = np.where(valid, points[..., 2], big).min(1)
        with np.errstate(invalid="ignore"):
            window = np.stack(
                [
                    np.clip(np.floor(vmin), 0, self.height),
                    np.clip(np.ceil(vmax) + 1, 0, self.height),
                    np.clip(np.floor(umin), 0, self.width),
                    np.clip(np.ceil(umax) + 1, 0, self.width),
                ],
                axis=1,
            )
        window = np.nan_to_num(window, nan=0.0).astype(np.int64)
        return near, window

    def _furniture(
        self,
        o: np.ndarray,
        rotation: np.ndarray,
        d: np.ndarray,
        inv: np.ndarray,
        depth: np.ndarray,
        surface: np.ndarray,
        visited: set[int],
    ) -> None:
        """Stage 2: furniture into the depth and surface buffers [N] (in place)."""
        rooms = [c for c in visited if c < self._num_rooms]
        candidates = np.flatnonzero(np.isin(self._prim_room, rooms))
        if len(candidates) == 0:
            return
        near, window = self._screen_boxes(o, rotation, candidates)
        keep = np.isfinite(near) & (window[:, 1] > window[:, 0]) & (window[:, 3] > window[:, 2])
        order = np.argsort(near[keep], kind="stable")
        candidates, near, window = candidates[keep][order], near[keep][order], window[keep][order]
        h, w = self.height, self.width
        zbuf, sbuf = depth.reshape(h, w), surface.reshape(h, w)
        dx2, dy2, dz2 = (a.reshape(h, w) for a in d)
        ix2, iy2, iz2 = (a.reshape(h, w) for a in inv)
        n_box = len(self._box_cos)
        ox, oy, oz = (float(v) for v in o)
        for prim, z_near, (r0, r1, c0, c1) in zip(
            candidates.tolist(), near.tolist(), window.tolist(), strict=True
        ):
            zwin = zbuf[r0:r1, c0:c1]
            if z_near >= zwin.max():
                continue  # hidden behind what is already there
            if prim < n_box:
                t = self._hit_box(
                    prim,
                    ox,
                    oy,
                    oz,
                    dx2[r0:r1, c0:c1],
                    dy2[r0:r1, c0:c1],
                    dz2[r0:r1, c0:c1],
                    ix2[r0:r1, c0:c1],
                    iy2[r0:r1, c0:c1],
                    iz2[r0:r1, c0:c1],
                )
                sid = self._box0 + prim
            else:
                t = self._hit_cylinder(
                    prim - n_box,
                    ox,
                    oy,
                    oz,
                    dx2[r0:r1, c0:c1],
                    dy2[r0:r1, c0:c1],
                    dz2[r0:r1, c0:c1],
                    iz2[r0:r1, c0:c1],
                )
                sid = self._cyl0 + prim - n_box
            hit = t < zwin
            np.copyto(zwin, t, where=hit)
            np.copyto(sbuf[r0:r1, c0:c1], sid, where=hit)

    def _hit_box(
        self,
        k: int,
        ox: float,
        oy: float,
        oz: float,
        dx: np.ndarray,
        dy: np.ndarray,
        dz: np.ndarray,
        ix: np.ndarray,
        iy: np.ndarray,
        iz: np.ndarray,
    ) -> np.ndarray:
        """Entry t of box k for the window's rays (inf where missed)."""
        cx, cy, cz = self.scene.prims.box_centre[k]
        if self._box_rotated[k]:
            c, s = float(self._box_cos[k]), float(self._box_sin[k])
            hx, hy, hz = self.scene.prims.box_half[k]
            lx, ly = c * (ox - cx) + s * (oy - cy), -s * (ox - cx) + c * (oy - cy)
            with np.errstate(divide="ignore"):
                ix = 1.0 / (c * dx + s * dy)
                iy = 1.0 / (c * dy - s * dx)
            lo, hi = (-hx - lx, -hy - ly), (hx - lx, hy - ly)
        else:
            hx, hy, hz = self._box_aabb_half[k]
            lo, hi = (cx - hx - ox, cy - hy - oy), (cx + hx - ox, cy + hy - oy)
        a, b = lo[0] * ix, hi[0] * ix
        t_near, t_far = np.minimum(a, b), np.maximum(a, b)
        a, b = lo[1] * iy, hi[1] * iy
        np.maximum(t_near, np.minimum(a, b), out=t_near)
        np.minimum(t_far, np.maximum(a, b), out=t_far)
        a, b = (cz - hz - oz) * iz, (cz + hz - oz) * iz
        np.maximum(t_near, np.minimum(a, b), out=t_near)
        np.minimum(t_far, np.maximum(a, b), out=t_far)
        miss = (t_near > t_far) | (t_near < self.near)
        t_near[miss] = np.inf
        return t_near

    def _hit_cylinder(
        self,
        k: int,
        ox: float,
        oy: float,
        oz: float,
        dx: np.ndarray,
        dy: np.ndarray,
        dz: np.ndarray,
        iz: np.ndarray,
    ) -> np.ndarray:
        """First t of cylinder k (side or the cap facing the camera) for the window's rays (inf where missed)."""
        (cx, cy), r = self.scene.prims.cyl_centre[k], float(self.scene.prims.cyl_radius[k])
        z0, z1 = self.scene.prims.cyl_z[k]
        px, py = ox - cx, oy - cy
        a = dx * dx + dy * dy
        b = px * dx + py * dy
        disc = b * b - a * (px * px + py * py - r * r)
        with np.errstate(invalid="ignore", divide="ignore"):
            t = (-b - np.sqrt(disc)) / a
        z = oz + t * dz
        side = (disc >= 0) & (z >= z0) & (z <= z1) & (t > self.near)
        t = np.where(side, t, np.float32(np.inf))
        cap_z = z1 if oz > z1 else z0 if oz < z0 else None
        if cap_z is not None:
            tc = (cap_z - oz) * iz
            hx, hy = px + tc * dx, py + tc * dy
            cap = (hx * hx + hy * hy <= r * r) & (tc > self.near) & (tc < t)
            np.copyto(t, tc, where=cap)
        return t

    def _shade(
        self, o: np.ndarray, d: np.ndarray, depth: np.ndarray, surface: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Stage 3: colour [3 x N] float32 in [0, 1] (planar: per-channel arrays stay contiguous) and
        |cos incidence| [N]."""
        ox, oy, oz = (float(v) for v in o)
        px, py, pz = ox + depth * d[0], oy + depth * d[1], oz + depth * d[2]
        nx, ny, nz = np.take(self._normal, surface, axis=1)
        axis = np.take(self._axis, surface)
        u = np.where(axis == 0, py, px)
        v = np.where(axis == 2, py, pz)
        boxes = np.flatnonzero((surface >= self._box0) & (surface < self._cyl0))
        if len(boxes):
            self._shade_boxes(boxes, surface[boxes] - self._box0, px, py, pz, nx, ny, nz, u, v)
        cyls = np.flatnonzero(surface >= self._cyl0)
        if len(cyls):
            self._shade_cylinders(cyls, surface[cyls] - self._cyl0, px, py, pz, nx, ny, nz, u, v)
        cos_inc = np.abs(nx * d[0] + ny * d[1] + nz * d[2]) * self._inv_norm
        # Texture: the blur level follows the texels one pixel covers (more at a slant).
        material = np.take(self._material, surface)
        if self._any_skirting:
            skirting = pz < np.take(self._skirt_height, surface)
            np.copyto(material, np.take(self._skirt_material, surface), where=skirting)
        tpm = np.take(self.scene.materials.texels_per_metre, material)
        footprint = depth * tpm / (np.float32(self.intrinsics.fx) * np.maximum(cos_inc, np.float32(0.25)))
        level = (
            (footprint > 1.5).view(np.int8)
            + (footprint > 3.0).view(np.int8)
            + (footprint > 6.0).view(np.int8)
        )
        mask = TEXTURE_SIZE - 1
        iu = (u * tpm + np.float32(_UV_OFFSET * TEXTURE_SIZE)).astype(np.int32) & mask
        iv = (v * tpm + np.float32(_UV_OFFSET * TEXTURE_SIZE)).astype(np.int32) & mask
        texel = ((material * MIP_LEVELS + level) * TEXTURE_SIZE + iv) * TEXTURE_SIZE + iu
        albedo = np.take(self.scene.materials.atlas_planar, texel, axis=1)  # [3 x N] uint8
        # Lambert from the lights of the surface's room (no shadows; lights stay in their room). The room
        # with most pixels is shaded over the whole image with scalar light positions, then the pixels
        # of other rooms are redone on their own.
        room = np.take(self._room, surface)
        counts = np.bincount(room, minlength=self._num_rooms)
        main = int(counts.argmax())
        shade = self._lambert(main, px, py, pz, nx, ny, nz)
        for other in np.flatnonzero(counts).tolist():
            if other != main:
                sel = np.flatnonzero(room == other)
                shade[sel] = self._lambert(other, px[sel], py[sel], pz[sel], nx[sel], ny[sel], nz[sel])
        light = self.scene.lighting
        scale = light.gain / np.float32(255.0)
        ambient, colour = light.ambient * scale, light.colour * scale
        color = albedo * (ambient[:, None] + colour[:, None] * shade[None, :])
        np.minimum(color, np.float32(1.0), out=color)
        return color, cos_inc

    def _lambert(
        self,
        room: int,
        px: np.ndarray,
        py: np.ndarray,
        pz: np.ndarray,
        nx: np.ndarray,
        ny: np.ndarray,
        nz: np.ndarray,
    ) -> np.ndarray:
        """Sum over the lights of one room of strength * cos / (distance * (1 + distance^2 / falloff^2)) [K]."""
        light = self.scene.lighting
        inv_falloff2 = np.float32(1.0 / light.falloff**2)
        shade = np.zeros_like(px)
        for (lx, ly, lz), strength in zip(
            light.positions[room].tolist(), light.intensities[room].tolist(), strict=True
        ):
            if strength <= 0.0:
                continue
            dx, dy, dz = lx - px, ly - py, lz - pz
            dist2 = dx * dx
            dist2 += dy * dy
            dist2 += dz * dz
            dot = nx * dx
            dot += ny * dy
            dot += nz * dz
            np.maximum(dot, 0.0, out=dot)
            falloff = dist2 * inv_falloff2
            falloff += 1.0
            falloff *= np.sqrt(dist2)
            falloff *= np.float32(1.0 / strength)
            dot /= falloff
            shade += dot
        return shade

    def _shade_boxes(
        self,
        idx: np.ndarray,
        k: np.ndarray,
        px: np.ndarray,
        py: np.ndarray,
        pz: np.ndarray,
        nx: np.ndarray,
        ny: np.ndarray,
        nz: np.ndarray,
        u: np.ndarray,
        v: np.ndarray,
    ) -> None:
        """Normals and texture coordinates of box pixels (in place), from the hit point in box coordinates."""
        c, s = self._bcs[0][k], self._bcs[1][k]
        wx, wy = px[idx] - self._bc[k, 0], py[idx] - self._bc[k, 1]
        qx, qy, qz = c * wx + s * wy, c * wy - s * wx, pz[idx] - self._bc[k, 2]
        h = self._bh[k]
        rx, ry, rz = np.abs(qx) / h[:, 0], np.abs(qy) / h[:, 1], np.abs(qz) / h[:, 2]
        on_x = (rx >= ry) & (rx >= rz)
        on_y = ~on_x & (ry >= rz)
        on_z = ~on_x & ~on_y
        sx, sy, sz = np.sign(qx) * on_x, np.sign(qy) * on_y, np.sign(qz) * on_z
        nx[idx], ny[idx], nz[idx] = c * sx - s * sy, s * sx + c * sy, sz
        u[idx] = np.where(on_x, qy, qx)
        v[idx] = np.where(on_z, qy, qz)

    def _shade_cylinders(
        self,
        idx: np.ndarray,
        k: np.ndarray,
        px: np.ndarray,
        py: np.ndarray,
        pz: np.ndarray,
        nx: np.ndarray,
        ny: np.ndarray,
        nz: np.ndarray,
        u: np.ndarray,
        v: np.ndarray,
    ) -> None:
        """Normals and texture coordinates of cylinder pixels (in place): side or cap."""
        wx, wy, z = px[idx] - self._cc[k, 0], py[idx] - self._cc[k, 1], pz[idx]
        r = self._cr[k]
        top, bottom = np.abs(z - self._cz[k, 1]) < 1e-3, np.abs(z - self._cz[k, 0]) < 1e-3
        cap = (top | bottom) & (wx * wx + wy * wy < (r * 0.999) ** 2)
        inv_r = 1.0 / r
        nx[idx] = np.where(cap, 0.0, wx * inv_r)
        ny[idx] = np.where(cap, 0.0, wy * inv_r)
        nz[idx] = np.where(cap, np.where(top, 1.0, -1.0), 0.0)
        u[idx] = np.where(cap, wx, np.arctan2(wy, wx) * r)
        v[idx] = np.where(cap, wy, z)


def kinect_intrinsics(width: int, height: int) -> Intrinsics:
    """A Kinect v1 depth camera (fx = fy = 525 at 640 x 480) scaled to width x height."""
    return Intrinsics(525.0, 525.0, 319.5, 239.5).scaled(width / 640.0, height / 480.0)


def look_pose(position: np.ndarray, yaw: float, pitch: float = 0.0, roll: float = 0.0) -> np.ndarray:
    """Camera->world pose [4 x 4] of a camera at position [3] (world z up) looking along heading ``yaw``.

    yaw: radians from +x towards +y; pitch: radians, positive looks up; roll: radians about the
    optical axis (positive turns the image clockwise). OpenCV camera axes: x right, y down, z forward.
    """
    cy, sy, cp, sp = math.cos(yaw), math.sin(yaw), math.cos(pitch), math.sin(pitch)
    forward = np.array([cp * cy, cp * sy, sp])
    right = np.array([sy, -cy, 0.0])
    down = np.cross(forward, right)
    if roll:
        cr, sr = math.cos(roll), math.sin(roll)
        right, down = cr * right + sr * down, -sr * right + cr * down
    pose = np.eye(4)
    pose[:3, 0], pose[:3, 1], pose[:3, 2], pose[:3, 3] = right, down, forward, position
    return pose
