"""Bounded history: scheduled and on-demand compaction keep versions, files and fragments bounded, and
nothing a reader holds is lost or answered wrong."""

from __future__ import annotations

import gc
import threading
from pathlib import Path

import numpy as np
import pytest
from index_checks import check_view
from index_synth import TINY, make_record, same_record

from index import MapStore, OpenOptions, VersionNotFound
from index.config import HistoryPolicy
from index.errors import VersionGone
from index.verify import list_files

# Small numbers so that a few dozen commits go through several compactions.
POLICY = HistoryPolicy(keep_versions=3, compact_every=6, grace_s=0.0, slab_min_dead_rows=8)


def _store(root: Path, policy: HistoryPolicy = POLICY) -> MapStore:
    return MapStore(root, options=OpenOptions(history=policy))


def _filled(store: MapStore, frames: int = 20):
    store.create_map("h", TINY)
    m = store.open_map("h")
    m.add_frames([make_record(f"f{i}") for i in range(frames)])
    return m, {f"f{i}": 0 for i in range(frames)}


def _replace(m, state: dict[str, int], i: int) -> None:
    """One one-frame commit re-sending frame i % 20 with new content."""
    fid = f"f{i % 20}"
    state[fid] += 1
    m.add_frames([make_record(fid, generation=state[fid])])


@pytest.mark.slow
def test_scheduled_compaction_bounds_versions_files_and_fragments(tmp_path: Path) -> None:
    store = _store(tmp_path / "store")
    m, state = _filled(store)
    records = store.root / "h" / "records.lance"
    sizes = []
    for i in range(60):
        if i % 3 == 2:
            m.add_frames([make_record(f"new{i}")])  # appends too, not only replacements
            state[f"new{i}"] = 0
        else:
            _replace(m, state, i)
        # droppable versions stay below compact_every, the kept ones at keep_versions
        assert len(m.versions()) <= POLICY.keep_versions + POLICY.compact_every, i
        assert len(m.snapshot().dataset.get_fragments()) <= 2 * POLICY.compact_every, i
        sizes.append(len(list_files(records)))
    assert max(sizes[30:]) <= max(sizes[:30]) + 4, sizes  # files on disk: flat, not growing
    check_view(m.snapshot(), state)
    report = m.verify()  # every recorded file of every kept version, and every row
    assert report.rows == len(state)
    m.close()
    fresh = MapStore(store.root).open_map("h")
    check_view(fresh.snapshot(), state)
    fresh.close()


def test_the_manifest_records_only_the_files_of_kept_versions(tmp_path: Path) -> None:
    store = _store(tmp_path / "store", HistoryPolicy(keep_versions=3, compact_every=0, grace_s=0.0))
    m, state = _filled(store)
    for i in range(16):
        _replace(m, state, i)
    assert len(m.versions()) == 18  # compact_every=0: on demand only
    before = m.verify().files
    report = m.compact_history()
    assert report.versions_dropped > 0 and report.lance_versions_removed > 0 and report.bytes_removed > 0
    assert len(m.versions()) == 3
    on_disk = list_files(store.root / "h" / "records.lance")
    assert m.verify().files == len(on_disk) < before  # recorded == what the kept versions consist of
    check_view(m.snapshot(), state)
    for info in m.versions():
        m.at_version(info.version).search(make_record("f0").descriptor, 1)


@pytest.mark.slow
def test_tagged_versions_are_kept(tmp_path: Path) -> None:
    store = _store(tmp_path / "store")
    m, state = _filled(store)
    tagged = m.add_frames([make_record("gold")], tag="release-1")
    tagged_state = state | {"gold": 0}
    state = dict(tagged_state)
    for i in range(24):
        _replace(m, state, i)
    assert tagged in [v.version for v in m.versions()]
    check_view(m.at_version(tagged), tagged_state)
    m.rollback(tagged)
    check_view(m.snapshot(), tagged_state)


@pytest.mark.slow
def test_a_view_held_in_this_process_keeps_its_version(tmp_path: Path) -> None:
    store = _store(tmp_path / "store")
    m, state = _filled(store)
    held, held_state = m.snapshot(), dict(state)
    for i in range(24):
        _replace(m, state, i)
    check_view(held, held_state)  # every read of the old version still exact
    assert held.version in [v.version for v in m.versions()]
    version = held.version
    del held
    gc.collect()
    m.compact_history()
    with pytest.raises(VersionNotFound):
        m.at_version(version)
    check_view(m.snapshot(), state)


@pytest.mark.slow
def test_a_reader_elsewhere_gets_right_answers_or_version_gone_while_compaction_runs(tmp_path: Path) -> None:
    """Another `Map` of the same store (as another process would: no shared pins) reads a version
    the writer compacts away, concurrently: every answer is the old version's exact content or
    `VersionGone`; after a refresh it reads the new version."""
    store = _store(tmp_path / "store")
    writer, state = _filled(store)
    reader = store.open_map("h")
    view, old_state = reader.snapshot(), dict(state)
    expected = {fid: make_record(fid, generation=g) for fid, g in old_state.items()}
    ids = sorted(expected)
    outcomes = {"right": 0, "gone": 0}
    wrong: list[object] = []
    stop = threading.Event()

    def read() -> None:
        while not stop.is_set():
            try:
                got = view.get_frames(ids)
                centres = view.fetch_centres(ids)
            except VersionGone:
                outcomes["gone"] += 1
                continue
            except BaseException as exc:  # anything else is a failure of the test
                wrong.append(exc)
                return
            for k, (fid, record) in enumerate(zip(ids, got, strict=True)):
                if not same_record(record, expected[fid]) or not np.array_equal(
                    centres.centres[k], expected[fid].centres
                ):
                    wrong.append(fid)
            outcomes["right"] += 1

    thread = threading.Thread(target=read)
    thread.start()
    try:
        for i in range(24):
            _replace(writer, state, i)
    finally:
        stop.set()
        thread.join(60)
    assert not wrong, wrong[:3]
    assert outcomes["right"] > 0
    with pytest.raises(VersionGone):  # grace 0: the old fragments are gone by now
        view.get_frames(ids)
    reader.refresh()
    check_view(reader.snapshot(), state)


def test_files_outlive_the_grace_period_for_readers_elsewhere(tmp_path: Path) -> None:
    store = _store(tmp_path / "store", HistoryPolicy(keep_versions=2, compact_every=6, grace_s=3600.0))
    writer, state = _filled(store)
    view, old_state = store.open_map("h").snapshot(), dict(state)
    for i in range(24):
        _replace(writer, state, i)
    assert len(writer.versions()) <= 2 + 6
    check_view(view, old_state)  # dropped from the history, but its files are still there
    check_view(writer.snapshot(), state)
    writer.verify()


def test_a_crash_between_the_manifest_and_the_file_removal(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import index.map as map_module

    store = _store(tmp_path / "store", HistoryPolicy(keep_versions=3, compact_every=0, grace_s=0.0))
    m, state = _filled(store)
    for i in range(10):
        _replace(m, state, i)
    records = store.root / "h" / "records.lance"

    def die(*_: object) -> None:
        raise KeyboardInterrupt("simulated crash before Lance deletes the dropped versions' files")

    monkeypatch.setattr(map_module, "remove_unkept", die)
    with pytest.raises(KeyboardInterrupt):
        m.compact_history()
    monkeypatch.undo()
    left = len(list_files(records))
    fresh = MapStore(store.root, options=store.options).open_map("h")
    assert len(fresh.versions()) == 3  # the manifest was written: the versions are dropped
    check_view(fresh.snapshot(), state)
    fresh.verify()  # the leftover files are not recorded, and nothing recorded is missing
    report = fresh.compact_history()  # the next compaction removes the leftovers
    assert report.lance_versions_removed > 0
    assert len(list_files(records)) < left
    check_view(fresh.snapshot(), state)
    fresh.verify()


def test_verify_of_a_map_whose_history_another_writer_compacted(tmp_path: Path) -> None:
    store = _store(tmp_path / "store", HistoryPolicy(keep_versions=3, compact_every=0, grace_s=0.0))
    writer, state = _filled(store)
    for i in range(8):
        _replace(writer, state, i)
    reader = store.open_map("h")  # knows every version
    writer.compact_history()
    report = reader.verify()  # checks the history as it now is, not the one it read at open
    assert report.rows == len(state)


def test_the_grace_period_starts_when_a_version_is_superseded(tmp_path: Path) -> None:
    """A version written long ago but the head until a moment ago is what readers elsewhere hold:
    its files stay for the grace period counted from its successor's commit (with grace_s=0 this
    reader's reads fail)."""
    import os
    import time

    store = _store(tmp_path / "store", HistoryPolicy(keep_versions=1, compact_every=0, grace_s=600.0))
    writer, state = _filled(store)
    for i in range(3):  # appends: compaction then merges them in one Lance version
        writer.add_frames([make_record(f"new{i}")])
        state[f"new{i}"] = 0
    hour_ago = time.time() - 3600
    for path in (store.root / "h" / "records.lance" / "_versions").iterdir():
        os.utime(path, (hour_ago, hour_ago))  # the head (and all before it) written an hour ago
    view, old_state = store.open_map("h").snapshot(), dict(state)
    report = writer.compact_history()  # rewrites the head's fragments as a new version, drops the rest
    assert report.fragments_merged > 0 and report.versions_dropped > 0
    assert view.version not in [v.version for v in writer.versions()]
    # superseded a moment ago: its files are still there for readers (every record read in full)
    check_view(view, old_state, full_records=len(old_state))
    check_view(writer.snapshot(), state)
