"""NetworkInputs -> the named numpy arrays a network (or its ONNX graph) is fed: numpy only.

The names are the ONNX input names. For a pyramid of L levels below the input (L = 5 by default):

    points          [B x n_0 x 9] float32   xyz, normal, rgb (camera frame), NetworkInput.points
    idx_s           [B x n_s] int64         s = 1..L: level s as indices into level 0 (Pyramid.absolute)
    edges_s         [B x n_{s+1} x K_s]     s = 0..L-1: each level-(s+1) point's K_s neighbours in level s
    self_edges_s    [B x n_{s+1} x K_s]     s = 0..L-1: its K_s neighbours in level s+1 (self excluded)

It lives here, not beside the torch collate (model.batch), so that the serving runtime, which never
imports torch, builds its ONNX feed with exactly the code training uses.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from model.geometry.preprocess import NetworkInput


def batch_keys(num_levels: int = 5) -> tuple[str, ...]:
    """Every key collate_arrays() produces for a pyramid of num_levels levels below the input, in order."""
    return (
        "points",
        *(f"idx_{s}" for s in range(1, num_levels + 1)),
        *(f"edges_{s}" for s in range(num_levels)),
        *(f"self_edges_{s}" for s in range(num_levels)),
    )


BATCH_KEYS: tuple[str, ...] = batch_keys()


def collate_arrays(inputs: Sequence[NetworkInput]) -> dict[str, np.ndarray]:
    """Stack frames into numpy arrays named as in BATCH_KEYS (what an ONNX Runtime session is fed).

    Raises ValueError for an empty list or frames whose point counts or pyramids differ.
    """
    if not inputs:
        raise ValueError("cannot collate an empty list of frames")
    first = inputs[0]
    shapes = (first.points.shape, first.pyramid.sizes(), tuple(e.shape for e in first.pyramid.edges))
    for i, item in enumerate(inputs[1:], start=1):
        other = (item.points.shape, item.pyramid.sizes(), tuple(e.shape for e in item.pyramid.edges))
        if other != shapes:
            raise ValueError(f"frame {i} has points/pyramid shapes {other}, frame 0 has {shapes}")
    levels = first.pyramid.num_levels - 1
    out = {"points": np.stack([item.points for item in inputs]).astype(np.float32, copy=False)}
    for s in range(1, levels + 1):
        out[f"idx_{s}"] = np.stack([item.pyramid.absolute[s] for item in inputs]).astype(np.int64, copy=False)
    for s in range(levels):
        out[f"edges_{s}"] = np.stack([item.pyramid.edges[s] for item in inputs]).astype(np.int64, copy=False)
        out[f"self_edges_{s}"] = np.stack([item.pyramid.self_edges[s] for item in inputs]).astype(
            np.int64, copy=False
        )
    return {key: out[key] for key in batch_keys(levels)}
