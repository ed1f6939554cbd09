"""Typed errors raised by the geometry code, so callers (CLI, REST, gRPC) can map them to clear messages."""


class GeometryError(ValueError):
    """Base class: the input cannot be turned into a network input."""


class TooLittleGeometryError(GeometryError):
    """The frame holds fewer valid 3D points than the documented minimum ("too little geometry")."""


class InvalidPoseError(GeometryError):
    """A 4x4 matrix that is not a finite rigid transform (rotation + translation)."""


class InvalidIntrinsicsError(GeometryError):
    """Camera intrinsics that are non-finite, non-positive or inconsistent with the image size."""


class InvalidPointsError(GeometryError):
    """Points or colours of the wrong shape or type, or with NaN/inf values."""
