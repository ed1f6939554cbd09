"""CSCC: the fast form equals the naive (literal) form; top-k; normalisers; masked-pair modes; batching."""

from __future__ import annotations

import dataclasses

import pytest
import torch

from model.rerankers import RerankerConfig
from model.rerankers.cscc import CSCC

FIRST_LAYERS = ("split", "pairs")


def assert_features_close(fast: torch.Tensor, naive: torch.Tensor, rtol: float) -> None:
    """|fast - naive| <= rtol * max|naive| (the sums reach ~1e3 with random weights, so a bound relative
    to their scale is what float32 can promise)."""
    scale = naive.abs().max().item()
    err = (fast - naive).abs().max().item()
    assert err <= rtol * scale, f"max error {err:.3e} > {rtol:.0e} x scale {scale:.3e}"


@pytest.mark.parametrize("masked_pairs", ["lc_zero", "excluded"])
@pytest.mark.parametrize(("train", "n"), [(True, 1), (False, 2)])
def test_fast_equals_naive_paper_size(rr, masked_pairs: str, train: bool, n: int) -> None:
    """Float32, paper size; train and eval mode (nothing in CSCC depends on the mode: no dropout or
    batch statistics), several candidate counts (more in the float64 test below)."""
    cscc = rr.randomize(CSCC(RerankerConfig(masked_pairs=masked_pairs)), seed=n)
    cscc.train(train)
    q, c = rr.centres(RerankerConfig(), 1, n, seed=10 + n)
    with torch.no_grad():
        naive = cscc.naive_features(q, c)
        for first_layer in FIRST_LAYERS:
            assert_features_close(cscc.fast_features(q, c, first_layer), naive, rtol=1e-5)


@pytest.mark.parametrize("masked_pairs", ["lc_zero", "excluded"])
@pytest.mark.parametrize("n", [1, 2, 7])
def test_fast_equals_naive_float64(rr, masked_pairs: str, n: int) -> None:
    cfg = dataclasses.replace(rr.small, masked_pairs=masked_pairs)
    cscc = rr.randomize(CSCC(cfg), seed=n).double()
    q, c = rr.centres(cfg, 2, n, seed=n)
    q, c = q.double(), c.double()
    naive = cscc.naive_features(q, c)
    for first_layer in FIRST_LAYERS:
        assert_features_close(cscc.fast_features(q, c, first_layer), naive, rtol=1e-12)


def test_scores_equal_at_init_scale_with_biases(rr) -> None:
    """Init-sized weights (scores far from saturation) with non-zero biases: scores agree to 1e-5."""
    cfg = RerankerConfig()
    cscc = rr.randomize(CSCC(cfg), seed=7, scale=0.02 * 16, bias_std=0.1)
    q, c = rr.centres(cfg, 1, 2, seed=7)
    with torch.no_grad():
        cscc.impl = "naive"
        naive = cscc(q, c)
        cscc.impl = "fast"
        fast = cscc(q, c)
    assert ((naive > 0.01) & (naive < 0.99)).all()
    torch.testing.assert_close(fast, naive, rtol=0, atol=1e-5)


def test_gradients_equal(rr) -> None:
    cfg = rr.small
    grads = {}
    for impl in ("naive", "fast"):
        cscc = rr.randomize(CSCC(dataclasses.replace(cfg, cscc_impl=impl)), seed=11).double()
        q, c = rr.centres(cfg, 2, 3, seed=11)
        q, c = q.double().requires_grad_(), c.double().requires_grad_()
        cscc(q, c).sum().backward()
        grads[impl] = {name: p.grad for name, p in cscc.named_parameters()} | {"q": q.grad, "c": c.grad}
    for name, g in grads["naive"].items():
        assert g is not None and g.abs().max() > 0, name
        torch.testing.assert_close(grads["fast"][name], g, rtol=1e-9, atol=1e-12, msg=name)


def test_negative_alpha(rr) -> None:
    """alpha2 < 0 reverses the ranking of cosines; the fast form must follow (it ranks alpha2 * cos)."""
    cfg = rr.small
    cscc = rr.randomize(CSCC(cfg), seed=2).double()
    with torch.no_grad():
        cscc.alpha.fill_(-1.7)
        cscc.beta.fill_(0.4)
    q, c = rr.centres(cfg, 1, 4, seed=2)
    q, c = q.double(), c.double()
    assert_features_close(cscc.fast_features(q, c), cscc.naive_features(q, c), rtol=1e-12)


def test_top_k_keeps_exactly_max_matches_largest(rr) -> None:
    cfg = RerankerConfig()
    cscc = rr.randomize(CSCC(cfg), seed=5)
    q, c = rr.centres(cfg, 2, 3, seed=5)
    with torch.no_grad():
        logits = cscc.match_logits(q, c)
        kept, idx = cscc.top_pairs(logits)
    assert logits.shape == (2, 3, 8, 10_000) and kept.shape == idx.shape == (2, 3, 8, 500)
    # 500 distinct pairs per head and candidate ...
    keep = torch.zeros_like(logits).scatter(-1, idx, 1.0)
    assert (keep.sum(dim=-1) == 500).all()
    # ... and they are the largest correlations C = sigmoid(beta2 + logits).
    corr = torch.sigmoid(cscc.beta + logits)
    smallest_kept = corr.masked_fill(keep == 0, float("inf")).amin(dim=-1)
    largest_dropped = corr.masked_fill(keep == 1, float("-inf")).amax(dim=-1)
    assert (smallest_kept >= largest_dropped).all()
    # match_logits is alpha2 * cos of the per-head slices.
    qh, ch = cscc.split_heads(q), cscc.split_heads(c)
    cos = torch.nn.functional.cosine_similarity(qh[:, None, :, :, None], ch[:, :, :, None], dim=-1)
    torch.testing.assert_close(logits, (cscc.alpha * cos).flatten(-2), rtol=1e-5, atol=1e-6)


def test_masked_pairs_modes(rr) -> None:
    """The modes differ only through l_c(0): equal at init (zero biases), different with biases."""
    cfg = rr.small
    q, c = rr.centres(cfg, 1, 2, seed=3)
    lc_zero, excluded = CSCC(cfg), CSCC(dataclasses.replace(cfg, masked_pairs="excluded"))
    with torch.no_grad():
        assert all((m.bias == 0).all() for m in lc_zero.modules() if isinstance(m, torch.nn.Linear))
        excluded.load_state_dict(lc_zero.state_dict())
        torch.testing.assert_close(lc_zero(q, c), excluded(q, c))
        lc_zero.l_c.fc1.bias.fill_(0.3)
        excluded.l_c.fc1.bias.fill_(0.3)
        assert not torch.allclose(lc_zero.features(q, c), excluded.features(q, c))


def test_batch_of_queries(rr) -> None:
    """B queries with N candidates each = B separate calls (the flattened row offsets are per query)."""
    cfg = rr.small
    cscc = rr.randomize(CSCC(cfg), seed=8)
    q, c = rr.centres(cfg, 3, 4, seed=8)
    with torch.no_grad():
        together = cscc(q, c)
        alone = torch.cat([cscc(q[k : k + 1], c[k : k + 1]) for k in range(3)])
        per_candidate = torch.cat([cscc(q, c[:, k : k + 1]) for k in range(4)], dim=1)
    assert together.shape == (3, 4)
    torch.testing.assert_close(together, alone, rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(together, per_candidate, rtol=1e-5, atol=1e-6)
