"""The FAISS inner-product index over a map's global descriptors, derived from the records.

Two kinds, chosen by the number of live frames (`IndexConfig.hnsw_threshold`):
  flat  IndexIDMap2(IndexFlatIP)            exact; deletes are real (`remove_ids`)
  hnsw  IndexIDMap2(IndexHNSWFlat, IP)      approximate; HNSW cannot remove, so deleted keys stay in the
                                            graph as tombstones, filtered at search time by an
                                            IDSelector, until they exceed `tombstone_rebuild_fraction`
                                            and the graph is rebuilt from the vectors it stores.
IDs inside FAISS are the records' int64 `key`s (never reused within a map); the string frame ids live
in the map view.

A `VectorIndex` is immutable once built: FAISS does not allow `add` concurrent with `search`, so an
update clones the index, changes the clone and returns a new object (copy-on-write); searches running
on the old one are never disturbed and every search sees exactly one version.

Threads: OpenMP's thread count is a per-thread setting, so `search` sets it on the calling thread only
(default 1: one query never fans out over all cores, which under concurrent load only adds contention)
and builds set theirs on the writer's thread.
"""

from __future__ import annotations

from collections.abc import Callable

import faiss
import numpy as np

from index.config import IndexConfig

FLAT = "flat"
HNSW = "hnsw"


def choose_kind(live_count: int, config: IndexConfig, current: str | None = None) -> str:
    """Index kind for a map of `live_count` frames (with hysteresis when an index exists)."""
    if live_count >= config.hnsw_threshold:
        return HNSW
    if current == HNSW and live_count >= config.hnsw_threshold * config.hnsw_hysteresis:
        return HNSW
    return FLAT


def _new_faiss(kind: str, dim: int, config: IndexConfig) -> faiss.Index:
    if kind == FLAT:
        inner = faiss.IndexFlatIP(dim)
    elif kind == HNSW:
        inner = faiss.IndexHNSWFlat(dim, config.hnsw_m, faiss.METRIC_INNER_PRODUCT)
        inner.hnsw.efConstruction = config.hnsw_ef_construction
    else:
        raise ValueError(f"unknown index kind {kind!r}")
    index = faiss.IndexIDMap2(inner)
    # IndexIDMap2 does not own `inner` unless told; without this the inner index is freed with the
    # Python proxy and the wrapper dangles.
    index.own_fields = True
    inner.this.disown()
    return index


def _inner_kind(index: faiss.Index) -> str:
    inner = faiss.downcast_index(index.index)
    if isinstance(inner, faiss.IndexHNSWFlat):
        return HNSW
    if isinstance(inner, faiss.IndexFlatIP):
        return FLAT
    raise ValueError(f"unsupported inner index {type(inner).__name__}")


class VectorIndex:
    """An immutable FAISS index whose live ids are exactly one map version's keys."""

    def __init__(self, index: faiss.Index, live_keys: np.ndarray) -> None:
        """Wrap `index` (an IndexIDMap2); `live_keys` are the keys of the version, a subset of its ids."""
        self._index = index
        self.kind = _inner_kind(index)
        self.dim = int(index.d)
        self.indexed_keys = np.sort(faiss.vector_to_array(index.id_map).astype(np.int64))
        self.live_keys = np.unique(np.asarray(live_keys, dtype=np.int64))
        missing = np.setdiff1d(self.live_keys, self.indexed_keys, assume_unique=True)
        if missing.size:
            raise ValueError(f"{missing.size} live keys are not in the index")
        self.tombstones = np.setdiff1d(self.indexed_keys, self.live_keys, assume_unique=True)
        if self.kind == FLAT and self.tombstones.size:
            raise ValueError("an exact index must not hold deleted keys")
        # Kept on self: SWIG does not keep Python references from SearchParameters to selectors.
        self._batch_sel = None
        self._selector = None
        if self.tombstones.size:
            self._batch_sel = faiss.IDSelectorBatch(self.tombstones)
            self._selector = faiss.IDSelectorNot(self._batch_sel)

    # construction --------------------------------------------------------------------------------
    @classmethod
    def build(
        cls, kind: str, dim: int, keys: np.ndarray, vectors: np.ndarray, config: IndexConfig, threads: int
    ) -> VectorIndex:
        """A fresh index of `kind` over `vectors` [N x dim] float32 with ids `keys` [N] int64."""
        index = _new_faiss(kind, dim, config)
        keys = np.ascontiguousarray(keys, dtype=np.int64)
        if keys.size:
            faiss.omp_set_num_threads(threads)
            index.add_with_ids(np.ascontiguousarray(vectors, dtype=np.float32).reshape(-1, dim), keys)
        return cls(index, keys)

    def vectors_of(self, keys: np.ndarray) -> np.ndarray:
        """The stored vectors [N x dim] of `keys` (all must be indexed)."""
        ids = faiss.vector_to_array(self._index.id_map).astype(np.int64)
        if keys.size == 0:
            return np.zeros((0, self.dim), dtype=np.float32)
        order = np.argsort(ids, kind="stable")
        pos = order[np.searchsorted(ids, keys, sorter=order)]
        if not np.array_equal(ids[pos], keys):
            raise ValueError("keys not in the index")
        inner = self._index.index
        allvec = inner.reconstruct_n(0, inner.ntotal)
        return np.ascontiguousarray(allvec[pos], dtype=np.float32)

    def synced(
        self,
        live_keys: np.ndarray,
        fetch: Callable[[np.ndarray], np.ndarray],
        config: IndexConfig,
        threads: int,
    ) -> tuple[VectorIndex, int]:
        """The index for another version whose keys are `live_keys`, and how many keys changed.

        `fetch(keys)` returns the descriptors [N x dim] of keys this index does not hold (from the
        records). Keys are never reused, so a key held here has the same vector in every version.
        """
        live = np.unique(np.asarray(live_keys, dtype=np.int64))
        to_add = np.setdiff1d(live, self.indexed_keys, assume_unique=True)
        stale = np.setdiff1d(self.indexed_keys, live, assume_unique=True)
        changes = int(to_add.size + np.setdiff1d(self.live_keys, live, assume_unique=True).size)
        kind = choose_kind(live.size, config, self.kind)
        tombstones_after = stale.size if kind == HNSW else 0
        size_after = self.indexed_keys.size + to_add.size
        rebuild = kind != self.kind or (
            tombstones_after > 0 and tombstones_after > config.tombstone_rebuild_fraction * max(size_after, 1)
        )
        if rebuild:
            keep = np.intersect1d(live, self.indexed_keys, assume_unique=True)
            keys = np.concatenate([keep, to_add])
            vectors = np.concatenate([self.vectors_of(keep), self._fetch(fetch, to_add)])
            return VectorIndex.build(kind, self.dim, keys, vectors, config, threads), changes
        if to_add.size == 0 and (kind == HNSW or stale.size == 0):
            if np.array_equal(live, self.live_keys):
                return self, 0
            return VectorIndex(self._index, live), changes  # same graph, other tombstones
        clone = faiss.clone_index(self._index)
        if kind == FLAT and stale.size:
            clone.remove_ids(faiss.IDSelectorBatch(stale))
        if to_add.size:
            faiss.omp_set_num_threads(threads)
            clone.add_with_ids(self._fetch(fetch, to_add), to_add)
        return VectorIndex(clone, live), changes

    def _fetch(self, fetch: Callable[[np.ndarray], np.ndarray], keys: np.ndarray) -> np.ndarray:
        if keys.size == 0:
            return np.zeros((0, self.dim), dtype=np.float32)
        vectors = np.ascontiguousarray(fetch(keys), dtype=np.float32)
        if vectors.shape != (keys.size, self.dim):
            raise ValueError(f"fetched vectors have shape {vectors.shape}, expected {(keys.size, self.dim)}")
        return vectors

    # queries --------------------------------------------------------------------------------------
    def search(
        self, query: np.ndarray, top_n: int, config: IndexConfig, threads: int = 1
    ) -> tuple[np.ndarray, np.ndarray]:
        """The `top_n` best live keys [K] int64 and their inner-product scores [K] float32 (descending)."""
        k = min(int(top_n), int(self.live_keys.size))
        if k <= 0:
            return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.float32)
        q = np.ascontiguousarray(query, dtype=np.float32).reshape(1, self.dim)
        faiss.omp_set_num_threads(threads)
        if self.kind == HNSW:
            params = faiss.SearchParametersHNSW()
            params.efSearch = max(config.hnsw_ef_search, k)
            if self._selector is not None:
                params.sel = self._selector
            scores, ids = self._index.search(q, k, params=params)
        else:
            scores, ids = self._index.search(q, k)
        keep = ids[0] >= 0
        return ids[0][keep].astype(np.int64), scores[0][keep]

    # persistence ----------------------------------------------------------------------------------
    def to_bytes(self) -> bytes:
        """FAISS's own serialization of the index (tombstones are derived, not stored)."""
        return faiss.serialize_index(self._index).tobytes()

    @classmethod
    def from_bytes(cls, data: bytes) -> VectorIndex:
        """Inverse of `to_bytes`, with every indexed key live; `synced` then fits it to a version."""
        index = faiss.deserialize_index(np.frombuffer(data, dtype=np.uint8).copy())
        if not isinstance(index, faiss.IndexIDMap2):
            raise ValueError(f"expected an IndexIDMap2, got {type(index).__name__}")
        return cls(index, faiss.vector_to_array(index.id_map).astype(np.int64))

    @property
    def ntotal(self) -> int:
        """Vectors in the FAISS index, tombstones included."""
        return int(self._index.ntotal)
