"""Mlp: Linear -> GELU -> Linear, the authors' ``clusters.Mlp`` (its Dropout(0) is left out: a no-op)."""

from __future__ import annotations

import torch
from torch import nn


class Mlp(nn.Module):
    """Two Linear layers with an exact (erf) GELU between them.

    fc1 and fc2 are public: CSCC's fast path reads l_c's weights directly (spec 11.3).
    """

    def __init__(self, in_dim: int, hidden: int, out_dim: int) -> None:
        super().__init__()
        self.fc1 = nn.Linear(in_dim, hidden)
        self.act = nn.GELU()
        self.fc2 = nn.Linear(hidden, out_dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """x [... x in_dim] -> [... x out_dim]."""
        return self.fc2(self.act(self.fc1(x)))
