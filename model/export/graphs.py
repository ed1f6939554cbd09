"""The two exported graphs of a CSCPRModel, as traceable modules with named, shaped inputs and outputs.

    encoder.onnx   one frame's network input (batch-dynamic)  ->  descriptor, centres, centre_xyz
    reranker.onnx  query centres [M x C], candidate centres [N x M x C] (N dynamic)  ->  scores [N]

TensorSpec lists give the names, dtypes and shapes written into the sidecars; a str dimension is a
dynamic axis, an int a fixed size of this model and its pyramid.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor, nn

from model.cscpr import CENTRE_LEVEL, CSCPRModel

BATCH_AXIS = "batch"
CANDIDATE_AXIS = "candidates"
ENCODER_OUTPUTS: tuple[str, ...] = ("descriptor", "centres", "centre_xyz")
RERANKER_INPUTS: tuple[str, ...] = ("query_centres", "candidate_centres")
RERANKER_OUTPUTS: tuple[str, ...] = ("scores",)


@dataclass(frozen=True)
class TensorSpec:
    """One graph input or output: name, numpy dtype name, shape (str = dynamic axis)."""

    name: str
    dtype: str
    shape: tuple[int | str, ...]

    def to_dict(self) -> dict[str, object]:
        """JSON form for the sidecar."""
        return {"name": self.name, "dtype": self.dtype, "shape": list(self.shape)}


def encoder_input_specs(model: CSCPRModel) -> tuple[TensorSpec, ...]:
    """The encoder graph's inputs (model.geometry.network_feed names) with this model's pyramid sizes.

    The kNN tables are as wide as the encoder reads them (EncoderConfig.table_widths), so serving builds
    only those columns; the runtime reads the widths back from these specs.
    """
    pre = model.cfg.preprocess
    sizes = (pre.num_points, *pre.pyramid.sizes)
    widths = model.cfg.encoder.table_widths(pre.pyramid)
    specs = {
        "points": TensorSpec("points", "float32", (BATCH_AXIS, pre.num_points, model.cfg.encoder.in_channels))
    }
    for s in range(1, len(sizes)):
        specs[f"idx_{s}"] = TensorSpec(f"idx_{s}", "int64", (BATCH_AXIS, sizes[s]))
    for s in range(len(pre.pyramid.knn)):
        for prefix, width in (("edges", widths.edges[s]), ("self_edges", widths.self_edges[s])):
            specs[f"{prefix}_{s}"] = TensorSpec(f"{prefix}_{s}", "int64", (BATCH_AXIS, sizes[s + 1], width))
    return tuple(specs[name] for name in model.input_names)


def encoder_output_specs(model: CSCPRModel) -> tuple[TensorSpec, ...]:
    """descriptor [batch x D], centres [batch x M x C], centre_xyz [batch x M x 3]."""
    m = model.cfg.preprocess.pyramid.sizes[CENTRE_LEVEL - 1]
    return (
        TensorSpec("descriptor", "float32", (BATCH_AXIS, model.cfg.encoder.descriptor_dim)),
        TensorSpec("centres", "float32", (BATCH_AXIS, m, model.cfg.reranker.centre_dim)),
        TensorSpec("centre_xyz", "float32", (BATCH_AXIS, m, 3)),
    )


def reranker_input_specs(model: CSCPRModel) -> tuple[TensorSpec, ...]:
    """query_centres [M x C], candidate_centres [candidates x M x C]."""
    m, c = model.cfg.reranker.num_centres, model.cfg.reranker.centre_dim
    return (
        TensorSpec("query_centres", "float32", (m, c)),
        TensorSpec("candidate_centres", "float32", (CANDIDATE_AXIS, m, c)),
    )


def reranker_output_specs(model: CSCPRModel) -> tuple[TensorSpec, ...]:
    """scores [candidates], in (0, 1), higher = more likely the same place."""
    return (TensorSpec("scores", "float32", (CANDIDATE_AXIS,)),)


class EncoderGraph(nn.Module):
    """CSCPRModel.embed with positional inputs in input_names order (what the tracer records)."""

    def __init__(self, model: CSCPRModel) -> None:
        super().__init__()
        self.model = model
        self.input_names = model.input_names

    def forward(self, *inputs: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """inputs as in encoder_input_specs -> (descriptor [B x D], centres [B x M x C], centre_xyz [B x M x 3])."""
        return tuple(self.model.embed(dict(zip(self.input_names, inputs, strict=True))))  # type: ignore[return-value]


class RerankerGraph(nn.Module):
    """CSCPRModel.rerank for one query: query_centres [M x C], candidate_centres [N x M x C] -> scores [N]."""

    def __init__(self, model: CSCPRModel) -> None:
        super().__init__()
        self.model = model

    def forward(self, query_centres: Tensor, candidate_centres: Tensor) -> Tensor:  # noqa: D102
        return self.model.rerank(query_centres, candidate_centres)


def example_centres(model: CSCPRModel, candidates: int, seed: int = 0) -> tuple[Tensor, Tensor]:
    """Random unit-scale query [M x C] and candidate [N x M x C] centres to trace the reranker with."""
    gen = torch.Generator().manual_seed(seed)
    m, c = model.cfg.reranker.num_centres, model.cfg.reranker.centre_dim
    return torch.randn(m, c, generator=gen), torch.randn(candidates, m, c, generator=gen)
