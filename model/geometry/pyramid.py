"""The sampling pyramid fed to the network: nested FPS levels and their kNN tables (spec section 2)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from model.geometry.errors import GeometryError
from model.geometry.knn import knn_table
from model.geometry.sampling import farthest_point_sampling


@dataclass(frozen=True)
class PyramidConfig:
    """Level sizes below the input level and the neighbourhood size of each step (authors' DownSamplerConfig).

    sizes: points of levels 1..5 (level 0 is the input cloud).
    knn: K_s, the neighbours of each level-(s+1) point among level s (edges) and among level s+1
        (self_edges); the authors use the same K for both.
    """

    sizes: tuple[int, ...] = (800, 300, 100, 40, 20)
    knn: tuple[int, ...] = (98, 50, 20, 10, 10)

    def __post_init__(self) -> None:
        if len(self.sizes) != len(self.knn) or not self.sizes:
            raise GeometryError(
                f"sizes {self.sizes} and knn {self.knn} must be non-empty and of equal length"
            )
        if any(b >= a for a, b in zip(self.sizes, self.sizes[1:], strict=False)):
            raise GeometryError(f"level sizes must strictly decrease, got {self.sizes}")
        for s, (size, k) in enumerate(zip(self.sizes, self.knn, strict=True)):
            # self_edges[s] needs K_s other points within level s+1.
            if not 0 < k < size:
                raise GeometryError(f"knn[{s}]={k} needs 0 < k < {size} (the size of level {s + 1})")


@dataclass(frozen=True, eq=False)
class Pyramid:
    """Nested FPS levels 0..L of a cloud and the kNN tables between them (L = len(config.sizes)).

    levels[s]: [n_{s+1}] int64, the points of level s+1 as indices into level s (s = 0..L-1).
    absolute[s]: [n_s] int64, the points of level s as indices into level 0 (s = 0..L; absolute[0] = arange).
    edges[s]: [n_{s+1} x K_s] int64, each level-(s+1) point's K_s nearest level-s points (self excluded).
    self_edges[s]: [n_{s+1} x K_s] int64, its K_s nearest level-(s+1) points (self excluded).
    """

    levels: tuple[np.ndarray, ...]
    absolute: tuple[np.ndarray, ...]
    edges: tuple[np.ndarray, ...]
    self_edges: tuple[np.ndarray, ...]

    @property
    def num_levels(self) -> int:
        """Number of levels including level 0."""
        return len(self.absolute)

    def sizes(self) -> tuple[int, ...]:
        """(n_0, n_1, ..., n_L)."""
        return tuple(int(a.shape[0]) for a in self.absolute)


def build_pyramid(xyz: np.ndarray, cfg: PyramidConfig | None = None) -> Pyramid:
    """Build the pyramid of xyz [n_0 x 3] (n_0 = 3000 for the network): FPS level by level, then kNN.

    Level s+1 is sampled from level s (nested subsets, as the authors' SampleKNN does), so each level is
    spread evenly over the previous one. All arrays are read-only.
    """
    cfg = PyramidConfig() if cfg is None else cfg
    if xyz.ndim != 2 or xyz.shape[1] != 3 or not np.isfinite(xyz).all():
        raise GeometryError(f"xyz must be a finite [N x 3] array, got shape {xyz.shape}")
    if xyz.shape[0] <= cfg.sizes[0] or xyz.shape[0] <= cfg.knn[0]:
        raise GeometryError(
            f"the pyramid needs more than {max(cfg.sizes[0], cfg.knn[0])} points, got {xyz.shape[0]}"
        )
    level_xyz = np.ascontiguousarray(xyz, dtype=np.float64)
    level_abs = np.arange(xyz.shape[0], dtype=np.int64)
    levels, absolute, edges, self_edges = [], [level_abs], [], []
    for size, k in zip(cfg.sizes, cfg.knn, strict=True):
        idx = farthest_point_sampling(level_xyz, size)
        next_xyz = level_xyz[idx]
        edges.append(knn_table(next_xyz, level_xyz, k, query_indices=idx))
        self_edges.append(knn_table(next_xyz, next_xyz, k, query_indices=np.arange(size)))
        levels.append(idx)
        level_abs = level_abs[idx]
        absolute.append(level_abs)
        level_xyz = next_xyz
    for a in (*levels, *absolute, *edges, *self_edges):
        a.flags.writeable = False
    return Pyramid(
        levels=tuple(levels), absolute=tuple(absolute), edges=tuple(edges), self_edges=tuple(self_edges)
    )
