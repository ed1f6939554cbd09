"""Algorithm 1 on a camera sliding along a wall: which frames it keeps, with either metric."""

from __future__ import annotations

import numpy as np
import pytest

from model.data.build.config import KeyframeConfig, OverlapConfig
from model.data.build.keyframes import KeyframeSelector, select_keyframes
from model.data.build.voxelsets import frame_voxel_set


def _slide(kit, xs: list[float], blind: tuple[int, ...] = ()) -> list:
    """Voxel sets of frames at x = xs facing the wall z = 3.025; frames in `blind` see nothing."""
    sets = []
    for k, x in enumerate(xs):
        rects = [] if k in blind else [kit.wall_z(3.025)]
        sets.append(frame_voxel_set(kit.make_frame(str(k), kit.pose_at(x), rects)))
    return sets


XS = [0.5 * k for k in range(10)]  # 0, 0.5, ..., 4.5 m


@pytest.mark.parametrize("method", ["observed", "voxels"])
def test_iou_keeps_a_frame_once_the_view_has_moved_two_metres(kit, method: str) -> None:
    # Footprint 4.8 m wide: IoU after a shift d is (4.8 - d) / (4.8 + d): 0.52 at 1.5 m, 0.41 at 2 m.
    sets = _slide(kit, XS)
    kept = select_keyframes(sets, KeyframeConfig(), OverlapConfig(method=method))
    assert kept == [0, 4, 8]


def test_intersection_over_max_keeps_a_frame_after_two_and_a_half_metres(kit) -> None:
    # |A & B| / max = (4.8 - d) / 4.8 < 0.5 from d = 2.5 m on.
    kept = select_keyframes(_slide(kit, XS), KeyframeConfig(metric="intersection_over_max"))
    assert kept == [0, 5]


def test_threshold_one_keeps_every_distinct_frame_and_small_frames_are_skipped(kit) -> None:
    sets = _slide(kit, XS, blind=(2,))
    assert len(sets[2]) == 0
    kept = select_keyframes(sets, KeyframeConfig(threshold=1.0))
    assert kept == [0, 1, 3, 4, 5, 6, 7, 8, 9]


def test_a_skipped_frame_is_never_the_reference(kit) -> None:
    # Frame 0 sees almost nothing: it is skipped, frame 1 becomes the first keyframe.
    sets = _slide(kit, XS[:6])
    tiny = frame_voxel_set(kit.make_frame("t", kit.pose_at(), [kit.wall_z(3.025, half=0.2)]))
    assert len(tiny) < 200
    kept = select_keyframes([tiny, *sets[1:]], KeyframeConfig(min_voxels=200))
    assert kept == [1, 5]


def test_declined_candidates_leave_the_chain_at_the_last_kept_frame(kit) -> None:
    sets = _slide(kit, XS)
    selector = KeyframeSelector()
    kept = []
    for k, voxels in enumerate(sets):
        # The caller declines frame 4 (say its preprocessing failed): frame 5 is compared with frame 0.
        if selector.candidate(voxels) and k != 4:
            selector.keep(voxels)
            kept.append(k)
    assert kept == [0, 5, 9]
    assert selector.overlap_with_last(sets[7]) == pytest.approx((4.8 - 1.0) / (4.8 + 1.0), abs=0.02)
    assert np.isclose(selector.overlap_with_last(sets[9]), 1.0, atol=1e-3)
