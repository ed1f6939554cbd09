"""Positives and negatives between the keyframes of a scene, from the asymmetric coverage matrix.

coverage[i, j] = |V_i seen by j| / |V_i| (frameoverlap.coverage_matrix): how much of what query i sees
frame j sees too (spec 6). j is a positive of i when coverage[i, j] > T_p, a negative when
coverage[i, j] <= T_n; pairs in between are ignored and a frame is neither of its own. These are within-scene labels: frames of other scenes are
negatives by construction, except those of the scene's similar scenes (the training code's business).
"""

from __future__ import annotations

import numpy as np

from model.data.build.config import LabelConfig


def label_pairs(
    coverage: np.ndarray, cfg: LabelConfig | None = None
) -> tuple[list[list[int]], list[list[int]]]:
    """(positives, negatives): per frame i, the sorted indices j != i with coverage[i, j] > T_p, resp. <= T_n.

    coverage [K x K] float (row = query).
    """
    cfg = LabelConfig() if cfg is None else cfg
    cov = np.asarray(coverage, dtype=np.float64)
    off_diagonal = ~np.eye(cov.shape[0], dtype=bool)
    positive = (cov > cfg.positive) & off_diagonal
    negative = (cov <= cfg.negative) & off_diagonal
    return (
        [np.flatnonzero(row).tolist() for row in positive],
        [np.flatnonzero(row).tolist() for row in negative],
    )
