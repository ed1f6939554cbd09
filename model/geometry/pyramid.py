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


@dataclass(frozen=True)
class TableWidths:
    """How many columns of each kNN table are built: the nearest W_s of the K_s neighbours, a prefix.

    A model that reads only a prefix of a table (EncoderConfig.reducer_neighbours) is served tables of
    that width: the kNN search, the largest part of preprocessing, costs about its output size, and the
    rows are sorted by distance, so the prefix is what the model reads from the full table.
    edges[s], self_edges[s]: W_s of edges[s] and of self_edges[s], each 0 < W_s <= K_s.
    """

    edges: tuple[int, ...]
    self_edges: tuple[int, ...]

    @classmethod
    def full(cls, cfg: PyramidConfig) -> TableWidths:
        """Every table at its full K_s (what training builds)."""
        return cls(edges=tuple(cfg.knn), self_edges=tuple(cfg.knn))

    def check(self, cfg: PyramidConfig) -> None:
        """Raise GeometryError unless there is one width per table, each within 1..K_s."""
        for name, widths in (("edges", self.edges), ("self_edges", self.self_edges)):
            if len(widths) != len(cfg.knn) or any(
                not 0 < w <= k for w, k in zip(widths, cfg.knn, strict=True)
            ):
                raise GeometryError(
                    f"{name} widths {widths} need one width in 1..K_s per level of knn {cfg.knn}"
                )


@dataclass(frozen=True, eq=False)
class Pyramid:
    """Nested FPS levels 0..L of a cloud and the kNN tables between them (L = len(config.sizes)).

    levels[s]: [n_{s+1}] int64, the points of level s+1 as indices into level s (s = 0..L-1).
    absolute[s]: [n_s] int64, the points of level s as indices into level 0 (s = 0..L; absolute[0] = arange).
    edges[s]: [n_{s+1} x W_s] int64, each level-(s+1) point's W_s nearest level-s points (self excluded).
    self_edges[s]: [n_{s+1} x W'_s] int64, its W'_s nearest level-(s+1) points (self excluded).
    The widths are K_s (PyramidConfig.knn) unless build_pyramid was given narrower TableWidths.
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

    def narrowed(self, widths: TableWidths) -> Pyramid:
        """This pyramid with every table wider than `widths` cut to its first W_s columns (its W_s nearest
        neighbours; the same as build_pyramid with those widths). Narrower tables are left as they are."""

        def cut(tables: tuple[np.ndarray, ...], keep: tuple[int, ...]) -> tuple[np.ndarray, ...]:
            out = []
            for table, w in zip(tables, keep, strict=True):
                if table.shape[1] > w:
                    table = np.ascontiguousarray(table[:, :w])
                    table.flags.writeable = False
                out.append(table)
            return tuple(out)

        edges, self_edges = cut(self.edges, widths.edges), cut(self.self_edges, widths.self_edges)
        if all(a is b for a, b in zip((*edges, *self_edges), (*self.edges, *self.self_edges), strict=True)):
            return self
        return Pyramid(levels=self.levels, absolute=self.absolute, edges=edges, self_edges=self_edges)


def build_pyramid(
    xyz: np.ndarray, cfg: PyramidConfig | None = None, widths: TableWidths | None = None
) -> Pyramid:
    """Build the pyramid of xyz [n_0 x 3] (n_0 = 3000 for the network): FPS level by level, then kNN.

    Level s+1 is sampled from level s (nested subsets, as the authors' SampleKNN does), so each level is
    spread evenly over the previous one. widths (default: all K_s) narrows the tables to the nearest W_s
    neighbours, exactly the first W_s columns of the full tables (knn_table's rows are in a fixed order); the levels do
    not depend on it. All arrays are read-only.
    """
    cfg = PyramidConfig() if cfg is None else cfg
    widths = TableWidths.full(cfg) if widths is None else widths
    widths.check(cfg)
    if xyz.ndim != 2 or xyz.shape[1] != 3 or not np.isfinite(xyz).all():
        raise GeometryError(f"xyz must be a finite [N x 3] array, got shape {xyz.shape}")
    if xyz.shape[0] <= cfg.sizes[0] or xyz.shape[0] <= cfg.knn[0]:
        raise GeometryError(
            f"the pyramid needs more than {max(cfg.sizes[0], cfg.knn[0])} points, got {xyz.shape[0]}"
        )
    level_xyz = np.ascontiguousarray(xyz, dtype=np.float64)
    level_abs = np.arange(xyz.shape[0], dtype=np.int64)
    levels, absolute, edges, self_edges = [], [level_abs], [], []
    for size, k_edges, k_self in zip(cfg.sizes, widths.edges, widths.self_edges, strict=True):
        idx = farthest_point_sampling(level_xyz, size)
        next_xyz = level_xyz[idx]
        edges.append(knn_table(next_xyz, level_xyz, k_edges, query_indices=idx))
        self_edges.append(knn_table(next_xyz, next_xyz, k_self, query_indices=np.arange(size)))
        levels.append(idx)
        level_abs = level_abs[idx]
        absolute.append(level_abs)
        level_xyz = next_xyz
    for a in (*levels, *absolute, *edges, *self_edges):
        a.flags.writeable = False
    return Pyramid(
        levels=tuple(levels), absolute=tuple(absolute), edges=tuple(edges), self_edges=tuple(self_edges)
    )
