"""Map lifecycle: create, list, describe, add (idempotent), delete, versions, time travel, rollback,
export/import, delete map; errors for what does not exist."""

from __future__ import annotations

import fcntl
import os
from pathlib import Path

import numpy as np
import pytest
from index_checks import check_view
from index_synth import TINY, make_record, same_record

from index import (
    CorruptExportError,
    FrameNotFound,
    Map,
    MapBusy,
    MapConfig,
    MapExists,
    MapNotFound,
    MapStore,
    OpenOptions,
    VersionNotFound,
)


def test_create_list_describe_delete(store: MapStore) -> None:
    info = store.create_map("a", TINY)
    assert (info.name, info.version, info.frame_count, info.model_fingerprint) == (
        "a",
        1,
        0,
        TINY.model_fingerprint,
    )
    assert info.config == TINY and info.size_bytes > 0
    empty_size = info.size_bytes
    store.create_map("b", TINY)
    with pytest.raises(MapExists):
        store.create_map("a", TINY)
    assert store.list_maps() == ["a", "b"]
    with store.open_map("a") as m:
        m.add_frames([make_record(f"x{i}") for i in range(5)])
    info = store.describe("a")
    assert (info.version, info.frame_count, info.num_versions) == (2, 5, 2)
    # 5 frames hold >= 5 x (centres + descriptors) bytes on disk
    assert info.size_bytes >= empty_size + 5 * (
        TINY.num_centres * TINY.centre_dim * 2 + TINY.descriptor_dim * 4
    )
    store.delete_map("a")
    assert store.list_maps() == ["b"]
    for call in (lambda: store.describe("a"), lambda: store.open_map("a"), lambda: store.delete_map("a")):
        with pytest.raises(MapNotFound):
            call()
    store.create_map("a", TINY)  # the name is free again
    assert store.describe("a").frame_count == 0


def test_config_dims_are_per_map(store: MapStore) -> None:
    big = MapConfig(model_fingerprint="fp", descriptor_dim=32, num_centres=4, centre_dim=8, max_points=10)
    store.create_map("big", big)
    with store.open_map("big") as m:
        m.add_frames([make_record("r", big)])
        assert m.fetch_centres(["r"]).centres.shape == (1, 4, 8)
        assert m.config == big
    assert store.describe("big").config == big


def test_add_is_idempotent_and_replaces_by_id(tiny_map: Map) -> None:
    key = tiny_map.snapshot().key_of("f3")
    v = tiny_map.add_frames([make_record("f3", generation=7), make_record("new")])
    assert tiny_map.version == v and tiny_map.frame_count == 21
    assert same_record(tiny_map.get_frame("f3"), make_record("f3", generation=7))
    assert tiny_map.snapshot().key_of("f3") != key  # a replaced record gets a new FAISS id
    # re-sending the identical batch again changes nothing but the version
    v2 = tiny_map.add_frames([make_record("f3", generation=7), make_record("new")])
    assert v2 == v + 1 and tiny_map.frame_count == 21
    expected = {f"f{i}": 0 for i in range(20)} | {"f3": 7, "new": 0}
    check_view(tiny_map.snapshot(), expected)


def test_delete_frames(tiny_map: Map) -> None:
    v = tiny_map.delete_frames(["f1", "f2"])
    assert "f1" not in tiny_map and tiny_map.frame_count == 18
    with pytest.raises(FrameNotFound) as err:
        tiny_map.delete_frames(["f1", "f5"])
    assert err.value.frame_ids == ["f1"] and "f5" in tiny_map  # nothing deleted
    assert tiny_map.delete_frames(["f1"], missing_ok=True) == v  # nothing to do, no new version
    for call in (lambda: tiny_map.get_frame("f1"), lambda: tiny_map.fetch_centres(["f0", "f1"])):
        with pytest.raises(FrameNotFound):
            call()
    check_view(tiny_map.snapshot(), {f"f{i}": 0 for i in range(20) if i not in (1, 2)})


def test_versions_time_travel_and_rollback(tiny_map: Map) -> None:
    v2 = tiny_map.version
    v3 = tiny_map.add_frames([make_record("g0"), make_record("g1")], tag="batch-g")
    v4 = tiny_map.delete_frames(["f0", "g0"], tag="cleanup")
    infos = tiny_map.versions()
    assert [(i.version, i.op, i.frame_count, i.tag) for i in infos] == [
        (1, "create", 0, None),
        (v2, "add", 20, None),
        (v3, "add", 22, "batch-g"),
        (v4, "delete", 20, "cleanup"),
    ]
    state2 = {f"f{i}": 0 for i in range(20)}
    state3 = state2 | {"g0": 0, "g1": 0}
    check_view(tiny_map.at_version(v2), state2)
    check_view(tiny_map.at_version(v3), state3)
    with pytest.raises(VersionNotFound):
        tiny_map.at_version(99)
    v5 = tiny_map.rollback(v3)
    assert tiny_map.version == v5 and tiny_map.versions()[-1].source_version == v3
    check_view(tiny_map.snapshot(), state3)
    check_view(tiny_map.at_version(v4), {k: 0 for k in state3 if k not in ("f0", "g0")})  # nothing lost
    # writing after a rollback continues from the restored content
    tiny_map.add_frames([make_record("h")])
    check_view(tiny_map.snapshot(), state3 | {"h": 0})


def test_export_import_roundtrip(tiny_map: Map, store: MapStore, tmp_path: Path) -> None:
    tiny_map.delete_frames(["f4"])
    path = tiny_map.export(tmp_path / "tiny.plmap")
    info = store.import_map(path, "copy")
    assert info.frame_count == 19 and info.version == 1
    with store.open_map("copy") as copy:
        assert copy.versions()[0].op == "import"
        check_view(copy.snapshot(), {f"f{i}": 0 for i in range(20) if i != 4}, full_records=19)
        copy.add_frames([make_record("more")])  # keys continue after the imported ones
        assert copy.frame_count == 20
    with pytest.raises(MapExists):
        store.import_map(path, "copy")
    old = tiny_map.at_version(2).export(tmp_path / "v2.plmap")  # any version can be exported
    with store.open_map(store.import_map(old, "v2copy").name) as v2copy:
        check_view(v2copy.snapshot(), {f"f{i}": 0 for i in range(20)})
    truncated = tmp_path / "cut.plmap"
    truncated.write_bytes(path.read_bytes()[:-100])
    with pytest.raises(CorruptExportError):
        store.import_map(truncated, "cut")
    assert "cut" not in store.list_maps()
    assert not any((store.root / ".staging").iterdir())


def test_two_map_objects_see_each_others_commits(store: MapStore) -> None:
    store.create_map("shared", TINY)
    a, b = store.open_map("shared"), store.open_map("shared")
    a.add_frames([make_record("from-a")])
    assert "from-a" not in b  # b reads its own view until it refreshes
    b.add_frames([make_record("from-b")])  # a writer always catches up before committing
    assert {"from-a", "from-b"} <= set(b.frame_ids())
    assert a.refresh() == b.version
    check_view(a.snapshot(), {"from-a": 0, "from-b": 0})
    a.close()
    b.close()


def test_writer_lock_times_out_with_map_busy(tiny_map: Map, store: MapStore) -> None:
    fd = os.open(store.root / "tiny" / "writer.lock", os.O_RDWR)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        m = store.open_map("tiny", OpenOptions(lock_timeout_s=0.2))
        with pytest.raises(MapBusy):
            m.add_frames([make_record("blocked")])
        assert m.search(make_record("f1").descriptor, 1)[0].frame_id == "f1"  # readers never wait
    finally:
        os.close(fd)
    m.add_frames([make_record("unblocked")])


def test_deleted_or_recreated_map_refuses_stale_writers(tiny_map: Map, store: MapStore) -> None:
    store.delete_map("tiny")
    with pytest.raises(MapNotFound):
        tiny_map.add_frames([make_record("late")])
    store.create_map("tiny", TINY)
    with pytest.raises(MapNotFound, match="re-created"):
        tiny_map.refresh()
    assert store.describe("tiny").frame_count == 0


def test_crash_before_our_manifest_leaves_the_last_acknowledged_version(
    tiny_map: Map, store: MapStore, monkeypatch: pytest.MonkeyPatch
) -> None:
    """In-process version of the kill test: Lance commits, our manifest write never happens."""
    import index.map as map_module

    version = tiny_map.version

    def die(*_: object) -> None:
        raise KeyboardInterrupt("simulated crash before the acknowledgement")

    monkeypatch.setattr(map_module, "save_manifest", die)
    with pytest.raises(KeyboardInterrupt):
        tiny_map.add_frames([make_record("lost")])
    monkeypatch.undo()
    fresh = store.open_map("tiny")
    assert fresh.version == version and "lost" not in fresh
    assert fresh.snapshot().dataset.latest_version == version + 1  # Lance did commit it
    v = fresh.add_frames([make_record("kept")])  # the next writer rolls the orphan back first
    assert v == version + 3 and "lost" not in fresh
    check_view(fresh.snapshot(), {f"f{i}": 0 for i in range(20)} | {"kept": 0})
    assert [i.version for i in fresh.versions()] == [1, version, v]
    fresh.verify()


def test_closed_map_refuses_calls(tiny_map: Map) -> None:
    from index import MapClosed

    tiny_map.close()
    with pytest.raises(MapClosed):
        tiny_map.search(np.ones(16, np.float32) / 4, 3)


def test_compact_merges_fragments_and_keeps_everything(tiny_map: Map, store: MapStore) -> None:
    for b in range(4):
        tiny_map.add_frames([make_record(f"c{b}-{j}") for j in range(3)])
    gone = [tiny_map.snapshot().key_of(f) for f in ("f0", "c1-1")]
    tiny_map.delete_frames(["f0", "c1-1"])
    before = tiny_map.version
    state = {f"f{i}": 0 for i in range(1, 20)} | {
        f"c{b}-{j}": 0 for b in range(4) for j in range(3) if (b, j) != (1, 1)
    }
    assert len(tiny_map.snapshot().dataset.get_fragments()) == 5
    v = tiny_map.compact(tag="nightly")
    assert v > before and tiny_map.versions()[-1].op == "compact"  # Lance may commit it in steps
    assert len(tiny_map.snapshot().dataset.get_fragments()) == 1
    check_view(tiny_map.snapshot(), state, full_records=30)
    # The centres slab was rebuilt with the live rows only: the deleted frames' rows are holes.
    row_bytes = TINY.num_centres * TINY.centre_dim * 2 + TINY.num_centres * 3 * 4
    slab = (store.root / "tiny" / "index" / "centres.slab").read_bytes()
    for key in gone:
        assert not any(slab[key * row_bytes : (key + 1) * row_bytes])
    live = tiny_map.snapshot().key_of("f1")
    assert any(slab[live * row_bytes : (live + 1) * row_bytes])
    assert tiny_map.compact() == v  # nothing left to merge
    check_view(tiny_map.at_version(before), state)
    with store.open_map("tiny") as fresh:
        check_view(fresh.snapshot(), state)
        fresh.verify()


def test_empty_map_exports_and_imports(store: MapStore, tmp_path: Path) -> None:
    store.create_map("void", TINY)
    with store.open_map("void") as m:
        path = m.export(tmp_path / "void.plmap")
    assert store.import_map(path, "void2").frame_count == 0
    with store.open_map("void2") as m:
        m.add_frames([make_record("first")])
        check_view(m.snapshot(), {"first": 0})


def test_writers_incremental_id_mapping_equals_a_fresh_scan(tiny_map: Map, store: MapStore) -> None:
    tiny_map.add_frames([make_record(f"n{i}") for i in range(5)])
    tiny_map.delete_frames(["f3", "n1", "f19"])
    tiny_map.add_frames([make_record("f5", generation=2), make_record("n9")])  # merge-insert: rescanned
    tiny_map.delete_frames(["n0"])
    tiny_map.add_frames([make_record("z")])
    mine = tiny_map.snapshot().rows
    with store.open_map("tiny") as fresh:
        scanned = fresh.snapshot().rows
        assert np.array_equal(mine.keys, scanned.keys) and mine.frame_ids == scanned.frame_ids
        assert np.array_equal(mine.centres_digests, scanned.centres_digests)
