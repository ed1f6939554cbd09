"""Typed errors of the registration code (all GeometryError, so callers map them like other geometry errors).

Policy, the same in every function of this package:
- malformed input (wrong shapes, non-numeric, NaN/inf, a pose that is not rigid) is a caller's mistake
  and always raises InvalidRegistrationInputError;
- input that is well formed but cannot determine a pose (fewer than 3 correspondences, collinear or
  coincident points, no consensus, too little overlap) raises DegenerateRegistrationError from the
  building blocks (``kabsch``, ``ransac``, ``icp``), while the pipeline ``estimate_pose`` catches it and
  returns an explicit failure result (``PoseEstimate.success`` False, ``failure`` says why,
  confidence 0), because "no pose for this candidate" is an ordinary outcome of a query, not an error.
"""

from __future__ import annotations

from model.geometry.errors import GeometryError, InvalidPointsError


class RegistrationError(GeometryError):
    """Base class of the errors raised while estimating a rigid transform."""


class InvalidRegistrationInputError(RegistrationError, InvalidPointsError):
    """Arrays of the wrong shape or type, NaN/inf values, or a non-rigid pose given to the registration."""


class DegenerateRegistrationError(RegistrationError):
    """Well-formed input that does not determine a rigid transform (too few, collinear, no consensus)."""
