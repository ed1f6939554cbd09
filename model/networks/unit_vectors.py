"""l2_normalize: F.normalize without the Expand it exports to.

F.normalize divides by ``norm.clamp_min(eps).expand_as(x)``; the TorchScript exporter writes that
expand as an ONNX Expand, which materialises the norms at the input's full size before the Div (8 % of
the cpu reranker graph's kernel time for N = 20 candidates). Div broadcasts by itself, so dividing by
the [... x 1] norms gives the same values with one pass less.
"""

from __future__ import annotations

import torch


def l2_normalize(x: torch.Tensor, dim: int = -1, eps: float = 1e-12) -> torch.Tensor:
    """x [...] -> x / max(||x||_2 along dim, eps), the same values as F.normalize(x, dim=dim, eps=eps)."""
    return x / torch.linalg.vector_norm(x, dim=dim, keepdim=True).clamp_min(eps)
