"""Embedding: what the encoder graph returns for one frame."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np


class Embedding(NamedTuple):
    """One frame's embedding (numpy, float32, C-contiguous, owned by the caller).

    descriptor [D] (256): the L2-normalised global descriptor, for the nearest-neighbour search.
    centres [M x C] (100 x centre_dim): the reranker's centre features, stored in the map.
    centre_xyz [M x 3]: camera-frame position (metres) of each centre, for pose estimation.
    """

    descriptor: np.ndarray
    centres: np.ndarray
    centre_xyz: np.ndarray
