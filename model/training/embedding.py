"""Run a model over many frames of a FrameTable in chunks (no grad): descriptors, taps, centres."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch

from model.cscpr import CENTRE_LEVEL, CSCPRModel
from model.networks.gather import flat_index, gather_rows
from model.training.frame_table import FrameTable


@dataclass(frozen=True, eq=False)
class FrameOutputs:
    """Per-frame outputs, rows in the order of the frames asked for.

    descriptor [F x D] float32; centres [F x M x C] float32 or None; centre_xyz [F x M x 3] or None;
    tap [F x P x C1] float32 (encoder tap) and centre_neighbours [F x M x K] int64, or None.
    """

    descriptor: np.ndarray
    centres: np.ndarray | None = None
    centre_xyz: np.ndarray | None = None
    tap: np.ndarray | None = None
    centre_neighbours: np.ndarray | None = None


@torch.no_grad()
def embed_frames(
    model: CSCPRModel,
    table: FrameTable,
    frames: Sequence[int],
    chunk: int = 8,
    centres: bool = False,
    taps: bool = False,
) -> FrameOutputs:
    """Descriptors (and optionally reranker centres, encoder taps) of frames; the model runs in eval mode
    and is put back in its previous mode."""
    was_training = model.training
    model.eval()
    desc, cen, cxyz, tap, nbrs = [], [], [], [], []
    try:
        for start in range(0, len(frames), chunk):
            part = [int(f) for f in frames[start : start + chunk]]
            batch = {k: torch.from_numpy(v) for k, v in table.batch(part).items()}
            out = model.encoder.forward_batch(batch)
            desc.append(out.descriptor.numpy())
            if centres:
                cen.append(model.reranker.frame_features(out.features, out.centre_neighbours).numpy())
                idx = flat_index(batch[f"idx_{CENTRE_LEVEL}"], int(batch["points"].shape[1]))
                cxyz.append(gather_rows(batch["points"][..., 0:3], idx).numpy())
            if taps:
                tap.append(out.features.numpy())
                nbrs.append(out.centre_neighbours.numpy())
    finally:
        model.train(was_training)
    return FrameOutputs(
        descriptor=np.concatenate(desc).astype(np.float32),
        centres=np.concatenate(cen).astype(np.float32) if centres else None,
        centre_xyz=np.concatenate(cxyz).astype(np.float32) if centres else None,
        tap=np.concatenate(tap).astype(np.float32) if taps else None,
        centre_neighbours=np.concatenate(nbrs).astype(np.int64) if taps else None,
    )
