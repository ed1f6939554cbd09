"""Putative centre pairs from feature similarity: mutual nearest neighbours, top-k, thresholds, errors."""

from __future__ import annotations

import numpy as np
import pytest

from model.geometry.registration import InvalidRegistrationInputError, MatchConfig, match_centres
from model.geometry.registration.correspondences import cosine_similarity


def _features(seed: int, m: int = 40, c: int = 32) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Candidate features [m x c], query features that are a noisy permutation of them, the permutation."""
    rng = np.random.default_rng(seed)
    cand = rng.normal(size=(m, c))
    perm = rng.permutation(m)
    return cand, cand[perm] + 0.05 * rng.normal(size=(m, c)), perm


def test_mutual_matches_recover_the_permutation_with_positions() -> None:
    cand, query, perm = _features(0)
    rng = np.random.default_rng(1)
    q_xyz, c_xyz = rng.random((40, 3)), rng.random((40, 3))
    pairs = match_centres(
        q_xyz, c_xyz, query_features=query.astype(np.float16), candidate_features=cand.astype(np.float16)
    )
    assert len(pairs) == 40
    np.testing.assert_array_equal(pairs.candidate_index, perm[pairs.query_index])
    np.testing.assert_array_equal(pairs.query_xyz, q_xyz[pairs.query_index])
    np.testing.assert_array_equal(pairs.candidate_xyz, c_xyz[pairs.candidate_index])
    assert (np.diff(pairs.similarity) <= 0).all()


def test_topk_gives_k_pairs_per_query_centre_and_thresholds_cut() -> None:
    cand, query, _ = _features(2)
    xyz = np.zeros((40, 3))
    pairs = match_centres(
        xyz, xyz, query_features=query, candidate_features=cand, cfg=MatchConfig(mode="topk", top_k=3)
    )
    assert len(pairs) == 120
    assert np.bincount(pairs.query_index, minlength=40).tolist() == [3] * 40
    strict = match_centres(
        xyz,
        xyz,
        query_features=query,
        candidate_features=cand,
        cfg=MatchConfig(mode="topk", top_k=3, min_similarity=0.9),
    )
    assert len(strict) == 40  # only the true partner is that similar
    capped = match_centres(
        xyz, xyz, query_features=query, candidate_features=cand, cfg=MatchConfig(max_matches=7)
    )
    assert len(capped) == 7


def test_too_few_mutual_pairs_fall_back_to_every_query_centres_best() -> None:
    # All query centres prefer candidate 0: one mutual pair only.
    sim = np.full((6, 4), 0.1, dtype=np.float32)
    sim[:, 0] = np.linspace(0.5, 0.9, 6)
    xyz = np.zeros((6, 3))
    one = match_centres(xyz, np.zeros((4, 3)), similarity=sim, cfg=MatchConfig(min_mutual=0))
    assert len(one) == 1 and one.query_index[0] == 5
    fallback = match_centres(xyz, np.zeros((4, 3)), similarity=sim, cfg=MatchConfig(min_mutual=3))
    assert len(fallback) == 6 and (fallback.candidate_index == 0).all()


def test_cosine_similarity_handles_zero_vectors_and_float16() -> None:
    a = np.array([[1.0, 0.0], [0.0, 0.0]], dtype=np.float16)
    b = np.array([[2.0, 0.0], [0.0, 3.0]], dtype=np.float16)
    np.testing.assert_allclose(cosine_similarity(a, b), [[1.0, 0.0], [0.0, 0.0]])


def test_bad_inputs_raise_typed_errors() -> None:
    cand, query, _ = _features(3, m=5)
    xyz = np.zeros((5, 3))
    with pytest.raises(InvalidRegistrationInputError, match="width"):
        match_centres(xyz, xyz, query_features=query, candidate_features=cand[:, :10])
    with pytest.raises(InvalidRegistrationInputError, match="similarity"):
        match_centres(xyz, xyz)
    with pytest.raises(InvalidRegistrationInputError, match="similarity is"):
        match_centres(xyz, xyz, similarity=np.zeros((5, 4)))
    bad = query.copy()
    bad[0, 0] = np.inf
    with pytest.raises(InvalidRegistrationInputError, match="NaN or inf"):
        match_centres(xyz, xyz, query_features=bad, candidate_features=cand)
    assert len(match_centres(np.zeros((0, 3)), xyz, similarity=np.zeros((0, 5)))) == 0
