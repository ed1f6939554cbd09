"""Poses of chosen rows of a version, and the identity under which a row's key always means one record.

For readers that keep what they derived from a map across its versions (the viewer's trajectory and
cloud): a commit adds or hides a few rows, so such a reader reads only the rows new to it, by key,
instead of scanning every pose again. That is sound because under one `map_identity` a key names one
record for ever: keys are handed out once (`Manifest.next_key`), a replaced frame gets a new key, a
rollback or a compaction brings back or moves the same records under their keys, and a map deleted and
created again under the same name has another identity.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from index.schema import fixed_to_numpy
from index.view import _SCAN_FRACTION, MapView, _take

_COLUMNS = ["key", "timestamp", "pose"]


def map_identity(view: MapView) -> str:
    """The uuid of the map `view` reads (new for every created or imported map, whatever its name)."""
    return view._ctx.map_uuid


def derived_file(view: MapView, name: str) -> Path:
    """Where a reader may keep data derived from `view`'s map: `derived/NAME` in the map's folder
    (deleted with the map; the store reads nothing there). Such data must name the `map_identity` it
    was derived under: a map deleted and created again under the same name finds the old file."""
    return view._ctx.map_dir / "derived" / name


def poses_at(view: MapView, positions: np.ndarray) -> tuple[np.ndarray, tuple[float | None, ...]]:
    """Poses [K x 4 x 4] float64 camera->map and timestamps of the rows at storage `positions` of
    `view`'s version, in that order; reads the key, timestamp and pose columns only.

    Rows are checked to carry the keys the id mapping expects (not their record digests, which also
    cover the stored points; see `MapView.all_poses`). Many positions: one scan instead of a take.
    """
    positions = np.asarray(positions, dtype=np.int64)
    if len(positions) > _SCAN_FRACTION * max(view.frame_count, 1):
        every = view.all_poses()
        if np.array_equal(positions, np.arange(view.frame_count)):  # every row (a map just opened)
            return every.poses, every.timestamps
        return every.poses[positions], tuple(every.timestamps[i] for i in positions.tolist())
    view._guard()
    if len(positions) == 0:
        return np.zeros((0, 4, 4)), ()
    table = _take(view._ctx, view.dataset, view.rows, positions, _COLUMNS)
    return fixed_to_numpy(table, "pose", np.float64, (4, 4)), tuple(table.column("timestamp").to_pylist())
