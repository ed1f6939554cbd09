"""Parameter and multiply-accumulate counts of a PoCo encoder, per stage (spec section 10).

MACs count Linear and matmul terms only, as the spec does. Two conventions:

* "spec": the authors' computation. A PCF's guidance Linear runs on every [M x K x 2g] pair; a context
  cluster computes the [M x N] similarity, aggregates with a dense masked [M x N] matmul and dispatches
  with another (H x M x N x D each). This is the convention of the spec's 3.8 GMAC per frame.
* "implemented": what this code runs (the same function): the guidance Linear's feature half runs on
  the N dense points and its key on the M centres; the guidance scores reach their channels through a
  0/1 [h x C4] matmul; aggregation and dispatch are a scatter-add and a gather (no MACs). torch.utils.flop_counter agrees with it exactly (tests/networks/test_complexity.py).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from torch import nn

from model.encoders.config import NUM_STAGES, EncoderConfig
from model.geometry.pyramid import PyramidConfig

Convention = Literal["spec", "implemented"]
STAGE_NAMES = ("embed", "S0", "R1", "S1", "R2", "S2", "R3", "S3", "head")


@dataclass(frozen=True)
class StageCount:
    """One row of the table: name, parameters, MACs per frame (both conventions)."""

    name: str
    params: int
    macs_spec: int
    macs_implemented: int


def _pcf_macs(
    cin: int,
    cout: int,
    n: int,
    m: int,
    k: int,
    heads: int,
    cfg: EncoderConfig,
    residual: bool,
    convention: Convention,
) -> int:
    """MACs of one PCF layer: N dense points of Cin channels -> M sparse points, K neighbours each."""
    c4, g, w = cout // 4, cfg.guidance_dim, cfg.weightnet_dim
    pairs = m * k
    wn_dims = (12, *cfg.weightnet_hidden, w)
    macs = pairs * 12 * g  # position encoding
    macs += n * cin * c4 + n * c4 * g  # feature, guidance feature (on the dense points)
    if convention == "spec":
        macs += pairs * 2 * g * 8
    else:  # gx half on the N points, pe half on the pairs, the key (max layers only) on the M points
        macs += n * g * 8 + pairs * g * 8 + (0 if residual else m * 2 * g * 8)
    macs += pairs * 8 * heads  # guidance score
    if convention == "implemented":
        macs += pairs * heads * c4  # spreading the h scores over the C4 channels (a 0/1 matmul)
    macs += pairs * sum(a * b for a, b in zip(wn_dims[:-1], wn_dims[1:], strict=True))  # WeightNet
    macs += pairs * c4 * w  # sum over K against the kernel weights
    macs += m * c4 * w * (cout // 2) + m * (cout // 2) * cout  # projection
    macs += m * cin * cout  # shortcut
    return macs


def _reducer_macs(
    s: int, cfg: EncoderConfig, sizes: tuple[int, ...], knn: tuple[int, ...], convention: Convention
) -> int:
    dims = (cfg.in_channels, *cfg.embed_dims)
    n, m, k = sizes[s], sizes[s + 1], cfg.reducer_knn(s, knn[s])
    macs = _pcf_macs(dims[s], dims[s + 1], n, m, k, cfg.reducer_heads, cfg, False, convention)
    for _ in range(cfg.reducer_residual_blocks):
        macs += _pcf_macs(dims[s + 1], dims[s + 1], m, m, k, cfg.reducer_heads, cfg, True, convention)
    return macs


def _stage_macs(s: int, cfg: EncoderConfig, sizes: tuple[int, ...], convention: Convention) -> int:
    d, heads, dh = cfg.embed_dims[s], cfg.heads[s], cfg.head_dim
    n, m = sizes[s + 1], sizes[s + 2]
    hidden = heads * dh
    per_block = n * d * 2 * hidden + n * hidden * d + 2 * n * d * int(d * cfg.mlp_ratios[s])
    per_block += heads * m * n * dh * (3 if convention == "spec" else 1)  # similarity (+ aggregate, dispatch)
    return cfg.layers[s] * per_block


def _head_macs(cfg: EncoderConfig, sizes: tuple[int, ...], convention: Convention) -> int:
    n = sizes[NUM_STAGES]
    return _pcf_macs(cfg.embed_dims[-1], cfg.descriptor_dim, n, 1, n, cfg.head_heads, cfg, False, convention)


def encoder_macs(
    cfg: EncoderConfig,
    pyramid: PyramidConfig | None = None,
    num_points: int = 3000,
    convention: Convention = "spec",
) -> dict[str, int]:
    """MACs per frame of each stage (STAGE_NAMES order) for num_points input points and this pyramid."""
    pyramid = PyramidConfig() if pyramid is None else pyramid
    sizes = (num_points, *pyramid.sizes)
    out: dict[str, int] = {}
    for s in range(NUM_STAGES):
        out["embed" if s == 0 else f"R{s}"] = _reducer_macs(s, cfg, sizes, pyramid.knn, convention)
        out[f"S{s}"] = _stage_macs(s, cfg, sizes, convention)
    out["head"] = _head_macs(cfg, sizes, convention)
    return {name: out[name] for name in STAGE_NAMES}


def encoder_params(encoder: nn.Module) -> dict[str, int]:
    """Parameters of each stage of a built PoCoEncoder (STAGE_NAMES order; the final GNs in their stage)."""
    parts: dict[str, nn.Module] = {"head": encoder.head}
    for s in range(NUM_STAGES):
        parts["embed" if s == 0 else f"R{s}"] = encoder.reducers[s]
        parts[f"S{s}"] = encoder.stages[s]
    return {name: sum(p.numel() for p in parts[name].parameters()) for name in STAGE_NAMES}


def encoder_table(
    encoder: nn.Module, pyramid: PyramidConfig | None = None, num_points: int = 3000
) -> list[StageCount]:
    """Per-stage parameters and MACs of a built PoCoEncoder (its .cfg), plus a final "total" row."""
    params = encoder_params(encoder)
    spec = encoder_macs(encoder.cfg, pyramid, num_points, "spec")
    impl = encoder_macs(encoder.cfg, pyramid, num_points, "implemented")
    rows = [StageCount(n, params[n], spec[n], impl[n]) for n in STAGE_NAMES]
    rows.append(StageCount("total", sum(params.values()), sum(spec.values()), sum(impl.values())))
    return rows
