"""The variant registry: names, validation, ablations share the cpu encoder."""

from __future__ import annotations

import dataclasses

import pytest

from model.encoders.config import EncoderConfig
from model.rerankers.config import RerankerConfig
from model.variants import VARIANTS, ModelConfig, get_variant


def test_registered_names_and_unknown_name_error() -> None:
    assert {"paper", "cpu", "test", "attention", "no_scc", "no_correlation"} <= set(VARIANTS)
    assert get_variant("paper").encoder == EncoderConfig()
    with pytest.raises(KeyError, match="unknown model variant 'large'.*paper"):
        get_variant("large")


def test_ablations_are_the_cpu_model_with_another_reranker() -> None:
    cpu = get_variant("cpu")
    for kind in ("attention", "no_scc", "no_correlation"):
        variant = get_variant(kind)
        assert variant.name == kind and variant.reranker.kind == kind
        assert variant.encoder == cpu.encoder and variant.preprocess == cpu.preprocess
    assert cpu.reranker.kind == "cscc"


def test_reranker_width_follows_the_tap_and_configs_are_frozen() -> None:
    for cfg in VARIANTS.values():
        assert cfg.reranker.dense_dim == cfg.encoder.embed_dims[1]
    with pytest.raises(ValueError, match="dense_dim"):
        ModelConfig("bad", EncoderConfig(), RerankerConfig(dense_dim=64))
    with pytest.raises(dataclasses.FrozenInstanceError):
        get_variant("cpu").encoder.embed_dims = (1, 2, 3, 4)  # type: ignore[misc]


@pytest.mark.parametrize(
    "kwargs",
    [{"embed_dims": (64, 128, 320)}, {"embed_dims": (64, 128, 320, 500)}, {"reducer_neighbours": (0, 1, 1, 1)},
     {"descriptor_dim": 100}, {"layers": (1, 0, 1, 1)}],
)  # fmt: skip
def test_encoder_config_rejects_impossible_sizes(kwargs: dict) -> None:
    with pytest.raises(ValueError):
        EncoderConfig(**kwargs)
