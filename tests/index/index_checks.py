"""Assertions shared by the index tests: a map view holds exactly the expected frames, intact."""

from __future__ import annotations

import numpy as np
from index_synth import make_record, same_keypoints, same_record

from index import MapView


def check_view(view: MapView, expected: dict[str, int], *, full_records: int = 3) -> None:
    """`view` holds exactly the frames of `expected` (frame_id -> generation), byte-exact, and its
    index agrees: every frame's own descriptor finds that frame first, and nothing else is indexed.
    For a map with keypoints, every frame's keypoints are checked too."""
    ids = sorted(view.frame_ids())
    assert ids == sorted(expected), (
        f"v{view.version}: missing {sorted(set(expected) - set(ids))[:5]}, extra {sorted(set(ids) - set(expected))[:5]}"
    )
    assert view.index.live_keys.size == len(ids)
    if not ids:
        assert view.search(np.ones(view.config.descriptor_dim, np.float32) / 4.0, 5) == []
        return
    records = {fid: make_record(fid, view.config, generation=expected[fid]) for fid in ids}
    centres = view.fetch_centres(ids)
    for k, fid in enumerate(ids):
        assert np.array_equal(centres.centres[k], records[fid].centres), fid
        assert np.array_equal(centres.centre_xyz[k], records[fid].centre_xyz), fid
    if view.has_keypoints:
        for fid, kp in zip(ids, view.fetch_keypoints(ids), strict=True):
            assert same_keypoints(kp, records[fid].keypoints), fid
    for fid, stored in zip(ids[:full_records], view.get_frames(ids[:full_records]), strict=True):
        assert same_record(stored, records[fid]), fid
    for fid in ids:
        hits = view.search(records[fid].descriptor, 1)
        assert hits and hits[0].frame_id == fid, (fid, hits)
