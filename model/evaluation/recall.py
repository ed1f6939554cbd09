"""Recall@K of rankings against ground-truth sets, and the chance level of a protocol.

A query is a hit at K when at least one of its first K ranked database entries is in its GT (spec 7,
cumulative in K). Queries with an empty GT cannot be scored and are left out by the caller.
"""

from __future__ import annotations

from collections.abc import Sequence
from math import comb

import numpy as np


def first_hit_ranks(ranked: np.ndarray, gt: Sequence[np.ndarray]) -> np.ndarray:
    """ranked [Q x K] int (database rows, best first), gt[q] rows -> [Q] int: 1-based rank of the first
    GT entry, or 0 when none is in the K ranked."""
    ranked = np.asarray(ranked)
    if ranked.ndim != 2 or ranked.shape[0] != len(gt):
        raise ValueError(f"ranked must be [Q x K] with Q = len(gt) = {len(gt)}, got {ranked.shape}")
    out = np.zeros(ranked.shape[0], dtype=np.int64)
    for q, row in enumerate(ranked):
        hits = np.flatnonzero(np.isin(row, gt[q]))
        out[q] = hits[0] + 1 if len(hits) else 0
    return out


def recall_at_k(ranked: np.ndarray, gt: Sequence[np.ndarray], max_k: int | None = None) -> np.ndarray:
    """[max_k] float: Recall@1..max_k (max_k defaults to the ranking length, at most it)."""
    ranked = np.asarray(ranked)
    k = ranked.shape[1] if max_k is None else min(max_k, ranked.shape[1])
    if len(gt) == 0:
        return np.full(k, np.nan)
    first = first_hit_ranks(ranked, gt)
    return np.array([np.mean((first > 0) & (first <= i)) for i in range(1, k + 1)], dtype=np.float64)


def chance_recall(gt_sizes: Sequence[int], database_size: int, max_k: int) -> np.ndarray:
    """[max_k] float: expected Recall@K of a uniformly random ranking, averaged over queries:
    1 - C(N - g, K) / C(N, K) for a query with g GT entries among N database entries."""
    n = int(database_size)
    out = np.zeros(max_k, dtype=np.float64)
    if not len(gt_sizes) or n == 0:
        return np.full(max_k, np.nan)
    for k in range(1, max_k + 1):
        kk = min(k, n)
        out[k - 1] = np.mean([1.0 - comb(n - g, kk) / comb(n, kk) for g in gt_sizes])
    return out


def ranking_by_similarity(
    query: np.ndarray, database: np.ndarray, k: int, exclude: np.ndarray | None = None
) -> np.ndarray:
    """query [Q x D], database [N x D] unit descriptors -> [Q x min(k, N')] database rows by descending
    cosine similarity (ties by lower row). exclude [Q] int: a database row each query never retrieves
    (itself, in a leave-one-out protocol), -1 for none; the ranking is then one shorter."""
    sims = query @ database.T
    k = min(k, database.shape[0])
    if exclude is not None:
        rows = np.flatnonzero(np.asarray(exclude) >= 0)
        sims[rows, np.asarray(exclude)[rows]] = -np.inf
        if len(rows):
            k = min(k, database.shape[0] - 1)
    return np.argsort(-sims, axis=1, kind="stable")[:, :k]


def rerank_top(ranked: np.ndarray, scores: np.ndarray) -> np.ndarray:
    """ranked [Q x R] rows, scores [Q x R] (higher = better) -> [Q x R] rows re-sorted by score (stable:
    equal scores keep the global order)."""
    order = np.argsort(-scores, axis=1, kind="stable")
    return np.take_along_axis(ranked, order, axis=1)
