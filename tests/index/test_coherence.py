"""An opened map and the store changing under it: deleted or re-created elsewhere, closed mid-commit."""

from __future__ import annotations

import fcntl
import os
import threading
import time

import pytest
from index_checks import check_view
from index_synth import TINY, make_record

from index import Map, MapNotFound, MapStore


def test_is_stale_notices_a_delete_and_a_recreate(tiny_map: Map, store: MapStore) -> None:
    assert not tiny_map.is_stale()
    other = store.open_map("tiny")
    other.add_frames([make_record("more")])  # a commit elsewhere is not staleness
    assert not tiny_map.is_stale()
    other.close()
    store.delete_map("tiny")
    assert tiny_map.is_stale()
    store.create_map("tiny", TINY)  # same name, another map (another uuid)
    assert tiny_map.is_stale()
    fresh = store.open_map("tiny")
    assert not fresh.is_stale()
    fresh.close()


def test_reads_of_a_map_deleted_elsewhere_say_not_found(tiny_map: Map, store: MapStore) -> None:
    view = tiny_map.snapshot()
    store.delete_map("tiny")
    with pytest.raises(MapNotFound, match="deleted"):
        view.get_frame("f1")
    store.create_map("tiny", TINY)
    with pytest.raises(MapNotFound, match="re-created"):
        view.fetch_geometry(["f1", "f2"])


def test_close_waits_for_the_commit_in_progress(tiny_map: Map, store: MapStore) -> None:
    """A commit holds the map's write mutex; `close()` must not release the map (its centres slab, its
    verifier) under it, so it waits and the commit completes on an open map."""
    fd = os.open(store.root / "tiny" / "writer.lock", os.O_RDWR)
    fcntl.flock(fd, fcntl.LOCK_EX)  # the commit below waits for this, holding the write mutex
    done: list[object] = []

    def commit() -> None:
        try:
            done.append(tiny_map.add_frames([make_record("late")]))
        except BaseException as exc:  # reported by the assertion below
            done.append(exc)

    writer = threading.Thread(target=commit)
    writer.start()
    closer = threading.Thread(target=tiny_map.close)
    try:
        time.sleep(0.3)  # the writer is now waiting for the lock
        closer.start()
        closer.join(0.5)
        assert closer.is_alive(), "close() returned while a commit was in progress"
    finally:
        os.close(fd)
    writer.join(30)
    closer.join(30)
    assert len(done) == 1 and isinstance(done[0], int), done
    reopened = store.open_map("tiny")
    check_view(reopened.snapshot(), {f"f{i}": 0 for i in range(20)} | {"late": 0})
    assert reopened.open_report.index_source == "cache"  # close wrote the cache, after the commit
    reopened.close()


def test_an_open_racing_a_delete_says_not_found(store: MapStore, monkeypatch: pytest.MonkeyPatch) -> None:
    # The delete lands between the open's manifest read and its dataset open: the map is gone, not
    # corrupt (the service would otherwise answer 503 "corrupt" to a read racing a DELETE).
    import index.map as map_module

    store.create_map("racy", TINY)
    read_manifest = map_module.load_manifest

    def manifest_then_delete(map_dir, name):
        manifest = read_manifest(map_dir, name)
        monkeypatch.setattr(map_module, "load_manifest", read_manifest)
        store.delete_map(name)
        return manifest

    monkeypatch.setattr(map_module, "load_manifest", manifest_then_delete)
    with pytest.raises(MapNotFound):
        store.open_map("racy")
    assert not (store.root / "racy").exists()


def test_all_poses_of_a_map_deleted_elsewhere_says_not_found(tiny_map: Map, store: MapStore) -> None:
    view = tiny_map.snapshot()
    assert len(view.all_poses().frame_ids) == 20
    store.delete_map("tiny")
    with pytest.raises(MapNotFound, match="deleted"):
        view.all_poses()
