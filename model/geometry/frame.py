"""The RGB-D frame: what every reader yields and what the service decodes a request into."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from model.geometry.errors import InvalidIntrinsicsError


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics of the depth image, in pixels (OpenCV convention: x right, y down, z forward)."""

    fx: float
    fy: float
    cx: float
    cy: float

    def __post_init__(self) -> None:
        values = (self.fx, self.fy, self.cx, self.cy)
        if not all(isinstance(v, (int, float)) and math.isfinite(v) for v in values):
            raise InvalidIntrinsicsError(f"intrinsics must be finite numbers, got {values}")
        if self.fx <= 0 or self.fy <= 0:
            raise InvalidIntrinsicsError(f"focal lengths must be positive, got fx={self.fx}, fy={self.fy}")

    def matrix(self) -> np.ndarray:
        """K [3 x 3] float64."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def scaled(self, sx: float, sy: float) -> Intrinsics:
        """Intrinsics of the same camera after resizing the image by (sx, sy) (pixel-centre convention)."""
        return Intrinsics(
            fx=self.fx * sx, fy=self.fy * sy, cx=(self.cx + 0.5) * sx - 0.5, cy=(self.cy + 0.5) * sy - 0.5
        )


@dataclass(frozen=True)
class RGBDFrame:
    """One RGB-D frame as a dataset or a client delivers it.

    depth: [H x W] raw depth (uint16 units, or float32 units); metres = depth / depth_scale.
    color: [h x w x 3] uint8 RGB or None; may have another resolution than depth (it is resized).
    intrinsics: of the depth image.
    pose: [4 x 4] float64 camera->world (metres, OpenCV axes) or None when unknown (a query).
    frame_id: the frame's name in its source (TUM: depth path relative to the sequence folder;
        7-Scenes: the ``frame-NNNNNN`` stem; Redwood: the image index).
    """

    frame_id: str
    depth: np.ndarray
    depth_scale: float
    intrinsics: Intrinsics
    color: np.ndarray | None = None
    pose: np.ndarray | None = None
    timestamp: float | None = None

    @property
    def shape(self) -> tuple[int, int]:
        """(H, W) of the depth image."""
        return int(self.depth.shape[0]), int(self.depth.shape[1])
