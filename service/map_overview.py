"""What a viewer draws of one map version: the camera trajectory and a subsampled cloud in map coordinates.

Both derive from an immutable `MapView` and are kept per view while that view lives (weak-keyed: a
commit swaps the map's view and the old entries go with it). What they are made of is kept per map
across versions, by record key (`index.pose_rows`: under one map identity a key names one record
for ever): each frame's pose and timestamp and their JSON, and the points each sampled frame gives the
cloud. A new version therefore reads only the rows it added (a take of the key, timestamp and pose
columns) and the points of the frames newly sampled, and re-encodes nothing it already encoded; what
the per-map state holds is exactly the frames of the last version asked for, so it stays the size of
the map (about 3x the trajectory's JSON) plus `MAX_CLOUD_FRAMES` frames' samples per budget kept.
The frames are also kept in the map's folder (`map_overview_file`), so a process that opens the map
again encodes only those the file lacks. The cloud's frames are chosen by key (`_picks`) so that a
commit changes about one of them.

`warm(view)` computes both for a map just opened, on a background thread, so the first request finds
them ready (or waits for that one computation instead of doing it again).
"""

from __future__ import annotations

import hashlib
import logging
import math
import queue
import re
import threading
import weakref
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pydantic_core

from index import MapView
from index.pose_rows import derived_file, map_identity, poses_at
from service import map_overview_file

log = logging.getLogger(__name__)

# Frames whose stored points the cloud reads: ~54 KB each (3000 points x 9 float16), digest-checked when
# first read; their number bounds the cost whatever the map's size (see docs/viewer.md for the figures);
# a larger budget takes more points of the same frames. Neighbouring frames of a trajectory see much the
# same surfaces, so a few dozen spread along it show what it saw.
MAX_CLOUD_FRAMES = 32
# The point budget the viewer page asks for (and the cloud endpoint's default): warmed at open.
VIEWER_CLOUD_POINTS = 50_000
# Budgets cached per view and per map: a viewer asks for one or two.
_BUDGETS_KEPT = 4
# Serialised pages per trajectory: a viewer walking a map asks for the same pages again.
_PAGES_KEPT = 16
# Maps whose per-frame state is kept (least recently read dropped first).
_MAPS_KEPT = 16
# The per-frame state's file in the map's folder (`map_overview_file`).
FRAMES_FILE = "viewer-frames.bin"


@dataclass(frozen=True, eq=False)
class Trajectory:
    """Every frame of one version, ordered by timestamp (frames without one last, by id).

    poses [N x 16] float64, row-major 4x4 camera->map, metres, OpenCV camera axes; keys [N] int64 the
    records' keys. The `*_json` arrays [N] (object) hold each frame's id, pose (its 16 numbers, without
    the brackets) and timestamp as JSON. `encoded`: how many of the frames were read and written as
    JSON for this version (the others were held, or loaded from the map's frames file).
    """

    version: int
    frame_ids: tuple[str, ...]
    poses: np.ndarray
    timestamps: tuple[float | None, ...]
    keys: np.ndarray
    id_json: np.ndarray
    pose_json: np.ndarray
    stamp_json: np.ndarray
    encoded: int


@dataclass(frozen=True, eq=False)
class MapCloud:
    """Points of the map in map coordinates: xyz [M x 3] float32 metres, rgb [M x 3] uint8; `sampled`:
    the ids of the frames they were taken from, in trajectory order."""

    version: int
    xyz: np.ndarray
    rgb: np.ndarray
    sampled: tuple[str, ...]

    @property
    def frames_sampled(self) -> int:
        return len(self.sampled)

    def to_bytes(self) -> bytes:
        """The wire form: xyz as little-endian float32 [M x 3], then rgb uint8 [M x 3] (15 bytes a point)."""
        return self.xyz.astype("<f4", copy=False).tobytes() + self.rgb.tobytes()


def _json(value: object) -> bytes:
    # What pydantic's model_dump_json writes for the same values (NaN/inf as null, no spaces).
    return pydantic_core.to_json(value, inf_nan_mode="null")


# What JSON escapes in a string (ids hold no control characters, but a map may predate that check).
_ESCAPED = re.compile(r'["\\\x00-\x1f]')


def _strings_json(items: list[str]) -> list[bytes]:
    """Each string as JSON, as `_json` writes it: quoted UTF-8, encoded one by one only where one
    holds a character JSON escapes."""
    if not items or _ESCAPED.search("".join(items)):
        return [_json(s) for s in items]
    # No string holds a NUL (a control character), so it separates them in one encode.
    return ('"' + '"\x00"'.join(items) + '"').encode().split(b"\x00")


def _rows_json(rows: np.ndarray) -> list[bytes]:
    """Each row of `rows` [K x C] (K >= 1) as its C numbers in JSON joined by commas, without brackets
    (as `_json` writes each number). One encoding of the flat list, cut at every C-th comma: a list per
    row would be 10k small containers for a 10k-frame map, whose allocation sets off the cyclic GC's
    scans of the server's whole heap (measured: they cost more than writing the numbers)."""
    text = _json(rows.ravel().tolist())
    cuts = np.flatnonzero(np.frombuffer(text, dtype=np.uint8) == ord(","))[rows.shape[1] - 1 :: rows.shape[1]]
    starts = [1, *(cuts + 1).tolist()]
    ends = [*cuts.tolist(), len(text) - 1]
    return [text[a:b] for a, b in zip(starts, ends, strict=True)]


def _objects(items: list) -> np.ndarray:
    out = np.empty(len(items), dtype=object)
    out[:] = items
    return out


class _MapFrames:
    """One map's frames of the last version read, sorted by key: id, pose, timestamp (as float with a
    "missing" flag, and as the stored value) and their JSON; and the cloud samples of the frames last
    sampled, per share of the budget. The frames start from the map's frames file when it has one and
    are written back to it (in the background) once a quarter of them were encoded since."""

    _ROWS = ("keys", "ids", "poses", "times", "missing", "stamps", "id_json", "pose_json", "stamp_json")

    def __init__(self, identity: str, path: Path) -> None:
        self.lock = threading.Lock()
        self.identity, self.path = identity, path
        self.loaded = False
        self.unsaved = 0
        self.keys = np.zeros(0, dtype=np.int64)
        self.ids = np.zeros(0, dtype=str)
        self.poses = np.zeros((0, 16))
        self.times = np.zeros(0)
        self.missing = np.zeros(0, dtype=bool)
        self.stamps = self.id_json = self.pose_json = self.stamp_json = _objects([])
        self.samples: OrderedDict[int, dict[int, tuple[np.ndarray, np.ndarray]]] = OrderedDict()

    def trajectory(self, view: MapView) -> Trajectory:
        """`view`'s trajectory, reading only the rows not held; the state then holds exactly `view`'s."""
        if not self.loaded:
            self.loaded = True
            saved = map_overview_file.load(self.path, self.identity)
            if saved is not None:
                for name in self._ROWS:
                    setattr(self, name, saved[name])
        keys = view.rows.keys  # storage order
        at = np.minimum(np.searchsorted(self.keys, keys), max(len(self.keys) - 1, 0))
        held = self.keys[at] == keys if len(self.keys) else np.zeros(len(keys), dtype=bool)
        parts = [{name: getattr(self, name)[at[held]] for name in self._ROWS}]
        new = np.flatnonzero(~held)
        if len(new):
            read_poses, read_stamps = poses_at(view, new)
            flat = read_poses.reshape(-1, 16)
            new_ids = [view.rows.frame_ids[i] for i in new.tolist()]
            parts.append(
                {
                    "keys": keys[new],
                    "ids": np.asarray(new_ids, dtype=str),
                    "poses": flat,
                    "times": np.array([t or 0.0 for t in read_stamps], dtype=np.float64),
                    "missing": np.array([t is None for t in read_stamps], dtype=bool),
                    "stamps": _objects(list(read_stamps)),
                    "id_json": _objects(_strings_json(new_ids)),
                    # One encoding per column, split into its items (no number holds a comma).
                    "pose_json": _objects(_rows_json(flat)),
                    "stamp_json": _objects(_json(list(read_stamps))[1:-1].split(b",")),
                }
            )
        rows = {name: np.concatenate([p[name] for p in parts]) for name in self._ROWS}
        by_key = np.argsort(rows["keys"])
        for name in self._ROWS:
            setattr(self, name, rows[name][by_key])
        self.unsaved += len(new)
        if self.unsaved * 4 > len(keys):
            self.unsaved = 0
            held_rows = {name: getattr(self, name) for name in self._ROWS}  # replaced, never changed
            _in_background(lambda: map_overview_file.save(self.path, self.identity, held_rows))
        # Ids are unique, so the order does not depend on the rows' order here.
        order = np.lexsort((rows["ids"], rows["times"], rows["missing"]))
        poses = np.ascontiguousarray(rows["poses"][order])
        poses.setflags(write=False)
        return Trajectory(
            version=view.version,
            frame_ids=tuple(rows["ids"][order].tolist()),
            poses=poses,
            timestamps=tuple(rows["stamps"][order].tolist()),
            keys=rows["keys"][order],
            id_json=rows["id_json"][order],
            pose_json=rows["pose_json"][order],
            stamp_json=rows["stamp_json"][order],
            encoded=len(new),
        )

    def samples_of(
        self, share: int, keys: list[int]
    ) -> tuple[dict[int, tuple[np.ndarray, np.ndarray]], set[int]]:
        """The cached samples of `keys` at `share` points a frame, and the keys not cached (a set)."""
        cached = self.samples.get(share, {})
        return {k: cached[k] for k in keys if k in cached}, {k for k in keys if k not in cached}

    def keep_samples(self, share: int, samples: dict[int, tuple[np.ndarray, np.ndarray]]) -> None:
        """Hold `samples` (the frames sampled last) for `share`, replacing what was held for it."""
        self.samples.pop(share, None)
        self.samples[share] = samples
        while len(self.samples) > _BUDGETS_KEPT:
            self.samples.popitem(last=False)


_lock = threading.Lock()
_maps: OrderedDict[str, _MapFrames] = OrderedDict()
_trajectories: weakref.WeakKeyDictionary[MapView, Trajectory] = weakref.WeakKeyDictionary()
_clouds: weakref.WeakKeyDictionary[MapView, dict[int, MapCloud]] = weakref.WeakKeyDictionary()
_pages: weakref.WeakKeyDictionary[Trajectory, dict[tuple[str, int, int], bytes]] = weakref.WeakKeyDictionary()


def _frames_of(view: MapView) -> _MapFrames:
    identity = map_identity(view)
    with _lock:
        frames = _maps.pop(identity, None) or _MapFrames(identity, derived_file(view, FRAMES_FILE))
        _maps[identity] = frames
        while len(_maps) > _MAPS_KEPT:
            _maps.popitem(last=False)
    return frames


def trajectory_of(view: MapView) -> Trajectory:
    """The trajectory of `view`'s version (computed on the first call for that view)."""
    with _lock:
        cached = _trajectories.get(view)
    if cached is not None:
        return cached
    frames = _frames_of(view)
    with frames.lock:  # one computation per map at a time: a second caller finds the first's result
        with _lock:
            cached = _trajectories.get(view)
        if cached is not None:
            return cached
        out = frames.trajectory(view)
        with _lock:
            _trajectories[view] = out
    return out


def page_json(map_id: str, trajectory: Trajectory, offset: int, limit: int) -> bytes:
    """The JSON of one trajectory page (the REST `TrajectoryPage`: map_id, map_version, total, offset,
    next_offset, frame_ids, poses, timestamps), joined from the frames' JSON; cached per trajectory."""
    key = (map_id, offset, limit)
    with _lock:
        cached = _pages.get(trajectory, {}).get(key)
    if cached is not None:
        return cached
    total = len(trajectory.frame_ids)
    end = min(total, offset + limit)
    head = _json(
        {
            "map_id": map_id,
            "map_version": trajectory.version,
            "total": total,
            "offset": offset,
            "next_offset": end if end < total else None,
        }
    )
    body = b"".join(
        (
            head[:-1],
            b',"frame_ids":[',
            b",".join(trajectory.id_json[offset:end].tolist()),
            b'],"poses":[[' if end > offset else b'],"poses":[',
            b"],[".join(trajectory.pose_json[offset:end].tolist()),
            b']],"timestamps":[' if end > offset else b'],"timestamps":[',
            b",".join(trajectory.stamp_json[offset:end].tolist()),
            b"]}",
        )
    )
    with _lock:
        kept = _pages.setdefault(trajectory, {})
        if len(kept) >= _PAGES_KEPT:
            kept.pop(next(iter(kept)))
        kept[key] = body
    return body


def _sample(pose: np.ndarray, points: np.ndarray, share: int) -> tuple[np.ndarray, np.ndarray]:
    """An evenly strided `share` of one frame's stored points (finite ones), in map coordinates."""
    step = max(1, len(points) // share)
    sample = np.asarray(points[::step][:share], dtype=np.float32)
    sample = sample[np.isfinite(sample).all(axis=1)]
    xyz = sample[:, :3] @ pose[:3, :3].T.astype(np.float32) + pose[:3, 3].astype(np.float32)
    return xyz, np.clip(sample[:, 6:9] * 255.0 + 0.5, 0, 255).astype(np.uint8)


def _rank(keys: np.ndarray) -> np.ndarray:
    """A fixed pseudo-random rank [N] uint64 of each record key (the splitmix64 finaliser): the same
    in every process and version, unrelated to the order in which keys were handed out."""
    z = keys.astype(np.uint64) + np.uint64(0x9E3779B97F4A7C15)  # wraps modulo 2**64, as meant
    z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return z ^ (z >> np.uint64(31))


def _picks(keys: np.ndarray, wanted: int) -> np.ndarray:
    """Positions [wanted] along the trajectory of the frames the cloud reads (1 <= wanted <= len(keys)):
    the trajectory cut into `wanted` runs of equal length, and in each the frame of least `_rank`.

    A commit of a few frames moves each run's ends by at most about as many frames, and a run's pick
    changes only when the frame it gains or loses ranks below the rest of it: about 2 * wanted**2 / N
    picks change for a frame added or deleted in a map of N frames (0.2 for 10k frames), plus the run
    the frame falls in (its pick when it ranks least there), so the points of that many frames are read
    again, not of every pick as with evenly spaced positions (which all move when N changes).
    """
    rank = _rank(keys)
    bounds = (np.arange(wanted + 1) * len(keys)) // wanted
    return np.array(
        [
            a + int(np.argmin(rank[a:b]))
            for a, b in zip(bounds[:-1].tolist(), bounds[1:].tolist(), strict=True)
        ],
        dtype=np.int64,
    )


def cloud_of(view: MapView, max_points: int) -> MapCloud:
    """At most `max_points` stored points of `view`'s version, in map coordinates.

    The frames read are one from each of `MAX_CLOUD_FRAMES` equal runs of the trajectory, chosen by key
    (`_picks`) so that a commit changes few of them; each gives an evenly strided share of its points,
    and the union is thinned evenly to the budget. Deterministic for a version and budget.
    """
    if max_points < 1:
        raise ValueError("max_points must be >= 1")
    with _lock:
        cached = _clouds.get(view, {}).get(max_points)
    if cached is not None:
        return cached
    trajectory = trajectory_of(view)
    n = len(trajectory.frame_ids)
    xyz = np.zeros((0, 3), dtype=np.float32)
    rgb = np.zeros((0, 3), dtype=np.uint8)
    sampled: tuple[str, ...] = ()
    if n:
        positions = _picks(trajectory.keys, min(n, MAX_CLOUD_FRAMES, max_points))
        picked = trajectory.keys[positions].tolist()
        sampled = tuple(trajectory.frame_ids[p] for p in positions.tolist())
        share = math.ceil(max_points / len(picked))
        frames = _frames_of(view)
        with frames.lock:
            samples, unread = frames.samples_of(share, picked)
            if unread:
                ids = [frame_id for frame_id, k in zip(sampled, picked, strict=True) if k in unread]
                geometry = view.fetch_geometry(ids)
                read = [k for k in picked if k in unread]  # the order of `ids`
                for key, pose, points in zip(read, geometry.poses, geometry.points, strict=True):
                    samples[key] = _sample(pose, points, share)
            frames.keep_samples(share, samples)
        parts = [samples[k] for k in picked if len(samples[k][0])]
        if parts:
            xyz = np.concatenate([p[0] for p in parts])
            rgb = np.concatenate([p[1] for p in parts])
        if len(xyz) > max_points:
            keep = np.linspace(0, len(xyz) - 1, max_points).round().astype(np.int64)
            xyz, rgb = xyz[keep], rgb[keep]
    out = MapCloud(
        version=view.version,
        xyz=np.ascontiguousarray(xyz, dtype=np.float32),
        rgb=np.ascontiguousarray(rgb),
        sampled=sampled,
    )
    with _lock:
        kept = _clouds.setdefault(view, {})
        if len(kept) >= _BUDGETS_KEPT:
            kept.pop(next(iter(kept)))
        kept[max_points] = out
    return out


def etag(view: MapView, *what: object) -> str:
    """A strong ETag for a read of `view`'s version (`what`: the read and its parameters): versions are
    never reused within a map, and its identity tells a re-created map of the same name apart."""
    text = "/".join(map(str, (map_identity(view), view.version, *what)))
    return '"' + hashlib.blake2b(text.encode(), digest_size=12).hexdigest() + '"'


# Work done off the request threads, in order: warm-ups and writes of frames files.
_background: queue.SimpleQueue[Callable[[], object]] = queue.SimpleQueue()
_background_thread: threading.Thread | None = None


def warm(view: MapView) -> None:
    """Compute `view`'s trajectory (with every frame's JSON) and its `VIEWER_CLOUD_POINTS` cloud on a
    background thread; returns at once. Requests for it meanwhile wait for that computation."""
    _in_background(lambda: cloud_of(view, VIEWER_CLOUD_POINTS))  # the trajectory on the way


def _in_background(task: Callable[[], object]) -> None:
    global _background_thread
    _background.put(task)
    with _lock:
        if _background_thread is None:
            _background_thread = threading.Thread(target=_run_background, name="placerec-viewer", daemon=True)
            _background_thread.start()


def _run_background() -> None:
    while True:
        task = _background.get()
        try:
            task()
        except Exception as exc:  # a map deleted or refused meanwhile (the request that reads it says so),
            # or a frames file that cannot be written (a read-only store): the reads are computed instead
            log.info("viewer background task skipped: %s", exc)
        del task
