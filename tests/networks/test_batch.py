"""collate(): names, shapes and dtypes of the batch dict; mismatched frames are refused."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from model.batch import BATCH_KEYS, collate, collate_arrays
from model.geometry.preprocess import NetworkInput


def test_names_shapes_and_dtypes(frames: list[NetworkInput]) -> None:
    batch = collate(frames)
    assert tuple(batch) == BATCH_KEYS
    assert batch["points"].shape == (2, 3000, 9) and batch["points"].dtype == torch.float32
    sizes, knn = (800, 300, 100, 40, 20), (98, 50, 20, 10, 10)
    for s in range(5):
        assert batch[f"idx_{s + 1}"].shape == (2, sizes[s]) and batch[f"idx_{s + 1}"].dtype == torch.int64
        assert batch[f"edges_{s}"].shape == (2, sizes[s], knn[s]) == batch[f"self_edges_{s}"].shape
        assert batch[f"edges_{s}"].dtype == torch.int64
    np.testing.assert_array_equal(batch["idx_3"][1].numpy(), frames[1].pyramid.absolute[3])
    np.testing.assert_array_equal(batch["self_edges_2"][0].numpy(), frames[0].pyramid.self_edges[2])


def test_refuses_empty_and_mismatched_frames(frames: list[NetworkInput]) -> None:
    with pytest.raises(ValueError, match="empty"):
        collate_arrays([])
    short = dataclasses.replace(frames[1], points=frames[1].points[:2999])
    with pytest.raises(ValueError, match="frame 1"):
        collate_arrays([frames[0], short])
