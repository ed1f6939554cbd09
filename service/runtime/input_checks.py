"""Checks that turn bad input into typed errors before ONNX Runtime sees it (numpy only).

ONNX Runtime answers a wrong shape with an InvalidArgument exception and an out-of-range Gather index with
an error or, on some builds, undefined reads; NaN in the points propagates silently into every score. So
everything a graph reads is checked here: names, dtypes, sizes, index ranges, finiteness.
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence

import numpy as np

from service.runtime.errors import (
    InputDtypeError,
    InputIndexError,
    InputShapeError,
    InputTypeError,
    NonFiniteInputError,
)
from service.runtime.sessions import TensorSpec

_LEVEL_INDEX = re.compile(r"^(idx|edges|self_edges)_(\d+)$")


def _shape_text(shape: Sequence[int | str]) -> str:
    return "[" + " x ".join(str(d) for d in shape) + "]"


def check_feed(feed: Mapping[str, np.ndarray], specs: Sequence[TensorSpec]) -> dict[str, np.ndarray]:
    """The encoder's inputs picked from feed (model.geometry.network_feed.collate_arrays), checked.

    feed: points [B x n_0 x 9] float32, idx_s [B x n_s], edges_s [B x n_{s+1} x K_s],
        self_edges_s [B x n_{s+1} x K_s] int64, as many levels as the frame's pyramid has.
    specs: the encoder sidecar's inputs (the first axis of each is the dynamic batch).
    Returns {spec name: array} in spec order. Raises InputShapeError (a missing level, wrong sizes),
    InputDtypeError, NonFiniteInputError (points), InputIndexError (an index outside its level).
    """
    out: dict[str, np.ndarray] = {}
    for spec in specs:
        if spec.name not in feed:
            raise InputShapeError(
                f"the frame's sampling pyramid has no {spec.name}: this model needs the pyramid of its own "
                "preprocessing config (ModelRuntime.preprocess_config)"
            )
        array = feed[spec.name]
        if array.dtype != np.dtype(spec.dtype):
            raise InputDtypeError(f"{spec.name} must be {spec.dtype}, got {array.dtype}")
        want = spec.shape[1:]
        if array.ndim != len(spec.shape) or any(
            not isinstance(w, str) and w != g for w, g in zip(want, array.shape[1:], strict=True)
        ):
            raise InputShapeError(
                f"{spec.name} must be {_shape_text(spec.shape)} for this model, got {_shape_text(array.shape)}"
            )
        out[spec.name] = array
    points = out.get("points")
    if points is not None and not np.isfinite(points).all():
        raise NonFiniteInputError("points hold NaN or inf values")
    sizes = _level_sizes(out)
    for name, array in out.items():
        match = _LEVEL_INDEX.match(name)
        if match is None or array.size == 0:
            continue
        kind, s = match.group(1), int(match.group(2))
        target = 0 if kind == "idx" else s if kind == "edges" else s + 1
        bound = sizes.get(target)
        if bound is None:
            continue  # the graph does not read that level's size (never the case for exported encoders)
        low, high = int(array.min()), int(array.max())
        if low < 0 or high >= bound:
            raise InputIndexError(
                f"{name} holds indices {low}..{high}, outside level {target}'s {bound} points"
            )
    return out


def _level_sizes(feed: Mapping[str, np.ndarray]) -> dict[int, int]:
    """Points per pyramid level: n_0 from points, n_s from idx_s."""
    sizes = {}
    if "points" in feed:
        sizes[0] = int(feed["points"].shape[1])
    for name, array in feed.items():
        match = _LEVEL_INDEX.match(name)
        if match is not None and match.group(1) == "idx":
            sizes[int(match.group(2))] = int(array.shape[1])
    return sizes


def as_centres(value: object, name: str, shape: tuple[int | None, ...]) -> np.ndarray:
    """value as a C-contiguous float32 array of `shape` (None = any size), or a typed error.

    Floating arrays of any precision are converted (centres may come back from storage as float16 or
    float64); integers, booleans and objects are refused, as are NaN and inf (also after the conversion:
    a float64 beyond float32's range becomes inf).
    """
    if not isinstance(value, np.ndarray):
        raise InputTypeError(f"{name} must be a numpy array, got {type(value).__name__}")
    if value.dtype.kind != "f":
        raise InputDtypeError(f"{name} must be a floating-point array (float32), got {value.dtype}")
    if value.ndim != len(shape) or any(
        w is not None and w != g for w, g in zip(shape, value.shape, strict=True)
    ):
        want = _shape_text(["N" if w is None else w for w in shape])
        raise InputShapeError(f"{name} must be {want} for this model, got {_shape_text(value.shape)}")
    with np.errstate(over="ignore"):  # values beyond float32 become inf, refused just below
        array = np.ascontiguousarray(value, dtype=np.float32)
    if not np.isfinite(array).all():
        raise NonFiniteInputError(f"{name} hold NaN or inf values")
    return array
