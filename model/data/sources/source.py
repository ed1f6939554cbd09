"""The reader interface every dataset layout implements: a lazy, indexable sequence of RGBDFrame."""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Iterator

from model.geometry.frame import RGBDFrame


class FrameSource(ABC):
    """A sequence of RGB-D frames read from one dataset folder, in recording order.

    Opening a source reads only the index files (timestamps, trajectories, file listings), so ``len()``
    and ``frame_ids`` are cheap; images are decoded when a frame is requested (``source[i]`` or while
    iterating). Every frame carries depth, depth_scale (depth units per metre), the depth camera's
    intrinsics and its camera->world pose ([4 x 4] float64, metres, OpenCV axes).
    """

    #: Short name of the sequence (its folder or scene name).
    name: str

    @property
    @abstractmethod
    def frame_ids(self) -> list[str]:
        """Ids of the frames this source yields, in order (no image is decoded)."""

    @abstractmethod
    def _read(self, index: int) -> RGBDFrame:
        """Decode frame ``index`` (0 <= index < len(self))."""

    def __len__(self) -> int:
        return len(self.frame_ids)

    def count(self) -> int:
        """Number of frames (same as ``len``; decodes nothing)."""
        return len(self)

    def __getitem__(self, index: int) -> RGBDFrame:
        size = len(self)
        if not -size <= index < size:
            raise IndexError(f"frame index {index} out of range for {self.name} ({size} frames)")
        return self._read(index % size)

    def __iter__(self) -> Iterator[RGBDFrame]:
        for index in range(len(self)):
            yield self._read(index)

    def __repr__(self) -> str:
        return f"{type(self).__name__}(name={self.name!r}, frames={len(self)})"
