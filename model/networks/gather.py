"""Neighbourhood gathers over a batch of clouds through flat indices (ONNX: a single Gather).

Index tables arrive per cloud (values in 0..n-1). Adding b*n to cloud b's table once per forward lets
every later gather read rows of the [B*n x C] matrix directly: a row copy (fast on CPU) that exports to
ONNX as one Gather with a dynamic batch, instead of a GatherElements over an expanded index.
"""

from __future__ import annotations

from typing import Literal

import torch
import torch.nn.functional as F
from torch import Tensor


def flat_index(index: Tensor, num_points: int) -> Tensor:
    """Per-cloud indices -> indices into the flattened batch.

    index [B x ...] int64 with values in 0..num_points-1 -> [B x ...] int64 with values in 0..B*num_points-1.
    """
    batch = torch.arange(index.shape[0], dtype=index.dtype, device=index.device)
    offset = (batch * num_points).reshape((-1,) + (1,) * (index.dim() - 1))
    return index + offset


def static_sizes(x: Tensor, dims: slice | tuple[int, ...]) -> tuple[int, ...]:
    """Sizes of x that are fixed for a model and its pyramid (every size but the batch), as Python ints.

    Written into reshapes next to a -1 batch, they make an exported graph hold constants instead of
    Shape -> Gather -> Concat chains (a few thousand tiny ONNX nodes for the whole encoder). While
    tracing, torch warns (TracerWarning) that the values are frozen: that is intended.
    """
    sizes = x.shape[dims] if isinstance(dims, slice) else tuple(x.shape[d] for d in dims)
    return tuple(int(s) for s in sizes)


def gather_flat(x: Tensor, flat: Tensor) -> Tensor:
    """Rows picked by flat indices, as a matrix: x [B x N x C] (or [B*N x C]), flat [B x ...] -> [P x C].

    P = flat.numel(), in flat's order (for a [B x M x K] table: cloud, centre, neighbour).
    """
    c = int(x.shape[-1])
    return x.reshape(-1, c).index_select(0, flat.reshape(-1))


def gather_rows(x: Tensor, flat: Tensor) -> Tensor:
    """Rows of a batch of point features picked by flat indices.

    x [B x N x C], flat [B x ...] (from flat_index with num_points = N) -> [B x ... x C].
    """
    return gather_flat(x, flat).reshape((-1, *static_sizes(flat, slice(1, None)), int(x.shape[-1])))


def exporting() -> bool:
    """True while torch.onnx / torch.export / TorchScript tracing records the graph."""
    return bool(torch.onnx.is_in_onnx_export() or torch.compiler.is_exporting() or torch.jit.is_tracing())


def neighbour_reduce(x: Tensor, flat: Tensor, mode: Literal["mean", "max"]) -> Tensor:
    """Mean or max of each neighbourhood's features without materialising [B x M x K x C] where it pays.

    x [B x N x C] (or [B*N x C]), flat [B x M x K] (flat_index with num_points = N) -> [B x M x C].
    Same values (and gradients) on every path. embedding_bag fuses gather and reduction: for the mean it
    is ~5x faster than gather + mean; for the max its forward is slower than gather + amax (C = 64:
    6 vs 2.6 ms for 800 x 98) but its backward is far faster than index_select's scatter-add (11 vs 47 ms
    forward + backward), so it is used for the max only when autograd records. While exporting, the
    plain gather + reduction is used: it maps to Gather + ReduceMean/ReduceMax, embedding_bag does not.
    """
    m, k = static_sizes(flat, (1, 2))
    c = int(x.shape[-1])
    use_bag = not exporting() and (mode == "mean" or (torch.is_grad_enabled() and x.requires_grad))
    if not use_bag:
        gathered = gather_rows(x, flat)
        return gathered.mean(dim=2) if mode == "mean" else gathered.amax(dim=2)
    out = F.embedding_bag(flat.reshape(-1, k), x.reshape(-1, c), mode=mode)
    return out.reshape(-1, m, c)
