"""Dense-map validation during training: the protocol's split, recalls with a known answer, the ground
truth of a tiny hand-made sequence, and validate_dense on it."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from model.cscpr import CSCPRModel
from model.training.validation import (
    DenseScene,
    DenseSplit,
    DenseValidation,
    dense_recalls,
    mean_r1,
    validate_dense,
)
from model.variants import get_variant

VARIANT = get_variant("test")


def test_the_split_is_the_served_protocols() -> None:
    from service.retrieval_eval import DenseProtocol

    ours, served = DenseSplit(), DenseProtocol()
    assert (ours.map_fraction, ours.map_every, ours.query_every, ours.top_n) == (
        served.map_fraction,
        served.map_every,
        served.query_every,
        served.top_n,
    )
    for frames in (5, 64, 200, 723, 798):
        assert ours.split(frames) == served.split(frames)


def test_recalls_of_hand_made_scores() -> None:
    # 3 queries x 4 map frames. q0: frame 2 covers 70 %, frame 1 30 %; q1: frame 0 covers 50 %;
    # q2: nothing over 20 % (never counted).
    coverage = np.array([[0.0, 0.3, 0.7, 0.0], [0.5, 0.1, 0.0, 0.0], [0.1, 0.0, 0.0, 0.15]])
    # Global order: q0 -> 1, 2, ...; q1 -> 3, 0, ...; q2 -> 0, ...
    cosine = np.array([[0.1, 0.9, 0.8, 0.0], [0.5, 0.2, 0.1, 0.6], [0.9, 0.1, 0.2, 0.3]])
    # The reranker sees the top 2 by cosine: q0 [1, 2] -> prefers 2; q1 [3, 0] -> keeps 3 first.
    local = np.array([[0.1, 0.9], [0.8, 0.2], [0.5, 0.4]])
    figures = dense_recalls(coverage, cosine, local, top_n=2)
    assert figures["20"]["counted"] == 2 and figures["40"]["counted"] == 2 and figures["60"]["counted"] == 1
    # > 20 %: q0's first global candidate (frame 1, 30 %) is a positive, q1's (frame 3) is not.
    assert figures["20"]["global"] == {"r1": 0.5, "r3": 1.0}
    # > 60 %: only q0 counts; global puts frame 1 first, the reranker frame 2.
    assert figures["60"]["global"]["r1"] == 0.0 and figures["60"]["rerank"]["r1"] == 1.0
    # > 40 %: q0 needs frame 2 (reranked first), q1 frame 0 (second in both orders).
    assert figures["40"]["global"]["r1"] == 0.0 and figures["40"]["rerank"]["r1"] == 0.5
    assert figures["40"]["rerank"]["r3"] == 1.0  # the top 2 hold both positives
    assert mean_r1(figures, "global") == pytest.approx((0.5 + 0.0 + 0.0) / 3)
    assert mean_r1(figures, "rerank") == pytest.approx((0.5 + 0.5 + 1.0) / 3)
    empty = dense_recalls(np.zeros((2, 3)), np.zeros((2, 3)), None, top_n=2)
    assert empty["60"]["global"]["r1"] is None and mean_r1(empty, "global") == -1.0


def test_a_tiny_sequence_gives_the_known_ground_truth_and_recalls(tiny_room: Path, tmp_path: Path) -> None:
    # A (x=0), B (x=2) are the map, C (x=4) and D (facing away) the queries (conftest.tiny_room).
    folder = tiny_room
    split = DenseSplit(map_fraction=0.5, map_every=1, query_every=1, top_n=20)
    scene = DenseScene.build("room", "7scenes", folder, VARIANT.preprocess, split, cache_dir=tmp_path / "c")
    assert scene.map_count == 2 and len(scene.inputs) == 4
    np.testing.assert_allclose(scene.coverage, [[0.167, 0.583], [0.0, 0.0]], atol=0.02)
    cached = DenseScene.build("room", "7scenes", folder, VARIANT.preprocess, split, cache_dir=tmp_path / "c")
    np.testing.assert_array_equal(cached.coverage, scene.coverage)
    torch.manual_seed(0)
    model = CSCPRModel(VARIANT)
    result = validate_dense(model, DenseValidation((scene,), select="room"))
    room = result["scenes"]["room"]
    # Only C counts (at 20 and 40 %, B is its one positive); nothing covers 60 % of a query.
    assert [room[t]["counted"] for t in ("20", "40", "60")] == [1, 1, 0]
    assert room["60"]["global"]["r1"] is None
    # With two map frames the top 3 always holds B, whatever the untrained model ranks first.
    assert room["20"]["global"]["r3"] == 1.0 and room["20"]["rerank"]["r3"] == 1.0
    assert room["20"]["global"]["r1"] in (0.0, 1.0)
    assert result["global"] == room["20"]["global"]["r1"]  # mean over the thresholds that count
    with pytest.raises(ValueError, match="selection scene"):
        DenseValidation((scene,), select="elsewhere")
