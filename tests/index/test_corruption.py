"""Flipped bytes in every kind of file a map consists of are detected, every time.

For each kind, many random byte positions (plus the first and last bytes, where headers and footers
live) are flipped one at a time in a copy-free way (flip, check, flip back):
  * Lance data files, deletion files and the head's Lance manifest: opening the map raises
    `CorruptMapError` (full verification hashes them before Lance parses anything);
  * an older version's Lance manifest: `at_version` of that version raises;
  * our manifest: opening and describing raise;
  * Lance transaction files: the deep `verify()` raises;
  * the FAISS index cache: it is reported and ignored, the index rebuilt (the map still serves);
  * an export file: the import raises `CorruptExportError` and creates nothing.
In lazy mode a flipped byte inside one frame's centres is caught by that row's digest on fetch.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from index_checks import check_view
from index_synth import TINY, make_record

from index import CorruptExportError, CorruptMapError, MapStore, OpenOptions

POSITIONS_PER_KIND = 64
NO_CACHE_WRITE = OpenOptions(write_index_cache=False, hash_threads=1)


@pytest.fixture(scope="module")
def corpus(tmp_path_factory: pytest.TempPathFactory) -> dict:
    """A map with appends, a replace, deletes, an index cache and an export; and its expected state."""
    root = tmp_path_factory.mktemp("corrupt") / "store"
    store = MapStore(root)
    store.create_map("m", TINY)
    with store.open_map("m") as m:
        m.add_frames([make_record(f"a{i}") for i in range(30)])
        m.add_frames([make_record(f"b{i}") for i in range(10)])
        m.add_frames([make_record(f"a{i}", generation=1) for i in range(5)])  # merge-insert: deletions
        m.delete_frames(["b0", "b1", "a20", "a21"])
        head, old = m.version, m.versions()[1].version
        export = m.export(root.parent / "m.plmap")
    state = {f"a{i}": (1 if i < 5 else 0) for i in range(30) if i not in (20, 21)}
    state |= {f"b{i}": 0 for i in range(2, 10)}
    records = root / "m" / "records.lance"
    with store.open_map("m") as m:
        dataset = m.snapshot().dataset
        data = [records / "data" / f.path for fr in dataset.get_fragments() for f in fr.metadata.files]
        deletions = [
            records / fr.metadata.deletion_file.path(fr.fragment_id)
            for fr in dataset.get_fragments()
            if fr.metadata.deletion_file is not None
        ]
    manifests = {v: records / "_versions" / f"{2**64 - 1 - v}.manifest" for v in (head, old)}
    assert all(p.exists() for p in [*data, *deletions, *manifests.values()])
    return {
        "root": root,
        "head": head,
        "old": old,
        "state": state,
        "data": data,
        "deletions": deletions,
        "manifests": manifests,
        "export": export,
        "ours": root / "m" / "placerec.manifest",
        "txns": sorted((records / "_transactions").iterdir()),
        "cache": sorted((root / "m" / "index").glob("*.faiss")),
    }


def _positions(size: int, rng: np.random.Generator) -> list[int]:
    edges = [0, 1, size - 1, size - 2, size // 2]
    return [p for p in edges if 0 <= p < size] + [
        int(p) for p in rng.integers(0, size, POSITIONS_PER_KIND - 5)
    ]


def _flip_each(files: list[Path], check: Callable[[], None], seed: int) -> int:
    """Flip bytes at `POSITIONS_PER_KIND` positions spread over `files`; `check` must detect each."""
    rng = np.random.default_rng(seed)
    detected = 0
    for trial, pos in enumerate(_positions(10**9, rng)):
        path = files[trial % len(files)]
        data = path.read_bytes()
        pos = pos % len(data)
        flipped = bytearray(data)
        flipped[pos] ^= int(rng.integers(1, 256))
        path.write_bytes(bytes(flipped))
        try:
            check()
            detected += 1
        finally:
            path.write_bytes(data)
    return detected


def _open_fails(corpus: dict) -> None:
    with pytest.raises(CorruptMapError):
        MapStore(corpus["root"]).open_map("m", NO_CACHE_WRITE)


@pytest.mark.parametrize("kind", ["data", "deletions"])
def test_flipped_byte_in_lance_files_refuses_to_open(corpus: dict, kind: str) -> None:
    assert corpus[kind], kind
    seed = {"data": 1, "deletions": 2}[kind]
    assert _flip_each(corpus[kind], lambda: _open_fails(corpus), seed=seed) == POSITIONS_PER_KIND
    check_view(MapStore(corpus["root"]).open_map("m", NO_CACHE_WRITE).snapshot(), corpus["state"])


def test_flipped_byte_in_lance_manifests(corpus: dict) -> None:
    head, old = corpus["manifests"][corpus["head"]], corpus["manifests"][corpus["old"]]
    assert _flip_each([head], lambda: _open_fails(corpus), seed=3) == POSITIONS_PER_KIND

    def at_old_fails() -> None:
        m = MapStore(corpus["root"]).open_map("m", NO_CACHE_WRITE)  # the head does not need it
        with pytest.raises(CorruptMapError):
            m.at_version(corpus["old"])

    assert _flip_each([old], at_old_fails, seed=4) == POSITIONS_PER_KIND


def test_flipped_byte_in_our_manifest(corpus: dict) -> None:
    def fails() -> None:
        _open_fails(corpus)
        with pytest.raises(CorruptMapError):
            MapStore(corpus["root"]).describe("m")

    assert _flip_each([corpus["ours"]], fails, seed=5) == POSITIONS_PER_KIND


def test_flipped_byte_in_transaction_files_fails_deep_verify(corpus: dict) -> None:
    m = MapStore(corpus["root"]).open_map("m", NO_CACHE_WRITE)

    def fails() -> None:
        with pytest.raises(CorruptMapError):
            m.verify()

    assert _flip_each(corpus["txns"], fails, seed=6) == POSITIONS_PER_KIND
    m.verify()


@pytest.mark.slow
def test_flipped_byte_in_index_cache_is_reported_and_rebuilt(corpus: dict) -> None:
    assert corpus["cache"]

    def rebuilt() -> None:
        m = MapStore(corpus["root"]).open_map("m", NO_CACHE_WRITE)
        assert m.open_report.index_source == "rebuilt" and m.open_report.cache_problems
        check_view(m.snapshot(), corpus["state"], full_records=0)

    assert _flip_each(corpus["cache"], rebuilt, seed=7) == POSITIONS_PER_KIND
    assert MapStore(corpus["root"]).open_map("m", NO_CACHE_WRITE).open_report.index_source == "cache"


def test_flipped_byte_in_export_file_is_refused(corpus: dict, tmp_path: Path) -> None:
    store = MapStore(tmp_path / "other")

    def refused() -> None:
        with pytest.raises(CorruptExportError):
            store.import_map(corpus["export"], "imported")
        assert store.list_maps() == []

    assert _flip_each([corpus["export"]], refused, seed=8) == POSITIONS_PER_KIND
    store.import_map(corpus["export"], "imported")
    check_view(store.open_map("imported").snapshot(), corpus["state"])


def test_lazy_mode_catches_a_flipped_byte_in_one_frames_centres_on_read(corpus: dict) -> None:
    target = make_record("a12")
    needle = target.centres.tobytes()
    hits = [(p, p.read_bytes().find(needle)) for p in corpus["data"]]
    path, offset = next((p, o) for p, o in hits if o >= 0)
    data = path.read_bytes()
    flipped = bytearray(data)
    flipped[offset + 37] ^= 0x10
    path.write_bytes(bytes(flipped))
    try:
        # Without the centres slab, which would serve the intact copy (see the slab test below).
        options = OpenOptions(verify="lazy", write_index_cache=False, centres_slab=False)
        lazy = MapStore(corpus["root"]).open_map("m", options)
        assert lazy.open_report.bytes_verified < sum(p.stat().st_size for p in corpus["data"])
        with pytest.raises(CorruptMapError, match="centres digest"):
            lazy.fetch_centres(["a11", "a12"])
        with pytest.raises(CorruptMapError):
            lazy.get_frame("a12")
        assert lazy.fetch_centres(["a11", "a13"]).centres.shape[0] == 2  # the rest still serves
        _open_fails(corpus)  # full verification refuses the map outright
    finally:
        path.write_bytes(data)


def test_missing_or_truncated_data_file_refuses_to_open(corpus: dict, tmp_path: Path) -> None:
    path = corpus["data"][0]
    data = path.read_bytes()
    try:
        path.write_bytes(data[:-1])
        with pytest.raises(CorruptMapError, match="size"):
            MapStore(corpus["root"]).open_map("m", NO_CACHE_WRITE)
        path.unlink()
        with pytest.raises(CorruptMapError, match="missing"):
            MapStore(corpus["root"]).open_map("m", NO_CACHE_WRITE)
    finally:
        path.write_bytes(data)


def test_lances_mutable_version_hint_is_not_needed(corpus: dict) -> None:
    hint = corpus["root"] / "m" / "records.lance" / "_versions" / "latest_version_hint.json"
    data = hint.read_bytes()
    try:
        hint.write_bytes(b"\x00garbage")
        check_view(MapStore(corpus["root"]).open_map("m", NO_CACHE_WRITE).snapshot(), corpus["state"])
    finally:
        hint.write_bytes(data)


def test_flipped_byte_in_centres_slab_is_caught_and_healed(corpus: dict) -> None:
    """The slab is a cache checked against the records' digests: a flipped byte in a live row is never
    served (the row comes from the records instead, and is written back); a truncated slab refills."""
    slab = corpus["root"] / "m" / "index" / "centres.slab"
    row_bytes = TINY.num_centres * TINY.centre_dim * 2 + TINY.num_centres * 3 * 4
    rng = np.random.default_rng(9)
    with MapStore(corpus["root"]).open_map("m", OpenOptions(hash_threads=1)) as m:
        ids = m.frame_ids()
        m.fetch_centres(ids)  # make sure every live row is in the slab
        detected = 0
        for _ in range(POSITIONS_PER_KIND):
            fid = ids[int(rng.integers(len(ids)))]
            pos = m.snapshot().key_of(fid) * row_bytes + int(rng.integers(row_bytes))
            data = slab.read_bytes()
            flipped = bytearray(data)
            flipped[pos] ^= int(rng.integers(1, 256))
            slab.write_bytes(bytes(flipped))
            want = make_record(fid, TINY, generation=corpus["state"][fid])
            got = m.fetch_centres([fid])
            assert np.array_equal(got.centres[0], want.centres) and np.array_equal(
                got.centre_xyz[0], want.centre_xyz
            )
            detected += slab.read_bytes() == data  # healed: the bad row was detected and rewritten
        assert detected == POSITIONS_PER_KIND
        with open(slab, "r+b") as f:
            f.truncate(slab.stat().st_size // 2)
        check_view(m.snapshot(), corpus["state"])
        assert slab.stat().st_size >= (max(m.snapshot().rows.keys) + 1) * row_bytes


def test_background_mode_serves_at_once_then_refuses_a_flipped_byte_in_data(corpus: dict) -> None:
    options = OpenOptions(verify="background", write_index_cache=False, hash_threads=1)
    query = make_record("a3").descriptor

    def detected() -> None:
        try:
            m = MapStore(corpus["root"]).open_map("m", options)
        except CorruptMapError:
            return  # the checks a lazy open makes caught it already
        with m:
            view = m.snapshot()
            with pytest.raises(CorruptMapError):
                m.wait_verified(timeout_s=60)
            for read in (lambda: m.search(query, 3), lambda: view.search(query, 3), m.snapshot):
                with pytest.raises(CorruptMapError):
                    read()
            with pytest.raises(CorruptMapError):
                m.add_frames([make_record("late")])

    assert _flip_each(corpus["data"], detected, seed=10) == POSITIONS_PER_KIND
    with MapStore(corpus["root"]).open_map("m", options) as m:
        assert m.open_report.bytes_verified < sum(p.stat().st_size for p in corpus["data"])
        assert m.wait_verified(timeout_s=60)
        check_view(m.snapshot(), corpus["state"])
