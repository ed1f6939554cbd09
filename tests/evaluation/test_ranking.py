"""model.ranking: the order of reranked candidates, the same function for evaluation and serving."""

from __future__ import annotations

import numpy as np
import pytest

from model.evaluation.recall import rerank_top
from model.ranking import RankingConfig, final_scores


def test_local_ranks_by_the_reranker_score_alone() -> None:
    cos = np.array([0.9, 0.1, 0.5])
    local = np.array([0.2, 0.8, 0.5])
    assert np.array_equal(final_scores(cos, local, RankingConfig()), local)


def test_fused_is_the_weighted_sum_and_can_overturn_either_score() -> None:
    # Candidate 0 leads globally, candidate 1 by the reranker; the fused score prefers 2, good at both.
    cos = np.array([[0.95, 0.40, 0.85]])
    local = np.array([[0.10, 0.90, 0.80]])
    fused = final_scores(cos, local, RankingConfig(mode="fused", global_weight=0.5))
    np.testing.assert_allclose(fused, [[0.525, 0.65, 0.825]])
    cands = np.array([[7, 8, 9]])
    assert rerank_top(cands, fused)[0].tolist() == [9, 8, 7]
    # Weighting the global score more puts its leader back on top.
    heavy = final_scores(cos, local, RankingConfig(mode="fused", global_weight=0.9))
    assert rerank_top(cands, heavy)[0].tolist() == [7, 9, 8]


@pytest.mark.parametrize("weight", [0.0, 0.05, 0.95, 1.0])
def test_weights_outside_the_authors_clamp_are_refused(weight: float) -> None:
    with pytest.raises(ValueError, match="global_weight"):
        RankingConfig(mode="fused", global_weight=weight)


def test_unknown_mode_and_mismatched_shapes_are_refused() -> None:
    with pytest.raises(ValueError, match="mode"):
        RankingConfig(mode="nearest")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="shape"):
        final_scores(np.zeros(3), np.zeros(4), RankingConfig())


def test_an_overlap_pose_order_needs_a_pose_stage_that_reorders() -> None:
    assert (
        RankingConfig(mode="global", verified_first="localized", pose_order="overlap").pose_order == "overlap"
    )
    with pytest.raises(ValueError, match="needs verified_first"):
        RankingConfig(mode="global", pose_order="overlap")
    with pytest.raises(ValueError, match="pose_order"):
        RankingConfig(mode="global", verified_first="pose", pose_order="nearest")  # type: ignore[arg-type]
