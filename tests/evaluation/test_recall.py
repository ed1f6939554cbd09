"""Recall@K, chance and reranking on hand-made rankings with known answers."""

from __future__ import annotations

import numpy as np
import pytest

from model.evaluation.recall import (
    chance_recall,
    first_hit_ranks,
    ranking_by_similarity,
    recall_at_k,
    rerank_top,
)


def test_recall_at_k_counts_queries_with_a_gt_entry_in_the_top_k() -> None:
    ranked = np.array([[3, 1, 2], [0, 2, 1], [1, 0, 3], [2, 3, 0]])
    gt = [np.array([3]), np.array([1]), np.array([3, 2]), np.array([5])]
    assert first_hit_ranks(ranked, gt).tolist() == [1, 3, 3, 0]
    np.testing.assert_allclose(recall_at_k(ranked, gt), [0.25, 0.25, 0.75])
    np.testing.assert_allclose(recall_at_k(ranked, gt, max_k=2), [0.25, 0.25])


def test_recall_rejects_mismatched_inputs() -> None:
    with pytest.raises(ValueError):
        recall_at_k(np.zeros((2, 3), dtype=int), [np.array([0])])


def test_chance_recall_matches_the_hypergeometric_miss_probability() -> None:
    # 1 GT among 4: R@1 = 1/4, R@2 = 1/2; 2 GT among 4: R@1 = 1/2, R@2 = 1 - C(2,2)/C(4,2) = 5/6.
    np.testing.assert_allclose(chance_recall([1], 4, 2), [0.25, 0.5])
    np.testing.assert_allclose(chance_recall([1, 2], 4, 2), [(0.25 + 0.5) / 2, (0.5 + 5 / 6) / 2])
    np.testing.assert_allclose(chance_recall([1], 4, 6)[-1], 1.0)


def test_chance_matches_random_rankings_empirically() -> None:
    rng = np.random.default_rng(0)
    gt = [np.array([0, 1]), np.array([5])]
    hits = [recall_at_k(np.stack([rng.permutation(10)[:3] for _ in gt]), gt) for _ in range(4000)]
    np.testing.assert_allclose(np.mean(hits, axis=0), chance_recall([2, 1], 10, 3), atol=0.02)


def test_ranking_by_similarity_and_rerank_top() -> None:
    db = np.eye(3, dtype=np.float32)
    q = np.array([[0.1, 0.9, 0.3], [0.8, 0.0, 0.6]], dtype=np.float32)
    ranked = ranking_by_similarity(q, db, 3)
    assert ranked.tolist() == [[1, 2, 0], [0, 2, 1]]
    scores = np.array([[0.1, 0.9, 0.5], [0.3, 0.3, 0.7]])
    assert rerank_top(ranked, scores).tolist() == [[2, 0, 1], [1, 0, 2]]  # ties keep the global order


def test_ranking_can_exclude_each_querys_own_entry() -> None:
    db = np.eye(3, dtype=np.float32)
    ranked = ranking_by_similarity(db.copy(), db, 3, exclude=np.array([0, 1, 2]))
    assert ranked.shape == (3, 2)
    assert all(q not in row for q, row in enumerate(ranked.tolist()))
