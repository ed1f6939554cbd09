"""Every reranker kind: builds from the registry, honours the interface, trains end to end."""

from __future__ import annotations

import dataclasses

import pytest
import torch
import torch.nn.functional as F

from model.rerankers import KINDS, RERANKERS, Reranker, RerankerConfig, build_reranker
from model.rerankers.no_correlation import UncorrelatedCSCC


def test_registry_covers_kinds() -> None:
    assert set(RERANKERS) == set(KINDS)
    assert build_reranker().cfg == RerankerConfig()


def test_paper_size_parameter_count() -> None:
    """Spec 10: ~0.392 M (SCC ~330 k incl. the authors' unused norm1, CSCC ~62 k); norm1 is left out."""
    r = build_reranker(RerankerConfig())
    count = {name: sum(p.numel() for p in m.parameters()) for name, m in r.named_children()}
    assert count == {"frame": 329_986, "pair": 62_179}
    assert sum(count.values()) + 2 * 128 == 392_421  # with norm1 = GroupNorm(128): the spec's 0.392 M


# cscc_impl only matters to the kinds that score with CSCC.
KIND_IMPLS = [(kind, "fast") for kind in KINDS] + [("cscc", "naive"), ("no_scc", "naive")]


@pytest.mark.parametrize(("kind", "impl"), KIND_IMPLS)
def test_forward_backward(rr, kind: str, impl: str) -> None:
    cfg = dataclasses.replace(rr.small, kind=kind, cscc_impl=impl)
    reranker = rr.randomize(build_reranker(cfg), seed=1)
    assert isinstance(reranker, Reranker)
    reranker.train()
    tap, nbrs = rr.tap(cfg, 4, rr.small_points, seed=1)
    centres = reranker.frame_features(tap, nbrs)
    assert centres.shape == (4, cfg.num_centres, cfg.centre_dim)
    query, candidates = centres[:1], centres[1:].unsqueeze(0)  # 1 query x 3 candidates
    scores = reranker(query, candidates)
    assert scores.shape == (1, 3)
    assert ((scores > 0) & (scores < 1)).all()
    torch.testing.assert_close(scores, reranker.score(query, candidates))
    loss = F.binary_cross_entropy(scores, torch.tensor([[1.0, 0.0, 0.0]]))
    loss.backward()
    for name, p in reranker.named_parameters():
        assert p.grad is not None and torch.isfinite(p.grad).all(), name
        assert p.grad.abs().max() > 0, f"{name} gets no gradient"


@pytest.mark.parametrize("kind", KINDS)
def test_paper_size_shapes(rr, kind: str) -> None:
    cfg = RerankerConfig(kind=kind)
    reranker = build_reranker(cfg).eval()
    tap, nbrs = rr.tap(cfg, 3, 300, seed=2)
    with torch.no_grad():
        centres = reranker.frame_features(tap, nbrs)
        scores = reranker(centres[:1], centres[1:].unsqueeze(0))
    assert centres.shape == (3, 100, 256) and scores.shape == (1, 2)
    assert ((scores > 0) & (scores < 1)).all()


@pytest.mark.parametrize("kind", KINDS)
def test_candidates_are_independent(rr, kind: str) -> None:
    """Permuting the candidates permutes the scores: nothing mixes candidates."""
    cfg = dataclasses.replace(rr.small, kind=kind)
    reranker = rr.randomize(build_reranker(cfg), seed=3).eval()
    q, c = rr.centres(cfg, 2, 5, seed=3)
    perm = torch.tensor([3, 0, 4, 2, 1])
    with torch.no_grad():
        scores = reranker(q, c)
        torch.testing.assert_close(reranker(q, c[:, perm]), scores[:, perm], rtol=1e-5, atol=1e-6)
    assert scores.std() > 0


def test_bad_shapes_raise(rr) -> None:
    cfg = rr.small
    reranker = build_reranker(cfg)
    tap, nbrs = rr.tap(cfg, 1, rr.small_points)
    with pytest.raises(ValueError):
        reranker.frame_features(tap[..., :-1], nbrs)
    with pytest.raises(ValueError):
        reranker.frame_features(tap, nbrs.int())
    q, c = rr.centres(cfg, 1, 2)
    with pytest.raises(ValueError):
        reranker.score(q, c[0])
    with pytest.raises(ValueError):
        reranker.score(q[..., :-1], c[..., :-1])


def test_no_correlation_is_the_plain_mean_of_l_c(rr) -> None:
    cfg = dataclasses.replace(rr.small, kind="no_correlation")
    pair = rr.randomize(UncorrelatedCSCC(cfg), seed=4).double()
    q, c = rr.centres(cfg, 2, 3, seed=4)
    q, c = q.double(), c.double()
    lq = pair.l_q(pair.split_heads(q))[:, None, :, :, None]  # [B x 1 x H x M_q x 1 x d]
    ld = pair.l_d(pair.split_heads(c))[:, :, :, None]  # [B x N x H x 1 x M_d x d]
    literal = pair.l_c(torch.cat(torch.broadcast_tensors(lq, ld), dim=-1)).mean(dim=(-3, -2))
    torch.testing.assert_close(pair.features(q, c), literal.flatten(-2), rtol=1e-12, atol=1e-12)


def test_frame_features_kinds_differ(rr) -> None:
    """no_scc's centres see only their neighbours: changing a point outside a centre's neighbourhood
    leaves that centre unchanged, while SCC's frame-wide aggregation may pick it up."""
    cfg = dataclasses.replace(rr.small, kind="no_scc")
    reranker = rr.randomize(build_reranker(cfg), seed=5)
    tap, nbrs = rr.tap(cfg, 1, rr.small_points, seed=5)
    outside = [p for p in range(rr.small_points) if p not in set(nbrs[0, 0].tolist())][0]
    moved = tap.clone()
    moved[0, outside] += 5.0
    with torch.no_grad():
        torch.testing.assert_close(
            reranker.frame_features(moved, nbrs)[0, 0], reranker.frame_features(tap, nbrs)[0, 0]
        )
