"""What a client sends for one frame, transport-neutral: `FrameInput` (REST JSON and gRPC both build it).

A frame is either images (`color` + `depth`) or a point cloud (`points_xyz`, optional `points_rgb`,
`points_normals`), never both. Bytes are kept encoded here; `service.decode.decode_frame` validates and
decodes them, raising `InvalidInput` naming the field.

Encodings:
  color          JPEG or PNG (8-bit RGB, grey or RGBA; RGBA drops alpha); may differ in size from depth
  depth          16-bit single-channel PNG; metres = value / depth_scale; 0 and 65535 mean "no depth"
  depth_scale    depth units per metre (TUM 5000, most sensors 1000)
  intrinsics     (fx, fy, cx, cy) of the depth image, pixels; fx, fy > 0
  pose           16 numbers, row-major 4x4 camera->map, metres, OpenCV axes; required to ingest
  points_xyz     float32 little-endian, N x 3, metres in the camera frame (OpenCV axes)
  points_rgb     N x 3 uint8 (0-255, 3N bytes) or float32 little-endian in [0, 1] (12N bytes)
  points_normals float32 little-endian N x 3 unit normals; validated, but the service recomputes normals
                 from the points exactly as training did, so the network sees what it was trained on
  image_size     (width, height) of the sensor image; taken from the depth image for images, and for a
                 cloud defaults to (round(2 cx + 1), round(2 cy + 1)) (a principal point at the centre)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from model.geometry.frame import Intrinsics


@dataclass(frozen=True)
class FrameInput:
    """One frame as received (see the module docstring for the encodings)."""

    frame_id: str | None = None
    color: bytes | None = None
    depth: bytes | None = None
    depth_scale: float = 1000.0
    intrinsics: tuple[float, float, float, float] | None = None
    pose: tuple[float, ...] | None = None
    timestamp: float | None = None
    points_xyz: bytes | None = None
    points_rgb: bytes | None = None
    points_normals: bytes | None = None
    image_size: tuple[int, int] | None = None

    @property
    def is_points(self) -> bool:
        """True when the frame is sent as a point cloud rather than images."""
        return self.points_xyz is not None


@dataclass(frozen=True, eq=False)
class DecodedPoints:
    """A client's cloud after decoding (the point-cloud counterpart of `RGBDFrame`).

    xyz [N x 3] float32 metres (camera frame); rgb [N x 3] float32 in [0, 1] or None;
    normals [N x 3] float32 or None; pose [4 x 4] float64 camera->map or None;
    image_size (width, height) of the sensor.
    """

    frame_id: str
    xyz: np.ndarray
    rgb: np.ndarray | None
    normals: np.ndarray | None
    intrinsics: Intrinsics
    image_size: tuple[int, int]
    pose: np.ndarray | None = None
    timestamp: float | None = None
