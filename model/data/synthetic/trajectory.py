"""Hand-held camera paths through a scene: a person walks room to room, looking around, and comes back.

The walk is a depth-first tour of the room graph (rooms joined by doors): it enters a room, walks to
the room's most open spot (its *anchor*), turns on the spot by at least half a turn, walks on to the
next room and, when a branch of the plan is done, walks back the way it came. Every room with a child
is therefore visited again later from another direction, and because both visits stand on the same
anchor and each sweeps >= 180 degrees (two such arcs always share a heading), some pair of frames far
apart in time shares position and heading: loop-closure positives.

Paths are shortest paths on the free-space grid (freespace.py) with a cost that favours open floor
(the middle of doors and corridors), smoothed, and never closer than ``clearance`` to walls or furniture.
The camera height follows the person (1.2-1.7 m) with a slow sway, the heading follows the walking
direction plus side-to-side sweeps, the pitch looks down (as real recordings do) and varies, and the roll wobbles a
little. Poses are camera->world [4 x 4] (world z up, OpenCV camera axes).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.ndimage import gaussian_filter1d
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra

from model.data.synthetic.freespace import FreeSpace, build_free_space
from model.data.synthetic.raycast import look_pose
from model.data.synthetic.scene import Scene


@dataclass(frozen=True)
class TrajectoryConfig:
    """How the person walks (metres, seconds, radians)."""

    clearance: float = 0.4
    resolution: float = 0.05
    height: tuple[float, float] = (1.3, 1.6)  # the person's mean camera height
    height_sway: float = 0.08
    height_limits: tuple[float, float] = (1.2, 1.7)
    speed: float = 0.5
    turn_rate: float = math.radians(50.0)
    sweep_amplitude: float = math.radians(35.0)
    sweep_wavelength: float = 4.0
    # The heading looks at a point this far ahead on the path.
    look_ahead: float = 1.0
    # Free view (m) below which sweeps shrink and spins speed up, so few frames stare at a near wall.
    open_view: float = 3.0
    # Metres of view a head turn must gain per radian to be worth it.
    turn_cost: float = 1.2
    # Real hand-held recordings look down at what is in front (TUM and 3DMatch median pitch -17 to -41
    # degrees, measured by `placerec dataset realism`); a mean of -20 to -5 gave -8.
    pitch_mean: tuple[float, float] = (math.radians(-38.0), math.radians(-20.0))
    pitch_amplitude: float = math.radians(10.0)
    pitch_limits: tuple[float, float] = (math.radians(-50.0), math.radians(15.0))
    roll_amplitude: float = math.radians(2.5)
    min_spin: float = math.pi  # >= pi so two spins on one spot always share a heading
    max_room_visits: int = 17
    # Path cost per metre: 1 + open_bias / (clearance + 0.1); higher keeps paths in the open.
    open_bias: float = 0.5


@dataclass(frozen=True, eq=False)
class Trajectory:
    """Camera poses [N x 4 x 4] float64 at times [N] seconds, and the room visit order."""

    poses: np.ndarray
    times: np.ndarray
    room_visits: tuple[int, ...]


class _Planner:
    """Shortest paths on the walkable grid (cached per source cell)."""

    def __init__(self, free: FreeSpace, cfg: TrajectoryConfig) -> None:
        self.free = free
        clearance = free.clearance
        walk = clearance >= cfg.clearance
        gy, gx = walk.shape
        ids = np.arange(gy * gx).reshape(gy, gx)
        rows, cols, weights = [], [], []
        for dr, dc in ((0, 1), (1, 0), (1, 1), (1, -1)):
            c_lo, c_hi = max(0, -dc), gx - max(0, dc)
            ia = ids[: gy - dr, c_lo:c_hi]
            ib = ids[dr:, c_lo + dc : c_hi + dc]
            ok = walk[: gy - dr, c_lo:c_hi] & walk[dr:, c_lo + dc : c_hi + dc]
            ca, cb = clearance.reshape(-1)[ia[ok]], clearance.reshape(-1)[ib[ok]]
            length = math.hypot(dr, dc) * free.resolution
            weights.append(length * (1.0 + cfg.open_bias / (0.5 * (ca + cb) + 0.1)))
            rows.append(ia[ok])
            cols.append(ib[ok])
        n = gy * gx
        r, c, w = np.concatenate(rows), np.concatenate(cols), np.concatenate(weights)
        self.graph = coo_matrix(
            (np.concatenate([w, w]), (np.concatenate([r, c]), np.concatenate([c, r]))), shape=(n, n)
        ).tocsr()
        self.walk = walk
        self.shape = (gy, gx)
        self._cache: dict[int, np.ndarray] = {}

    def node(self, xy: tuple[float, float]) -> int:
        """The walkable grid node nearest to a point (within 1 m), or -1."""
        row, col = self.free.index(np.array([xy]))
        r0, c0 = int(row[0]), int(col[0])
        reach = int(round(1.0 / self.free.resolution))
        rs, cs = slice(max(0, r0 - reach), r0 + reach + 1), slice(max(0, c0 - reach), c0 + reach + 1)
        rr, cc = np.nonzero(self.walk[rs, cs])
        if len(rr) == 0:
            return -1
        k = int(np.argmin((rr + rs.start - r0) ** 2 + (cc + cs.start - c0) ** 2))
        return (rr[k] + rs.start) * self.shape[1] + cc[k] + cs.start

    def path(self, source: int, target: int) -> np.ndarray | None:
        """World xy [K x 2] of the cheapest path from node source to node target, or None."""
        if source not in self._cache:
            _, pred = dijkstra(self.graph, indices=source, return_predecessors=True)
            self._cache[source] = pred
        pred = self._cache[source]
        if source != target and pred[target] < 0:
            return None
        nodes = [target]
        while nodes[-1] != source:
            nodes.append(int(pred[nodes[-1]]))
        nodes = np.array(nodes[::-1])
        return self.free.point(nodes // self.shape[1], nodes % self.shape[1])


def _anchors(
    scene: Scene, free: FreeSpace, cfg: TrajectoryConfig, rng: np.random.Generator
) -> list[list[tuple[float, float]]]:
    """Per room, one or two open spots to stand on (near-maximal clearance; two in large rooms)."""
    out = []
    ys = free.origin[1] + np.arange(free.clearance.shape[0]) * free.resolution
    xs = free.origin[0] + np.arange(free.clearance.shape[1]) * free.resolution
    for room in scene.layout.rooms:
        r = room.rect
        rs = slice(np.searchsorted(ys, r.y0), np.searchsorted(ys, r.y1))
        cs = slice(np.searchsorted(xs, r.x0), np.searchsorted(xs, r.x1))
        clear = free.clearance[rs, cs]
        spots: list[tuple[float, float]] = []
        if clear.size and clear.max() >= cfg.clearance:
            flat = clear.reshape(-1)
            good = np.flatnonzero(flat >= max(cfg.clearance, 0.8 * flat.max()))
            pick = int(rng.choice(good))
            row, col = divmod(pick, clear.shape[1])
            spots.append((float(xs[cs.start + col]), float(ys[rs.start + row])))
            if r.area > 16.0:
                gy, gx = np.divmod(good, clear.shape[1])
                far = good[np.hypot(xs[cs.start + gx] - spots[0][0], ys[rs.start + gy] - spots[0][1]) > 2.0]
                if len(far):
                    row, col = divmod(int(rng.choice(far)), clear.shape[1])
                    spots.append((float(xs[cs.start + col]), float(ys[rs.start + row])))
        out.append(spots)
    return out


def _room_tour(
    scene: Scene, start: int, rng: np.random.Generator, limit: int
) -> list[tuple[int, int | None]]:
    """Depth-first tour: (room, door taken to get there) per visit, returning along the tree."""
    visits: list[tuple[int, int | None]] = [(start, None)]
    seen = {start}

    def visit(room: int) -> None:
        options = scene.layout.neighbours(room)
        for k in rng.permutation(len(options)):
            other, door = options[int(k)]
            if other in seen or len(visits) >= limit:
                continue
            seen.add(other)
            visits.append((other, door.index))
            visit(other)
            if len(visits) < limit:
                visits.append((room, door.index))

    visit(start)
    return visits


def _smooth(path: np.ndarray, free: FreeSpace, cfg: TrajectoryConfig) -> np.ndarray:
    """Gaussian-smoothed path [K x 2], keeping the raw point wherever smoothing would cut a corner."""
    if len(path) < 5:
        return path
    smooth = gaussian_filter1d(path, sigma=4.0, axis=0, mode="nearest")
    smooth[0], smooth[-1] = path[0], path[-1]  # stand exactly on the anchors
    ok = free.clearance_at(smooth) >= cfg.clearance - 0.02
    return np.where(ok[:, None], smooth, path)


def _resample(path: np.ndarray, step: float) -> np.ndarray:
    seg = np.linalg.norm(np.diff(path, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    if s[-1] < step:
        return path[[0, -1]] if s[-1] > 0 else path[:1]
    grid = np.linspace(0.0, s[-1], int(math.ceil(s[-1] / step)) + 1)
    return np.stack([np.interp(grid, s, path[:, 0]), np.interp(grid, s, path[:, 1])], axis=1)


def make_trajectory(
    scene: Scene, frames: int, rng: np.random.Generator, cfg: TrajectoryConfig | None = None
) -> Trajectory:
    """A tour of ``frames`` poses through ``scene``, evenly spaced in time (see the module docstring)."""
    cfg = cfg or TrajectoryConfig()
    free = build_free_space(scene.layout, scene.prims, cfg.resolution)
    planner = _Planner(free, cfg)
    anchors = _anchors(scene, free, cfg, rng)
    rooms_ok = [i for i, a in enumerate(anchors) if a]
    start = int(rng.choice(rooms_ok))
    tour = _room_tour(scene, start, rng, cfg.max_room_visits)
    # Waypoints (point, is an anchor): each visit passes the door it came through, then the room's
    # anchors (in alternating order, so a revisit also walks the room the other way round).
    waypoints: list[tuple[tuple[float, float], bool]] = []
    for visit, (room, door) in enumerate(tour):
        if door is not None:
            waypoints.append((scene.layout.doors[door].centre, False))
        spots = anchors[room] if visit % 2 == 0 else anchors[room][::-1]
        waypoints += [(spot, True) for spot in spots]
    here = planner.node(waypoints[0][0])
    legs = [planner.path(here, here)]
    anchor_at = [0]
    length = 1
    visited = [start]
    for (point, is_anchor), (room, _) in zip(
        waypoints[1:], _visit_of_waypoint(tour, anchors)[1:], strict=True
    ):
        node = planner.node(point)
        leg = planner.path(here, node) if node >= 0 else None
        if leg is None:
            continue  # unreachable (should not happen: placement keeps doors connected); skip it
        legs.append(leg[1:])
        length += len(leg) - 1
        here = node
        if is_anchor:
            anchor_at.append(length - 1)
            if visited[-1] != room:
                visited.append(room)
    raw = np.concatenate(legs, axis=0)
    # Split at the anchors: every piece starts with a spin on its anchor, then walks to the next one.
    cuts = sorted(set(anchor_at))
    pieces = [
        _resample(_smooth(raw[a : b + 1], free, cfg), 0.05)
        for a, b in zip(cuts, [*cuts[1:], len(raw) - 1], strict=True)
    ]
    return _timeline(pieces, frames, rng, cfg, tuple(visited), free)


def _visit_of_waypoint(
    tour: list[tuple[int, int | None]], anchors: list[list[tuple[float, float]]]
) -> list[tuple[int, int]]:
    """(room, visit number) of every waypoint, in the order make_trajectory lists them."""
    out = []
    for visit, (room, door) in enumerate(tour):
        out += [(room, visit)] * ((door is not None) + len(anchors[room]))
    return out


def view_distance(free: FreeSpace, xy: np.ndarray, yaw: np.ndarray, max_distance: float = 5.0) -> np.ndarray:
    """Metres of free floor [K] in front of points xy [K x 2] looking along yaw [K] (walls and furniture stop it)."""
    steps = np.arange(1, int(max_distance / free.resolution) + 1) * free.resolution
    ray = xy[:, None, :] + steps[None, :, None] * np.stack([np.cos(yaw), np.sin(yaw)], axis=-1)[:, None, :]
    row, col = free.index(ray.reshape(-1, 2))
    blocked = (free.clearance[row, col] <= 0).reshape(len(xy), len(steps))
    first = np.where(blocked.any(axis=1), blocked.argmax(axis=1), len(steps) - 1)
    return steps[first]


def _walk_yaw(
    piece: np.ndarray, s: np.ndarray, free: FreeSpace, phase: float, cfg: TrajectoryConfig
) -> np.ndarray:
    """Heading [K] along a walk: towards a point a metre ahead, plus sweeps that shy away from near walls."""
    ahead = np.searchsorted(s, s + cfg.look_ahead).clip(max=len(s) - 1)
    vec = piece[ahead] - piece
    short = np.linalg.norm(vec, axis=1) < 0.2  # at the end of the piece: keep the last direction
    heading = np.arctan2(vec[:, 1], vec[:, 0])
    if short.all():
        heading[:] = (
            math.atan2(piece[-1, 1] - piece[0, 1], piece[-1, 0] - piece[0, 0]) if len(piece) > 1 else 0.0
        )
    else:
        last = np.maximum.accumulate(np.where(~short, np.arange(len(s)), 0))
        heading = heading[last]
    heading = gaussian_filter1d(np.unwrap(heading), sigma=4.0, mode="nearest")
    looking = heading + cfg.sweep_amplitude * np.sin(2 * math.pi * s / cfg.sweep_wavelength + phase)
    # People look where there is something to see: of a few turns of the head, take the one with the
    # most open view (capped at open_view), less a cost per radian turned; every 4th sample, smoothed.
    turns = np.radians([-60.0, -40.0, -20.0, 0.0, 20.0, 40.0, 60.0])
    sub = np.arange(0, len(s), 4)
    room = np.stack([view_distance(free, piece[sub], looking[sub] + turn, cfg.open_view) for turn in turns])
    score = room - cfg.turn_cost * np.abs(turns)[:, None]
    best = np.interp(np.arange(len(s)), sub, turns[score.argmax(axis=0)])
    return looking + gaussian_filter1d(best, sigma=6.0, mode="nearest")


def _spin(
    xy: np.ndarray, start: float, delta: float, free: FreeSpace, cfg: TrajectoryConfig
) -> tuple[np.ndarray, np.ndarray]:
    """(times [K], yaws [K]) of a turn on the spot by delta: slow towards open space, quick past near walls."""
    k = max(2, int(math.ceil(abs(delta) / math.radians(1.0))) + 1)
    yaw = start + np.linspace(0.0, delta, k)
    room = view_distance(free, np.repeat(xy[None], k, axis=0), yaw)
    rate = cfg.turn_rate * np.clip((cfg.open_view / room) ** 2, 0.5, 5.0)
    dt = np.abs(np.diff(yaw)) / rate[1:]
    return np.cumsum(dt), yaw[1:]


def _timeline(
    pieces: list[np.ndarray],
    frames: int,
    rng: np.random.Generator,
    cfg: TrajectoryConfig,
    visits: tuple[int, ...],
    free: FreeSpace,
) -> Trajectory:
    """Time-parameterise walks and spins and sample ``frames`` poses evenly in time."""
    times, xs, ys, yaws = [], [], [], []
    t, s_total = 0.0, 0.0
    phase = rng.uniform(0, 2 * math.pi)
    yaw = float(rng.uniform(-math.pi, math.pi))
    for piece in pieces:
        if len(piece) >= 2:
            s_local = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(piece, axis=0), axis=1))])
            walk_yaw = _walk_yaw(piece, s_total + s_local, free, phase, cfg)
        else:
            s_local = np.zeros(1)
            walk_yaw = np.array([yaw + rng.uniform(-math.pi, math.pi)])
        # Spin on the spot from the arrival heading to the departure heading, by at least min_spin.
        direction = 1.0 if rng.random() < 0.5 else -1.0
        delta = (
            (walk_yaw[0] - yaw) % (2 * math.pi) if direction > 0 else -((yaw - walk_yaw[0]) % (2 * math.pi))
        )
        if abs(delta) < cfg.min_spin:
            delta += direction * 2 * math.pi
        spin_t, spin_yaw = _spin(piece[0], yaw, delta, free, cfg)
        times.append(t + spin_t)
        xs.append(np.full(len(spin_t), piece[0, 0]))
        ys.append(np.full(len(spin_t), piece[0, 1]))
        yaws.append(spin_yaw)
        t += float(spin_t[-1])
        walk_yaw = walk_yaw + (yaw + delta - walk_yaw[0])  # keep the unwrapped yaw continuous
        if len(piece) >= 2:
            times.append(t + s_local[1:] / cfg.speed)
            xs.append(piece[1:, 0])
            ys.append(piece[1:, 1])
            yaws.append(walk_yaw[1:])
            t = float(times[-1][-1])
        s_total += float(s_local[-1])
        yaw = float(walk_yaw[-1])
    tt = np.concatenate([[0.0], *times])
    x = np.concatenate([[pieces[0][0, 0]], *xs])
    y = np.concatenate([[pieces[0][0, 1]], *ys])
    yw = np.concatenate([[yaws[0][0]], *yaws])
    keep = np.concatenate([[True], np.diff(tt) > 1e-9])
    tt, x, y, yw = tt[keep], x[keep], y[keep], yw[keep]
    sample = np.linspace(0.0, tt[-1], frames) if frames > 1 else np.zeros(1)
    fx, fy, fyaw = np.interp(sample, tt, x), np.interp(sample, tt, y), np.interp(sample, tt, yw)

    def wave(period: float) -> np.ndarray:
        """A slow sine over the samples with a random phase (period in seconds)."""
        return np.sin(2 * math.pi * sample / period + rng.uniform(0, 2 * math.pi))

    height = rng.uniform(*cfg.height) + cfg.height_sway * (0.7 * wave(17.0) + 0.3 * wave(5.3))
    height = np.clip(height, *cfg.height_limits)
    pitch = rng.uniform(*cfg.pitch_mean) + cfg.pitch_amplitude * (0.6 * wave(9.0) + 0.4 * wave(3.7))
    pitch = np.clip(pitch, *cfg.pitch_limits)
    roll = cfg.roll_amplitude * (0.6 * wave(7.0) + 0.4 * wave(2.9))
    poses = np.stack(
        [
            look_pose(np.array([fx[i], fy[i], height[i]]), fyaw[i], pitch[i], roll[i])
            for i in range(len(sample))
        ]
    )
    return Trajectory(poses, sample, visits)
