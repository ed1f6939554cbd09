"""The retrieval protocol on a hand-made table: database, queries, strict and loose GT."""

from __future__ import annotations

import numpy as np

from model.evaluation.protocol import build_protocol
from model.training.frame_table import FrameTable


def _table() -> FrameTable:
    # scene 0: frames 0-3, scene 1: frames 4-5. Database: 0, 2 (scene 0), 4 (scene 1).
    positives = [[1, 2], [0], [0], [], [5], [4]]
    negatives = [[3], [3], [], [0, 1, 2], [], []]
    return FrameTable(
        scenes=(),
        scene_of=np.array([0, 0, 0, 0, 1, 1], dtype=np.int32),
        positives=tuple(np.array(p, dtype=np.int64) for p in positives),
        negatives=tuple(np.array(n, dtype=np.int64) for n in negatives),
        in_database=np.array([True, False, True, False, True, False]),
        similar_of=(frozenset(), frozenset()),
    )


def test_queries_are_the_non_database_keyframes_and_gt_is_within_the_database() -> None:
    proto = build_protocol(_table(), [0, 1], [0, 1])
    assert proto.database.tolist() == [0, 2, 4]
    assert proto.queries.tolist() == [1, 3, 5]
    # strict: positives in the database (rows): frame 1 -> {0} -> row 0; frame 3 -> none; frame 5 -> {4} -> row 2
    assert [g.tolist() for g in proto.gt_strict] == [[0], [], [2]]
    # loose: same-scene database frames that are not negatives: frame 1 -> {0, 2}; frame 3 -> {} ; 5 -> {4}
    assert [g.tolist() for g in proto.gt_loose] == [[0, 1], [], [2]]
    assert proto.scored("strict").tolist() == [0, 2]


def test_distractor_scenes_join_the_database_only() -> None:
    proto = build_protocol(_table(), [0], [0, 1])
    assert proto.queries.tolist() == [1, 3]
    assert proto.database.tolist() == [0, 2, 4]


def test_leave_one_out_database_holds_every_keyframe_but_never_counts_the_query() -> None:
    proto = build_protocol(_table(), [0, 1], [0, 1], database="all")
    assert proto.database.tolist() == [0, 1, 2, 3, 4, 5]
    assert proto.queries.tolist() == [0, 1, 2, 3, 4, 5]
    assert [g.tolist() for g in proto.gt_strict] == [[1, 2], [0], [0], [], [5], [4]]
    assert all(q not in g for q, g in zip(proto.queries.tolist(), proto.gt_loose, strict=True))


def test_subset_keeps_queries_with_their_gt_and_the_whole_database() -> None:
    proto = build_protocol(_table(), [0, 1], [0, 1], database="all")
    sub = proto.subset(3, seed=1)
    assert len(sub.queries) == 3 and sub.database.tolist() == proto.database.tolist()
    for q, g in zip(sub.queries.tolist(), sub.gt_strict, strict=True):
        assert g.tolist() == proto.gt_strict[proto.queries.tolist().index(q)].tolist()
    assert proto.subset(None) is proto
