"""RerankerConfig: paper defaults, derived sizes, validation."""

from __future__ import annotations

import dataclasses

import pytest

from model.rerankers import KINDS, RerankerConfig


def test_paper_defaults() -> None:
    cfg = RerankerConfig()
    assert (cfg.kind, cfg.dense_dim, cfg.heads, cfg.head_dim, cfg.max_matches) == ("cscc", 128, 8, 32, 500)
    assert (cfg.num_centres, cfg.centre_knn, cfg.masked_pairs, cfg.cscc_impl) == (100, 20, "lc_zero", "fast")
    assert cfg.centre_dim == 256 and cfg.mlp_hidden == 512
    assert set(KINDS) == {"cscc", "attention", "no_scc", "no_correlation"}


def test_frozen() -> None:
    with pytest.raises(dataclasses.FrozenInstanceError):
        RerankerConfig().heads = 4  # type: ignore[misc]


@pytest.mark.parametrize(
    "kwargs",
    [
        {"kind": "transformer"},
        {"masked_pairs": "zero"},
        {"cscc_impl": "slow"},
        {"max_matches": 10_001},
        {"heads": 0},
        {"mlp_ratio": 0.001},
        {"attn_self_layers": -1},
    ],
)
def test_invalid(kwargs: dict) -> None:
    with pytest.raises(ValueError):
        RerankerConfig(**kwargs)
