"""Algorithm 1 of the paper: keyframes along a trajectory by overlap with the last kept frame.

Walk the frames in recording order; the first usable frame is kept; a later frame is kept when its
overlap with the *last kept* frame is below T_c (the paper: IoU; the authors' code:
intersection / max). Frames with fewer than min_voxels voxels are skipped: never kept and never the
reference. A frame the caller cannot use (e.g. its preprocessing fails) is skipped the same way, so the
chain continues from the last frame that was really kept.
"""

from __future__ import annotations

from collections.abc import Iterable

from model.data.build.config import KeyframeConfig, OverlapConfig
from model.data.build.frameoverlap import intersection_over_max, iou
from model.data.build.voxelsets import FrameVoxels


class KeyframeSelector:
    """Streaming Algorithm 1: ``candidate(v)`` says whether a frame would be kept, ``keep(v)`` keeps it.

    Splitting the two lets the caller do the expensive part (full preprocessing) only for candidates and
    decline one that turns out unusable.
    """

    def __init__(self, cfg: KeyframeConfig | None = None, overlap: OverlapConfig | None = None) -> None:
        self.cfg = KeyframeConfig() if cfg is None else cfg
        self.overlap = OverlapConfig() if overlap is None else overlap
        self._metric = iou if self.cfg.metric == "iou" else intersection_over_max
        self.last: FrameVoxels | None = None

    def too_small(self, voxels: FrameVoxels) -> bool:
        """True when the frame has fewer than min_voxels voxels (skipped)."""
        return len(voxels) < self.cfg.min_voxels

    def overlap_with_last(self, voxels: FrameVoxels) -> float:
        """The keyframe metric against the last kept frame (0 before the first keyframe)."""
        return 0.0 if self.last is None else self._metric(self.last, voxels, self.overlap)

    def candidate(self, voxels: FrameVoxels) -> bool:
        """Whether Algorithm 1 keeps this frame: enough voxels and overlap with the last kept < T_c."""
        if self.too_small(voxels):
            return False
        return self.last is None or self.overlap_with_last(voxels) < self.cfg.threshold

    def keep(self, voxels: FrameVoxels) -> None:
        """Make this frame the last kept frame."""
        self.last = voxels


def select_keyframes(
    voxel_sets: Iterable[FrameVoxels],
    cfg: KeyframeConfig | None = None,
    overlap: OverlapConfig | None = None,
) -> list[int]:
    """Indices of the keyframes among voxel_sets (one per frame, in trajectory order)."""
    selector = KeyframeSelector(cfg, overlap)
    kept = []
    for index, voxels in enumerate(voxel_sets):
        if selector.candidate(voxels):
            selector.keep(voxels)
            kept.append(index)
    return kept
