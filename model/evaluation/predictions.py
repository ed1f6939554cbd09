"""Exported predictions: every evaluated frame's descriptor and reranker centres, in one .npz.

    preds = export_predictions(model, table, frames, path)   # runs the model once per frame
    preds = load_predictions(path)                            # scoring needs no encoder pass

Arrays (F frames, rows in the order given):
    frames       [F] int64    global frame indices of the FrameTable the predictions were made on
    names        [F] unicode  <dataset>/<scene>/<frame id>
    descriptor   [F x D] float32 unit global descriptors
    centres      [F x M x C] float32 reranker centre features
    centre_xyz   [F x M x 3] float32 their camera-frame positions
    model        [] unicode   the ModelConfig JSON; fingerprint [] unicode: the checkpoint's fingerprint
    seconds_per_frame [] float64: encoder + SCC time per frame (batches of `chunk`)
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from model.config_json import canonical_json
from model.cscpr import CSCPRModel
from model.training.embedding import embed_frames
from model.training.frame_table import FrameTable


@dataclass(frozen=True, eq=False)
class Predictions:
    """The arrays of a predictions file (see the module docstring)."""

    frames: np.ndarray
    names: np.ndarray
    descriptor: np.ndarray
    centres: np.ndarray
    centre_xyz: np.ndarray
    model: str
    fingerprint: str
    seconds_per_frame: float

    def rows(self, frames: np.ndarray) -> np.ndarray:
        """Rows of the given global frame indices (KeyError when one was not predicted)."""
        index = {int(f): k for k, f in enumerate(self.frames)}
        return np.array([index[int(f)] for f in frames], dtype=np.int64)


def export_predictions(
    model: CSCPRModel,
    table: FrameTable,
    frames: Sequence[int],
    path: Path,
    fingerprint: str = "",
    chunk: int = 8,
) -> Predictions:
    """Run model on frames of table and write the .npz at path; returns what it wrote."""
    started = time.perf_counter()
    out = embed_frames(model, table, frames, chunk=chunk, centres=True)
    per_frame = (time.perf_counter() - started) / max(len(frames), 1)
    preds = Predictions(
        frames=np.asarray(frames, dtype=np.int64),
        names=np.array([table.frame_name(int(f)) for f in frames], dtype=str),
        descriptor=out.descriptor,
        centres=out.centres if out.centres is not None else np.zeros((len(frames), 0, 0), np.float32),
        centre_xyz=out.centre_xyz
        if out.centre_xyz is not None
        else np.zeros((len(frames), 0, 3), np.float32),
        model=canonical_json(model.cfg),
        fingerprint=fingerprint,
        seconds_per_frame=per_frame,
    )
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez(
        path,
        frames=preds.frames,
        names=preds.names,
        descriptor=preds.descriptor,
        centres=preds.centres,
        centre_xyz=preds.centre_xyz,
        model=np.array(preds.model),
        fingerprint=np.array(preds.fingerprint),
        seconds_per_frame=np.array(per_frame),
    )
    return preds


def load_predictions(path: Path) -> Predictions:
    """Read a predictions .npz (no pickle)."""
    with np.load(path, allow_pickle=False) as data:
        return Predictions(
            frames=data["frames"],
            names=data["names"],
            descriptor=data["descriptor"],
            centres=data["centres"],
            centre_xyz=data["centre_xyz"],
            model=str(data["model"]),
            fingerprint=str(data["fingerprint"]),
            seconds_per_frame=float(data["seconds_per_frame"]),
        )
