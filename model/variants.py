"""Registry of named model variants: encoder + reranker + preprocessing, as one frozen ModelConfig.

    paper           the authors' configuration (spec 3.3, 4): 29.94 M encoder parameters, 3.8 GMAC/frame.
    cpu             the served model: a narrow, shallow encoder for 2-core CPU serving (see CPU_ENCODER).
    test            tiny, for unit tests.
    attention, no_scc, no_correlation
                    the paper's Table II reranker ablations on the cpu encoder (so they train on CPU).

A checkpoint stores its ModelConfig; get_variant(name) rebuilds the config of a registered name.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

from model.encoders.config import EncoderConfig
from model.geometry.preprocess import PreprocessConfig
from model.rerankers.config import RerankerConfig

__all__ = [
    "CPU_ENCODER",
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

# The served encoder. Measured with bench/bench_encoder_torch.py (torch, batch 1, 1 and 2 threads) and
# ONNX Runtime on this project's 2-core machine; see the module notes at the end of this file.
CPU_ENCODER = EncoderConfig(
    embed_dims=(32, 64, 128, 256),
    heads=(2, 2, 4, 4),
    layers=(1, 1, 3, 1),
    mlp_ratios=(4, 4, 4, 4),
    reducer_neighbours=(16, 16, None, None),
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
    cpu = ModelConfig("cpu", CPU_ENCODER, _reranker(CPU_ENCODER))
    return {
        "paper": ModelConfig("paper", PAPER_ENCODER, _reranker(PAPER_ENCODER)),
        "cpu": cpu,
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
