"""Putative 3D-3D correspondences between the SCC centres of a query and a candidate frame.

Each frame carries M centres, each with a feature vector [C] (the SCC/CSCC centre features) and its 3D
position in its own camera frame. Centres of the two frames that describe the same part of the scene
have similar features, so the most similar pairs are putative correspondences for a robust rigid fit.
Similarity is cosine by default; a caller that already holds the CSCC's correlation matrix passes it
instead (``similarity``), so the pose uses exactly the pairs the reranker scored.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from model.geometry.registration.errors import InvalidRegistrationInputError
from model.geometry.registration.inputs import as_matrix, as_points


@dataclass(frozen=True)
class MatchConfig:
    """How putative pairs are chosen from the similarity matrix.

    mode: "mutual" keeps pairs that are each other's nearest neighbour (few, mostly right: the usual
        choice for 100 learned centres); "topk" keeps every query centre's top_k candidates (more pairs,
        more outliers: for weak features or few centres).
    top_k: candidates per query centre in "topk" mode.
    min_similarity: pairs scoring below this are dropped (cosine lies in [-1, 1]; -1 keeps all).
    min_mutual: in "mutual" mode, when fewer than this many mutual pairs exist the top-1 pairs of every
        query centre are used instead, so RANSAC still gets a chance on low-contrast frames.
    max_matches: keep at most this many pairs, the most similar first.
    """

    mode: Literal["mutual", "topk"] = "mutual"
    top_k: int = 2
    min_similarity: float = -1.0
    min_mutual: int = 12
    max_matches: int = 300

    def __post_init__(self) -> None:
        if self.mode not in ("mutual", "topk"):
            raise ValueError(f"mode must be 'mutual' or 'topk', got {self.mode!r}")
        if self.top_k < 1 or self.max_matches < 1 or self.min_mutual < 0:
            raise ValueError("top_k and max_matches must be >= 1, min_mutual >= 0")


@dataclass(frozen=True, eq=False)
class Correspondences:
    """P putative pairs, sorted by decreasing similarity.

    query_index, candidate_index [P] int64: rows of the query / candidate centres.
    similarity [P] float32: the score of each pair.
    query_xyz, candidate_xyz [P x 3] float64: the paired 3D positions, each in its own camera frame.
    """

    query_index: np.ndarray
    candidate_index: np.ndarray
    similarity: np.ndarray
    query_xyz: np.ndarray
    candidate_xyz: np.ndarray

    def __len__(self) -> int:
        return int(self.query_index.shape[0])


def cosine_similarity(query_features: np.ndarray, candidate_features: np.ndarray) -> np.ndarray:
    """[M x K] float32 cosine similarities of query_features [M x C] and candidate_features [K x C].

    Any float dtype is accepted (stored centres are float16); zero vectors get similarity 0.
    """
    q = as_matrix(query_features, "query centre features")
    c = as_matrix(candidate_features, "candidate centre features")
    if q.shape[1] != c.shape[1]:
        raise InvalidRegistrationInputError(
            f"query and candidate centre features differ in width: {q.shape[1]} vs {c.shape[1]}"
        )
    q = q / np.maximum(np.linalg.norm(q, axis=1, keepdims=True), 1e-12)
    c = c / np.maximum(np.linalg.norm(c, axis=1, keepdims=True), 1e-12)
    return q @ c.T


def _pairs_from_similarity(sim: np.ndarray, cfg: MatchConfig) -> tuple[np.ndarray, np.ndarray]:
    """Row and column indices [P] of the pairs cfg selects from sim [M x K] (unsorted)."""
    m, k = sim.shape
    best_col = sim.argmax(axis=1)
    if cfg.mode == "mutual":
        best_row = sim.argmax(axis=0)
        rows = np.flatnonzero(best_row[best_col] == np.arange(m))
        if rows.shape[0] >= cfg.min_mutual:
            return rows, best_col[rows]
        return np.arange(m), best_col
    top = min(cfg.top_k, k)
    cols = np.argpartition(-sim, top - 1, axis=1)[:, :top] if top < k else np.tile(np.arange(k), (m, 1))
    return np.repeat(np.arange(m), top), cols.reshape(-1)


def match_centres(
    query_xyz: np.ndarray,
    candidate_xyz: np.ndarray,
    *,
    query_features: np.ndarray | None = None,
    candidate_features: np.ndarray | None = None,
    similarity: np.ndarray | None = None,
    cfg: MatchConfig | None = None,
) -> Correspondences:
    """Putative pairs between query centres (query_xyz [M x 3]) and candidate centres (candidate_xyz [K x 3]).

    Give either the centre features (query_features [M x C], candidate_features [K x C]; cosine
    similarity) or a precomputed similarity [M x K] (higher is more alike, e.g. the CSCC correlation).
    Returns Correspondences sorted by decreasing similarity (possibly empty).
    Raises InvalidRegistrationInputError for mismatched shapes, NaN or inf.
    """
    cfg = MatchConfig() if cfg is None else cfg
    q_xyz = as_points(query_xyz, "query centre xyz")
    c_xyz = as_points(candidate_xyz, "candidate centre xyz")
    if similarity is None:
        if query_features is None or candidate_features is None:
            raise InvalidRegistrationInputError(
                "give the centre features of both frames, or a similarity matrix"
            )
        sim = cosine_similarity(query_features, candidate_features)
    else:
        sim = as_matrix(similarity, "similarity")
    if sim.shape != (q_xyz.shape[0], c_xyz.shape[0]):
        raise InvalidRegistrationInputError(
            f"similarity is {sim.shape} but there are {q_xyz.shape[0]} query and {c_xyz.shape[0]} candidate centres"
        )
    if sim.size == 0:
        rows = cols = np.empty(0, dtype=np.int64)
    else:
        rows, cols = _pairs_from_similarity(sim, cfg)
    scores = sim[rows, cols]
    keep = scores >= cfg.min_similarity
    rows, cols, scores = rows[keep], cols[keep], scores[keep]
    order = np.argsort(-scores, kind="stable")[: cfg.max_matches]
    rows, cols = rows[order].astype(np.int64), cols[order].astype(np.int64)
    return Correspondences(
        query_index=rows,
        candidate_index=cols,
        similarity=scores[order].astype(np.float32),
        query_xyz=q_xyz[rows],
        candidate_xyz=c_xyz[cols],
    )
