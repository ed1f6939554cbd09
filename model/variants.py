"""Registry of named model variants: encoder + reranker + preprocessing, as one frozen ModelConfig.

    paper           the authors' configuration (spec 3.3, 4): 29.94 M encoder parameters, 3.8 GMAC/frame.
    cpu             the served model for 2-core CPU serving: a narrow, shallow encoder and a 2-head CSCC
                    keeping 64 pairs (measured figures at CPU_ENCODER).
    cpu_fast        the cpu networks on a smaller input (1500 points, pyramid levels 1-2 of 400 / 200 points,
                    8 reducer neighbours): the candidate within encoder + SCC <= 20 ms on one core (issue 15;
                    figures above CPU_FAST_ENCODER). The cpu checkpoint's weights load into it unchanged.
    test            tiny, for unit tests.
    attention, no_scc, no_correlation
                    the paper's Table II reranker ablations on the cpu encoder (so they train on CPU).

A checkpoint stores its ModelConfig; get_variant(name) rebuilds the config of a registered name.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

from model.encoders.config import EncoderConfig
from model.geometry.preprocess import PreprocessConfig
from model.geometry.pyramid import PyramidConfig
from model.rerankers.config import RerankerConfig

__all__ = [
    "CPU_ENCODER",
    "CPU_RERANKER",
    "PAPER_ENCODER",
    "TEST_ENCODER",
    "VARIANTS",
    "EncoderConfig",
    "ModelConfig",
    "PreprocessConfig",
    "RerankerConfig",
    "get_variant",
]


@dataclass(frozen=True)
class ModelConfig:
    """Everything that defines a model: what it is called, its networks and its input.

    name: the registry name (or a user's name for a custom config).
    encoder: the PoCo encoder.
    reranker: the reranker; its dense_dim must equal the encoder's tap width (embed_dims[1]).
    preprocess: how frames become network inputs (points, pyramid).
    """

    name: str
    encoder: EncoderConfig = field(default_factory=EncoderConfig)
    reranker: RerankerConfig = field(default_factory=RerankerConfig)
    preprocess: PreprocessConfig = field(default_factory=PreprocessConfig)

    def __post_init__(self) -> None:
        if self.reranker.dense_dim != self.encoder.tap_dim:
            raise ValueError(
                f"reranker.dense_dim ({self.reranker.dense_dim}) must equal the encoder's tap width "
                f"embed_dims[1] ({self.encoder.tap_dim})"
            )
        pyramid = self.preprocess.pyramid
        if len(pyramid.sizes) != len(self.encoder.embed_dims) + 1:
            raise ValueError(
                f"the encoder's {len(self.encoder.embed_dims)} stages need a pyramid of "
                f"{len(self.encoder.embed_dims) + 1} levels, got {pyramid.sizes}"
            )
        if self.reranker.num_centres != pyramid.sizes[2] or self.reranker.centre_knn != pyramid.knn[2]:
            raise ValueError(
                f"reranker centres {self.reranker.num_centres}x{self.reranker.centre_knn} must match pyramid "
                f"level 3 and edges[2]: {pyramid.sizes[2]}x{pyramid.knn[2]}"
            )


PAPER_ENCODER = EncoderConfig()

# The served model, chosen by measurement on this project's 2-core machine (ONNX Runtime 1 intra-op
# thread unless said, spinning off, random init, machine shared with other jobs: load average 3.2-3.7).
# Measured with a scratch sweep that exported each candidate (model.export) and took the median of 20
# (encoder) / 40 (reranker) InferenceSession.run calls; `python bench/bench_encoder_onnx.py` and
# `python bench/bench_rerank.py` measure the registered variants the same way.
# Encoder + SCC per frame, 2 threads, the first TUM fr1/xyz frame:
#     embed_dims (32, 64, 128, 256), heads (2, 2, 4, 4), layers (1, 1, 3, 1), mlp 4, head_dim 32:
#         33-73 ms, 2.12 M encoder parameters; the level-1 context-cluster block and reducer 0 lead
#     heads (1, 1, 2, 2), layers (1, 1, 1, 1), mlp 2, head_dim 16 (this CPU_ENCODER):  18.4-20.2 ms
# Fast CSCC, one query x N=20 candidates (C = heads * head_dim):
#     paper (8 x 32, K=500, hidden 128):                               68 ms (1 thread), 86 ms (2)
#     4 x 16, K=128, hidden 32:  8.0 ms;   4 x 16, K=64: 4.5-8.7 ms;   2 x 16, K=64: 2.2-2.7 ms
#     2 x 32, K=64, hidden 32 (CPU_RERANKER):                          2.4-3.4 ms (1 thread), 2.6-2.9 (2)
# TopK over heads x 10 000 logits per candidate is ~40 % of the reranker's time, so heads drive it.
CPU_ENCODER = EncoderConfig(
    embed_dims=(32, 64, 128, 256),
    heads=(1, 1, 2, 2),
    layers=(1, 1, 1, 1),
    mlp_ratios=(2, 2, 2, 2),
    head_dim=16,
    reducer_neighbours=(16, 16, None, None),
)
# Two departures from the authors' reranker settings, both found by training it (issue 5): with the
# authors' init (trunc-normal std 0.02) these 32-64-channel layers start with a constant score and SCC
# gradients of ~1e-10, and with masked pairs counted as l_c(0) (lc_zero) the ~10 000 masked pairs
# outweigh the 64 kept ones as soon as l_c's biases move: in both cases the reranking BCE stays at the
# entropy of the positives' base rate (0.6616 for 3 positives + 5 negatives) for hundreds of steps at
# lr 1e-3. With 1/sqrt(fan_in) weights and the paper's wording for masked pairs (excluded) it falls
# (0.63 after 150 steps on the same data). Neither changes the parameter count or the cost.
CPU_RERANKER = RerankerConfig(
    dense_dim=CPU_ENCODER.tap_dim,
    heads=2,
    head_dim=32,
    max_matches=64,
    cscc_hidden=32,
    score_hidden=32,
    masked_pairs="excluded",
    init_std=None,
)

# cpu_fast: the cpu networks (weights interchangeable) on a smaller input, for the issue-15 budget
# (encoder + SCC <= 20 ms median on one core). The voxel target stays the cpu's, so normals come from the
# same neighbourhoods and only fewer of the voxelised points are drawn. Measured on this 2-core host with
# experiments/campaign/sweep_variants.py (random init, ONNX Runtime 1 intra-op thread, the first TUM fr1/xyz
# frame, candidates interleaved; medians of rounds): the host was shared with 5 other engineers' jobs
# (load average 8-15 on 2 CPUs), so wall clock there was 75-240 ms for anything and only this thread's CPU
# time is comparable. cpu_fast / cpu thread CPU, two sweeps (load average before-after):
#     encoder + SCC:  30.2 / 45.4 ms (load 12.4-11.2),  22.5 / 40.2 ms (14.9-15.4)     = 0.67, 0.56
#     preprocessing (preprocess_frame, served widths, 1 thread): 21.0 / 27.2, 19.1 / 30.7 = 0.77, 0.62
# Scaled to the cpu variant's quiet-host 34 ms (bench_encoder_onnx.py, load ~1) that is 19-23 ms: NOT shown
# to fit with margin; rerun `python experiments/campaign/sweep_variants.py` on a quiet host before serving
# it. Smaller still: 1200 points, levels 300 / 150, reducer neighbours (8, 8, 10, 5): 19.0 / 40.2 ms (0.47),
# preprocessing 15.1 / 30.7 (one sweep, load 14.9-15.4); it has 1.5 level-2 points per reranker centre
# (cpu_fast 2, cpu 3). MAC counts (model.networks.complexity, implemented): cpu 142 M, cpu_fast 92 M per frame; the
# fixed levels 3-5 (reducers 2-3, stages 2-3: 60 M) are what is left.
CPU_FAST_ENCODER = replace(CPU_ENCODER, reducer_neighbours=(8, 8, None, None))
CPU_FAST_PREPROCESS = PreprocessConfig(
    num_points=1500,
    pyramid=PyramidConfig(sizes=(400, 200, 100, 40, 20), knn=(98, 50, 20, 10, 10)),
)

TEST_ENCODER = EncoderConfig(
    embed_dims=(16, 32, 32, 32),
    heads=(1, 1, 2, 2),
    layers=(1, 1, 1, 1),
    mlp_ratios=(2, 2, 2, 2),
    head_dim=8,
    guidance_dim=8,
    weightnet_hidden=(8,),
    weightnet_dim=4,
    reducer_neighbours=(8, 8, None, None),
)


def _reranker(encoder: EncoderConfig, **kwargs: object) -> RerankerConfig:
    return RerankerConfig(dense_dim=encoder.tap_dim, **kwargs)  # type: ignore[arg-type]


def _variants() -> dict[str, ModelConfig]:
    cpu = ModelConfig("cpu", CPU_ENCODER, CPU_RERANKER)
    return {
        "paper": ModelConfig("paper", PAPER_ENCODER, _reranker(PAPER_ENCODER)),
        "cpu": cpu,
        "cpu_fast": ModelConfig("cpu_fast", CPU_FAST_ENCODER, CPU_RERANKER, CPU_FAST_PREPROCESS),
        "test": ModelConfig(
            "test",
            TEST_ENCODER,
            _reranker(TEST_ENCODER, heads=2, head_dim=8, cscc_hidden=16, score_hidden=16),
        ),
        **{
            kind: replace(cpu, name=kind, reranker=replace(cpu.reranker, kind=kind))
            for kind in ("attention", "no_scc", "no_correlation")
        },
    }


VARIANTS: dict[str, ModelConfig] = _variants()


def get_variant(name: str) -> ModelConfig:
    """The registered ModelConfig called `name`; KeyError listing the known names otherwise."""
    try:
        return VARIANTS[name]
    except KeyError:
        raise KeyError(f"unknown model variant {name!r}; known: {', '.join(sorted(VARIANTS))}") from None
