"""Collate NetworkInputs into the batch of tensors the networks (and their ONNX graphs) take.

The names are the ONNX input names. For a pyramid of L levels below the input (L = 5 by default):

    points          [B x n_0 x 9] float32   xyz, normal, rgb (camera frame), NetworkInput.points
    idx_s           [B x n_s] int64         s = 1..L: level s as indices into level 0 (Pyramid.absolute)
    edges_s         [B x n_{s+1} x K_s]     s = 0..L-1: each level-(s+1) point's K_s neighbours in level s
    self_edges_s    [B x n_{s+1} x K_s]     s = 0..L-1: its K_s neighbours in level s+1 (self excluded)

A network reads the keys it needs (PoCoEncoder.input_names); the rest ride along. The numpy half
(batch_keys, collate_arrays) lives in model.geometry.network_feed, so serving builds its ONNX feed
without torch; it is re-exported here.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor

from model.geometry.network_feed import BATCH_KEYS, batch_keys, collate_arrays
from model.geometry.preprocess import NetworkInput

__all__ = ["BATCH_KEYS", "batch_keys", "collate", "collate_arrays"]


def collate(inputs: Sequence[NetworkInput], device: torch.device | str | None = None) -> dict[str, Tensor]:
    """Stack frames into tensors named as in BATCH_KEYS (see the module docstring for shapes)."""
    return {key: torch.from_numpy(value).to(device) for key, value in collate_arrays(inputs).items()}
