"""Validation of the arrays the registration functions accept (shape, dtype, finiteness, rigidity)."""

from __future__ import annotations

import numpy as np

from model.geometry.pose import rigidity_problem
from model.geometry.registration.errors import InvalidRegistrationInputError


def as_points(points: np.ndarray, name: str, dtype: type = np.float64) -> np.ndarray:
    """points [N x 3] numeric and finite -> an array of ``dtype``; otherwise InvalidRegistrationInputError."""
    arr = np.asarray(points)
    if arr.ndim != 2 or arr.shape[1] != 3 or not np.issubdtype(arr.dtype, np.number):
        raise InvalidRegistrationInputError(
            f"{name} must be a numeric [N x 3] array, got shape {arr.shape} dtype {arr.dtype}"
        )
    arr = arr.astype(dtype, copy=False)
    bad = ~np.isfinite(arr).all(axis=1)
    if bad.any():
        raise InvalidRegistrationInputError(f"{name} holds {int(bad.sum())} rows with NaN or inf")
    return arr


def as_matrix(values: np.ndarray, name: str, columns: int | None = None) -> np.ndarray:
    """values [N x C] numeric and finite (C == columns when given) -> float32."""
    arr = np.asarray(values)
    if (
        arr.ndim != 2
        or not np.issubdtype(arr.dtype, np.number)
        or (columns is not None and arr.shape[1] != columns)
    ):
        want = f"[N x {columns}]" if columns is not None else "[N x C]"
        raise InvalidRegistrationInputError(
            f"{name} must be a numeric {want} array, got shape {arr.shape} dtype {arr.dtype}"
        )
    arr = arr.astype(np.float32, copy=False)
    if not np.isfinite(arr).all():
        raise InvalidRegistrationInputError(f"{name} holds NaN or inf")
    return arr


def as_weights(weights: np.ndarray | None, n: int, name: str = "weights") -> np.ndarray:
    """weights [N] finite and >= 0 (None -> ones) -> float64."""
    if weights is None:
        return np.ones(n)
    arr = np.asarray(weights)
    if arr.shape != (n,) or not np.issubdtype(arr.dtype, np.number):
        raise InvalidRegistrationInputError(f"{name} must be a numeric [{n}] array, got shape {arr.shape}")
    arr = arr.astype(np.float64, copy=False)
    if not np.isfinite(arr).all() or (arr < 0).any():
        raise InvalidRegistrationInputError(f"{name} must be finite and non-negative")
    return arr


def as_rigid(pose: np.ndarray, name: str) -> np.ndarray:
    """pose [4 x 4] finite rigid transform -> float64; otherwise InvalidRegistrationInputError naming it."""
    problem = rigidity_problem(np.asarray(pose))
    if problem is not None:
        raise InvalidRegistrationInputError(f"{name} is not a rigid transform: {problem}")
    return np.asarray(pose, dtype=np.float64)
