"""The retrieval protocol over a FrameTable (spec 7, 11.7): queries, database and ground truth.

* Database: the database keyframes (dominating set) of every scene in the database roles (the test
  scenes and any distractor datasets), so retrieval is cross-scene.
* Queries: the keyframes of the query scenes that are not in the database (a query is never its own
  database entry, spec 11.7).
* Strict GT (the default): the database frames that are the query's positives (coverage > T_p).
* Loose GT (the authors'): the database frames of the query's scene that are not its negatives
  (coverage > T_n) and are not the query.
GT holds within a scene: a frame of another scene (similar scenes included) is never a hit. Queries
with an empty GT are not scored; their number is reported.

database="all" (an option for scenes whose dominating set is a frame or two, e.g. a short sequence of
one small room): every keyframe of the database scenes is in the database and every keyframe of the
query scenes is a query, ranked against all database frames but itself (leave one out).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from model.training.frame_table import FrameTable


@dataclass(frozen=True, eq=False)
class Protocol:
    """queries [Q] and database [N]: global frame indices; gt_strict[q] / gt_loose[q]: database rows."""

    queries: np.ndarray
    database: np.ndarray
    gt_strict: tuple[np.ndarray, ...]
    gt_loose: tuple[np.ndarray, ...]

    def subset(self, max_queries: int | None, seed: int = 0) -> Protocol:
        """The protocol with a seeded random subset of at most max_queries queries (database unchanged)."""
        if max_queries is None or max_queries >= len(self.queries):
            return self
        keep = np.sort(np.random.default_rng(seed).choice(len(self.queries), max_queries, replace=False))
        return Protocol(
            queries=self.queries[keep],
            database=self.database,
            gt_strict=tuple(self.gt_strict[k] for k in keep),
            gt_loose=tuple(self.gt_loose[k] for k in keep),
        )

    def scored(self, gt: str) -> np.ndarray:
        """[Q'] indices into queries whose GT of kind gt ("strict" or "loose") is non-empty."""
        sets = self.gt_strict if gt == "strict" else self.gt_loose
        return np.array([q for q, s in enumerate(sets) if len(s)], dtype=np.int64)


def build_protocol(
    table: FrameTable,
    query_scenes: Sequence[int],
    database_scenes: Sequence[int],
    database: str = "dominating",
) -> Protocol:
    """Protocol of the given scene indices of table (see the module docstring); database is
    "dominating" (spec 7) or "all" (leave one out)."""
    if database not in ("dominating", "all"):
        raise ValueError(f"database must be 'dominating' or 'all', got {database!r}")
    db_scenes = np.array(sorted(set(database_scenes)), dtype=np.int32)
    q_scenes = np.array(sorted(set(query_scenes)), dtype=np.int32)
    every = np.ones(len(table.scene_of), dtype=bool)
    in_db = table.in_database if database == "dominating" else every
    in_q = ~table.in_database if database == "dominating" else every
    db = np.flatnonzero(in_db & np.isin(table.scene_of, db_scenes)).astype(np.int64)
    queries = np.flatnonzero(in_q & np.isin(table.scene_of, q_scenes)).astype(np.int64)
    row = {int(f): k for k, f in enumerate(db)}
    strict, loose = [], []
    for q in queries:
        pos = sorted(row[int(p)] for p in table.positives[q] if int(p) in row and int(p) != int(q))
        strict.append(np.array(pos, np.int64))
        same = db[table.scene_of[db] == table.scene_of[q]]
        keep = same[~np.isin(same, table.negatives[q]) & (same != q)]
        loose.append(np.array(sorted(row[int(f)] for f in keep), np.int64))
    return Protocol(queries=queries, database=db, gt_strict=tuple(strict), gt_loose=tuple(loose))
