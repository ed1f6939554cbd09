"""Search, fetch, the exact/HNSW index and its cache."""

from __future__ import annotations

import dataclasses
import shutil
import threading
from pathlib import Path

import faiss
import numpy as np
import pytest
from index_checks import check_view
from index_synth import TINY, make_record

from index import FrameNotFound, IndexConfig, InvalidRecord, Map, MapStore, OpenOptions
from index.index_cache import list_caches


def _descriptors(m: Map) -> tuple[list[str], np.ndarray]:
    ids = m.frame_ids()
    return ids, np.stack([r.descriptor for r in m.get_frames(ids)])


def test_exact_search_matches_brute_force(tiny_map: Map) -> None:
    ids, desc = _descriptors(tiny_map)
    rng = np.random.default_rng(0)
    for _ in range(20):
        q = rng.standard_normal(16).astype(np.float32)
        q /= np.linalg.norm(q)
        hits = tiny_map.search(q, 5)
        scores = desc @ q
        best = np.argsort(-scores)[:5]
        assert [h.frame_id for h in hits] == [ids[i] for i in best]
        np.testing.assert_allclose([h.score for h in hits], scores[best], rtol=1e-5)
    assert len(tiny_map.search(q, 100)) == 20  # top_n larger than the map
    assert tiny_map.search(q, 3)[0].score >= tiny_map.search(q, 3)[-1].score


def test_search_rejects_bad_queries(tiny_map: Map) -> None:
    with pytest.raises(InvalidRecord):
        tiny_map.search(np.ones(8, np.float32), 5)
    with pytest.raises(InvalidRecord):
        tiny_map.search(np.full(16, np.nan, np.float32), 5)
    with pytest.raises(ValueError):
        tiny_map.search(np.ones(16, np.float32) / 4, 0)


def test_empty_map_searches_to_nothing(store: MapStore) -> None:
    store.create_map("empty", TINY)
    with store.open_map("empty") as m:
        assert m.search(np.ones(16, np.float32) / 4, 20) == []
        assert m.frame_count == 0


def test_fetch_centres_in_requested_order_with_duplicates(tiny_map: Map) -> None:
    ids = ["f7", "f2", "f7", "f19"]
    centres = tiny_map.fetch_centres(ids)
    assert centres.centres.shape == (4, 8, 16) and centres.centres.dtype == np.float16
    assert centres.centre_xyz.shape == (4, 8, 3) and centres.centre_xyz.dtype == np.float32
    for k, fid in enumerate(ids):
        assert np.array_equal(centres.centres[k], make_record(fid).centres)
        assert np.array_equal(centres.centre_xyz[k], make_record(fid).centre_xyz)
    assert centres.frame_ids == tuple(ids)
    with pytest.raises(TypeError):
        tiny_map.fetch_centres("f7")


def test_fetch_centres_from_the_records_equals_the_slab(tiny_map: Map, store: MapStore) -> None:
    ids = ["f7", "f2", "f7", "f19"]
    with store.open_map("tiny", OpenOptions(centres_slab=False)) as direct:
        a, b = direct.fetch_centres(ids), tiny_map.fetch_centres(ids)
        assert np.array_equal(a.centres, b.centres) and np.array_equal(a.centre_xyz, b.centre_xyz)
    with pytest.raises(FrameNotFound):
        tiny_map.fetch_centres(["f1", "nope"])


def test_fetch_geometry_returns_poses_intrinsics_and_points_in_order(tiny_map: Map) -> None:
    tiny_map.add_frames([make_record("bare", n_points=0)])
    ids = ["f3", "bare", "f0", "f3"]
    geo = tiny_map.fetch_geometry(ids)
    assert geo.frame_ids == tuple(ids) and geo.poses.shape == (4, 4, 4) and geo.poses.dtype == np.float64
    for k, fid in enumerate(ids):
        want = make_record(fid, n_points=0 if fid == "bare" else None)
        assert np.array_equal(geo.poses[k], want.pose)
        assert geo.intrinsics[k] == want.intrinsics
        assert geo.points[k].dtype == np.float16 and np.array_equal(geo.points[k], want.points)
        assert geo.timestamps[k] == want.timestamp
    with pytest.raises(FrameNotFound):
        tiny_map.fetch_geometry(["nope"])


def test_hnsw_above_threshold_with_tombstones_and_rebuild(store: MapStore) -> None:
    config = dataclasses.replace(TINY, index=IndexConfig(hnsw_threshold=60, tombstone_rebuild_fraction=0.2))
    store.create_map("h", config)
    m = store.open_map("h")
    m.add_frames([make_record(f"a{i}") for i in range(50)])
    assert m.index_kind == "flat"
    m.add_frames([make_record(f"b{i}") for i in range(30)])
    assert m.index_kind == "hnsw"
    state = {f"a{i}": 0 for i in range(50)} | {f"b{i}": 0 for i in range(30)}
    check_view(m.snapshot(), state)
    # a few deletes: tombstones, never returned
    m.delete_frames([f"a{i}" for i in range(5)])
    view = m.snapshot()
    assert view.index.tombstones.size == 5 and view.index.ntotal == 80
    for i in range(5):
        assert all(h.frame_id != f"a{i}" for h in view.search(make_record(f"a{i}").descriptor, 75))
    state = {k: v for k, v in state.items() if k not in {f"a{i}" for i in range(5)}}
    check_view(view, state)
    # more deletes than the rebuild fraction: a fresh graph without tombstones
    m.delete_frames([f"a{i}" for i in range(5, 20)])
    view = m.snapshot()
    assert view.index.kind == "hnsw" and view.index.tombstones.size == 0 and view.index.ntotal == 60
    # shrinking below threshold * hysteresis goes back to exact search
    m.delete_frames([f"a{i}" for i in range(20, 40)])
    assert m.index_kind == "flat"
    # re-opening with an override forces HNSW without re-ingesting
    m.close()
    forced = store.open_map("h", OpenOptions(index=IndexConfig(hnsw_threshold=0)))
    assert forced.index_kind == "hnsw"
    check_view(forced.snapshot(), {f"a{i}": 0 for i in range(40, 50)} | {f"b{i}": 0 for i in range(30)})


def test_index_cache_lifecycle(tiny_map: Map, store: MapStore, tmp_path: Path) -> None:
    state = {f"f{i}": 0 for i in range(20)}
    tiny_map.close()  # writes the cache of the head
    caches = list_caches(store.root / "tiny" / "index")
    assert [c[0] for c in caches] == [2]
    m = store.open_map("tiny")
    assert m.open_report.index_source == "cache"
    # commits by another writer: the next opener catches the older cache up
    other = store.open_map("tiny", OpenOptions(write_index_cache=False))
    other.add_frames([make_record("n1")])
    other.delete_frames(["f0"])
    state = {k: v for k, v in state.items() if k != "f0"} | {"n1": 0}
    caught = store.open_map("tiny", OpenOptions(write_index_cache=False))
    assert caught.open_report.index_source == "cache+catch-up" and caught.open_report.index_changes == 2
    check_view(caught.snapshot(), state)
    # a missing cache is rebuilt from the records
    shutil.rmtree(store.root / "tiny" / "index")
    rebuilt = store.open_map("tiny")
    assert rebuilt.open_report.index_source == "rebuilt"
    check_view(rebuilt.snapshot(), state)
    rebuilt.close()
    assert [c[0] for c in list_caches(store.root / "tiny" / "index")] == [store.describe("tiny").version]
    # a cache of another map with the same name (deleted and re-created) is never used
    saved = tmp_path / "saved-cache"
    shutil.copytree(store.root / "tiny" / "index", saved)
    store.delete_map("tiny")
    store.create_map("tiny", TINY)
    shutil.rmtree(store.root / "tiny" / "index")
    shutil.copytree(saved, store.root / "tiny" / "index")
    fresh = store.open_map("tiny")
    assert fresh.open_report.index_source == "rebuilt"
    assert any("another map" in p for p in fresh.open_report.cache_problems)
    assert fresh.frame_count == 0


def test_persist_policy_writes_cache_after_enough_changes(store: MapStore) -> None:
    store.create_map("p", TINY)
    m = store.open_map("p", OpenOptions(index_cache_min_changes=10, index_cache_fraction=0.0))
    cache_dir = store.root / "p" / "index"
    m.add_frames([make_record(f"x{i}") for i in range(4)])
    assert list_caches(cache_dir) == []
    v = m.add_frames([make_record(f"y{i}") for i in range(6)])
    assert [c[0] for c in list_caches(cache_dir)] == [v]
    m.close()


def test_search_uses_one_openmp_thread_on_its_own_thread_only(tiny_map: Map) -> None:
    faiss.omp_set_num_threads(2)
    seen: list[int] = []

    def query() -> None:
        tiny_map.search(make_record("f1").descriptor, 3)
        seen.append(faiss.omp_get_max_threads())

    t = threading.Thread(target=query)
    t.start()
    t.join()
    assert seen == [1]  # the searching thread runs FAISS single-threaded
    assert faiss.omp_get_max_threads() == 2  # other threads keep their setting
