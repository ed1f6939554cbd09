"""Training samples of the global loss: 1 query + P positives + P negatives (spec 5.1).

Queries: training frames with at least ``min_positives`` GT positives (the authors: 3). With fewer
than P positives a query's positives are drawn with repetition (only when min_positives < P, meant for
small real datasets whose frames have few keyframe positives).
Negatives before mining: ``same_scene_negatives`` (1) same-scene GT negatives and the rest random
frames of other scenes that are not similar scenes (if the scene has no GT negative, all come from
other scenes). After mining (model.training.mining), the P negatives are drawn uniformly from the
frame's pool of mined negatives.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from model.training.frame_table import FrameTable


@dataclass(frozen=True)
class SamplingConfig:
    """positives (= negatives) per sample, minimum positives of a query, same-scene negatives before mining.

    queries_per_epoch: an epoch draws this many queries at random (all when None), as the authors cap an
    epoch at max_iteration frames re-drawn before each mining round; on a CPU budget it lets mining and
    validation happen several times within one pass over a large dataset.
    """

    positives: int = 3
    min_positives: int = 3
    same_scene_negatives: int = 1
    queries_per_epoch: int | None = None

    def __post_init__(self) -> None:
        if self.positives < 1 or self.min_positives < 1:
            raise ValueError("positives and min_positives must be >= 1")


@dataclass(frozen=True)
class Sample:
    """One training sample, global frame indices: query, positives [P], negatives [P]."""

    query: int
    positives: tuple[int, ...]
    negatives: tuple[int, ...]

    @property
    def frames(self) -> tuple[int, ...]:
        """query, positives, negatives: the order of the network batch of this sample."""
        return (self.query, *self.positives, *self.negatives)


class TripletSampler:
    """Draws Samples over the training frames of a FrameTable (see the module docstring)."""

    def __init__(self, table: FrameTable, frames: np.ndarray, cfg: SamplingConfig) -> None:
        self.table = table
        self.cfg = cfg
        self.frames = np.asarray(frames, dtype=np.int64)
        allowed = set(self.frames.tolist())
        self._positives = {
            int(f): np.array([p for p in table.positives[f] if int(p) in allowed], dtype=np.int64)
            for f in self.frames
        }
        self.queries = np.array(
            [f for f in self.frames if len(self._positives[int(f)]) >= cfg.min_positives], dtype=np.int64
        )
        self._admissible = {int(f): table.admissible_negatives(int(f), self.frames) for f in self.queries}
        self.pools: dict[int, np.ndarray] = {}
        if len(self.queries) == 0:
            raise ValueError(
                f"no training frame has >= {cfg.min_positives} positives; lower min_positives or add data"
            )
        empty = [int(q) for q in self.queries if len(self._admissible[int(q)]) == 0]
        if empty:
            raise ValueError(
                f"{len(empty)} queries have no admissible negative (train on more than one scene group)"
            )

    def admissible(self, frame: int) -> np.ndarray:
        """Admissible negatives of a query among the training frames."""
        return self._admissible[int(frame)]

    def positives_of(self, frame: int) -> np.ndarray:
        """GT positives of a query among the training frames."""
        return self._positives[int(frame)]

    def set_pools(self, pools: dict[int, np.ndarray]) -> None:
        """Mined negative pools (query -> frames); used from now on."""
        self.pools = dict(pools)

    def sample(self, query: int, rng: np.random.Generator) -> Sample:
        """A Sample for one query."""
        p = self.cfg.positives
        pos = self._positives[int(query)]
        positives = rng.choice(pos, size=p, replace=len(pos) < p)
        pool = self.pools.get(int(query))
        if pool is not None and len(pool):
            negatives = rng.choice(pool, size=p, replace=len(pool) < p)
        else:
            negatives = self._initial_negatives(int(query), rng)
        return Sample(int(query), tuple(int(x) for x in positives), tuple(int(x) for x in negatives))

    def _initial_negatives(self, query: int, rng: np.random.Generator) -> np.ndarray:
        p = self.cfg.positives
        admissible = self._admissible[query]
        same_scene = admissible[self.table.scene_of[admissible] == self.table.scene_of[query]]
        other = admissible[self.table.scene_of[admissible] != self.table.scene_of[query]]
        take_same = min(self.cfg.same_scene_negatives, len(same_scene)) if len(other) else len(same_scene)
        chosen = []
        if take_same:
            chosen.append(rng.choice(same_scene, size=min(take_same, p), replace=False))
        rest = p - sum(len(c) for c in chosen)
        source = other if len(other) else same_scene
        if rest > 0:
            chosen.append(rng.choice(source, size=rest, replace=len(source) < rest))
        return np.concatenate(chosen)

    def epoch_size(self) -> int:
        """Queries per epoch."""
        cap = self.cfg.queries_per_epoch
        return len(self.queries) if cap is None else min(cap, len(self.queries))

    def epoch(self, rng: np.random.Generator) -> np.ndarray:
        """The queries of one epoch, shuffled (a random subset of epoch_size() of them)."""
        return rng.permutation(self.queries)[: self.epoch_size()]


def sqrt_shares(groups: np.ndarray) -> np.ndarray:
    """Sampling probabilities [N] of N items labelled groups [N]: each group's total share is
    proportional to the square root of its size (between one share per item and one per group)."""
    _, which, counts = np.unique(groups, return_inverse=True, return_counts=True)
    weights = 1.0 / np.sqrt(counts[which])
    return weights / weights.sum()
