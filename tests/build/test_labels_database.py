"""Positives / negatives from a coverage matrix, and the database as a dominating set."""

from __future__ import annotations

import networkx as nx
import numpy as np
import pytest

from model.data.build.config import LabelConfig
from model.data.build.database import database_frames, keyframe_graph
from model.data.build.labels import label_pairs


def test_label_pairs_follow_the_thresholds_and_exclude_the_frame_itself() -> None:
    cov = np.array(
        [
            [1.0, 0.5, 0.2, 0.0],
            [0.3, 1.0, 0.01, 0.05],
            [0.21, 0.011, 1.0, 0.0],
            [0.0, 0.0, 0.0, 1.0],
        ]
    )
    positives, negatives = label_pairs(cov, LabelConfig(positive=0.2, negative=0.01))
    assert positives == [[1], [0], [0], []]  # > T_p strictly: 0.2 is not a positive
    assert negatives == [[3], [2], [3], [0, 1, 2]]  # <= T_n: 0.01 is a negative, 0.011 is not


def test_database_dominates_the_positive_graph_and_keeps_isolated_frames() -> None:
    rng = np.random.default_rng(3)
    cov = rng.random((30, 30)) ** 6
    np.fill_diagonal(cov, 1.0)
    cov[7, :] = 0.0
    cov[:, 7] = 0.0
    cov[7, 7] = 1.0
    positives, negatives = label_pairs(cov)
    database = database_frames(positives, negatives, "positive")
    graph = keyframe_graph(positives, negatives, "positive")
    assert nx.is_dominating_set(graph, database)
    assert 7 in database  # a frame with no positive can only dominate itself
    assert len(database) < 30
    assert database == sorted(database)


def test_nonnegative_graph_has_an_edge_unless_both_are_negatives_of_each_other() -> None:
    positives = [[], [], []]
    negatives = [[1], [0], [0]]  # 0-1: negative both ways; 0-2: only 2 -> 0; 1-2: neither
    graph = keyframe_graph(positives, negatives, "nonnegative")
    assert sorted(graph.edges) == [(0, 2), (1, 2)]
    database = database_frames(positives, negatives, "nonnegative")
    assert nx.is_dominating_set(graph, database)


def test_unknown_graph_is_an_error() -> None:
    with pytest.raises(ValueError, match="positive"):
        keyframe_graph([[]], [[]], "nearest")
