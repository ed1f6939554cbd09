"""Hard-negative mining (spec 5.1): per query, 13 hard + 7 random admissible negatives.

Step 1: descriptors of all training frames (the model in eval mode). Step 2: rank every training frame
by cosine distance to each query. Step 3: walk the ranking and keep the first ``hard`` admissible
frames (same-scene GT negatives, or frames of non-similar other scenes). Step 4: fill the pool up to
``pool`` with random admissible frames not already in it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from model.training.sampling import TripletSampler


@dataclass(frozen=True)
class MiningConfig:
    """every: mine at the start of epoch e when every > 0, e >= start and (e - start) % every == 0.
    pool: negatives kept per query (20); hard_ratio: share of them that are the hardest (0.66 -> 13).
    max_frames: mine among a seeded random subset of this many training frames (plus the queries of
    the coming epoch) instead of all of them: a CPU run cannot afford an encoder pass over every
    training frame each round; None = all frames, as the authors."""

    every: int = 2
    start: int = 1
    pool: int = 20
    hard_ratio: float = 0.66
    max_frames: int | None = None

    @property
    def hard(self) -> int:
        return int(self.pool * self.hard_ratio)

    def due(self, epoch: int) -> bool:
        """Whether mining runs at the start of `epoch`."""
        return self.every > 0 and epoch >= self.start and (epoch - self.start) % self.every == 0


def mine_pools(
    sampler: TripletSampler,
    queries: np.ndarray,
    frames: np.ndarray,
    descriptors: np.ndarray,
    cfg: MiningConfig,
    rng: np.random.Generator,
) -> dict[int, np.ndarray]:
    """Negative pools of the given queries, mined among `frames`.

    queries [Q] global indices (each must be in frames); frames [F] global indices; descriptors
    [F x D] their unit descriptors, same row order. Returns query -> int64 array of up to cfg.pool
    global frame indices (hard ones first); the random fill also comes from `frames`.
    """
    frames = np.asarray(frames, dtype=np.int64)
    row_of = {int(f): k for k, f in enumerate(frames)}
    pools: dict[int, np.ndarray] = {}
    for query in queries:
        q = int(query)
        admissible = np.intersect1d(sampler.admissible(q), frames)
        if len(admissible) == 0:
            continue
        rows = np.array([row_of[int(a)] for a in admissible], dtype=np.int64)
        sims = descriptors[rows] @ descriptors[row_of[q]]  # cosine distance = 1 - sim
        order = rows[np.argsort(-sims, kind="stable")]
        hard = frames[order[: cfg.hard]]
        rest = np.setdiff1d(admissible, hard)
        fill = min(cfg.pool - len(hard), len(rest))
        extra = rng.choice(rest, size=fill, replace=False) if fill > 0 else np.zeros(0, dtype=np.int64)
        pools[q] = np.concatenate([hard, extra]).astype(np.int64)
    return pools


def mining_frames(
    sampler: TripletSampler, queries: np.ndarray, cfg: MiningConfig, rng: np.random.Generator
) -> np.ndarray:
    """The frames a mining round embeds: all training frames, or queries + a random subset of
    cfg.max_frames of them (sorted global indices)."""
    if cfg.max_frames is None or cfg.max_frames >= len(sampler.frames):
        return np.asarray(sampler.frames, dtype=np.int64)
    subset = rng.choice(sampler.frames, size=cfg.max_frames, replace=False)
    return np.union1d(subset, np.asarray(queries, dtype=np.int64))
