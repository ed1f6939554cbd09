"""Per-frame RGB-D keypoints: stored, digested and served by maps created with them; maps without them
(every map created before keypoints existed) keep exactly their schema and behaviour."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pyarrow as pa
import pytest
from index_checks import check_view
from index_synth import TINY, TINY_KP, make_record, same_keypoints, same_record

import index.map as index_map
from index import (
    CorruptMapError,
    FrameNotFound,
    InvalidRecord,
    Keypoints,
    KeypointsUnavailable,
    Map,
    MapConfig,
    MapStore,
    OpenOptions,
    StoreError,
)
from index.export import read_export_header
from index.manifest import MANIFEST_NAME

# Today's columns, in order: a map without keypoints must have exactly these.
BASE_COLUMNS = [
    "key",
    "frame_id",
    "timestamp",
    "model_fingerprint",
    "pose",
    "fx",
    "fy",
    "cx",
    "cy",
    "width",
    "height",
    "descriptor",
    "centres",
    "centre_xyz",
    "points",
    "ident_digest",
    "descriptor_digest",
    "centres_digest",
    "record_digest",
]
KEYPOINT_COLUMNS = ["kp_xyz", "kp_desc", "keypoints_digest"]


def _keypoints(k: int, nbytes: int = 32, seed: int = 0) -> Keypoints:
    rng = np.random.default_rng(seed)
    return Keypoints(
        rng.uniform(-2, 2, (k, 3)).astype(np.float32), rng.integers(0, 256, (k, nbytes), dtype=np.uint8)
    )


@pytest.fixture()
def kp_map(store: MapStore) -> Map:
    """Map "kp" (TINY_KP: 32-byte descriptors, <= 40 keypoints) holding k0..k11 at version 2."""
    store.create_map("kp", TINY_KP)
    m = store.open_map("kp")
    m.add_frames([make_record(f"k{i}", TINY_KP) for i in range(12)])
    yield m
    m.close()


def _state(ids: list[str], generation: int = 0) -> dict[str, int]:
    return dict.fromkeys(ids, generation)


def test_keypoints_round_trip_through_add_fetch_and_get(kp_map: Map) -> None:
    assert kp_map.has_keypoints and kp_map.snapshot().has_keypoints
    assert kp_map.snapshot().dataset.schema.names == BASE_COLUMNS + KEYPOINT_COLUMNS
    full = make_record("full", TINY_KP, n_keypoints=TINY_KP.max_keypoints)
    kp_map.add_frames([full])
    ids = ["full", "k7", "k0", "k7", "k3"]  # any order, duplicates included
    got = kp_map.fetch_keypoints(ids)
    assert len(got) == len(ids)
    for fid, kp in zip(ids, got, strict=True):
        want = make_record(fid, TINY_KP).keypoints if fid != "full" else full.keypoints
        assert same_keypoints(kp, want), fid
        assert kp.xyz.dtype == np.float32 and kp.descriptors.dtype == np.uint8
        assert kp.xyz.shape == (kp.count, 3) and kp.descriptors.shape == (kp.count, 32)
        assert not kp.xyz.flags.writeable and not kp.descriptors.flags.writeable
    assert got[0].count == TINY_KP.max_keypoints
    assert same_record(kp_map.get_frame("full"), full)
    for fid, record in zip(["k5", "k1"], kp_map.get_frames(["k5", "k1"]), strict=True):
        assert same_record(record, make_record(fid, TINY_KP))
    assert kp_map.fetch_keypoints([]) == []


def test_keypoints_survive_replace_delete_compact_rollback_and_reopen(kp_map: Map, store: MapStore) -> None:
    v2 = kp_map.version
    kp_map.add_frames([make_record("k3", TINY_KP, generation=1), make_record("x", TINY_KP)])  # merge-insert
    kp_map.delete_frames(["k4"])
    state = _state([f"k{i}" for i in range(12) if i != 4] + ["x"]) | {"k3": 1}
    check_view(kp_map.snapshot(), state)
    kp_map.compact()
    check_view(kp_map.snapshot(), state)
    assert kp_map.verify().rows == len(state)
    kp_map.rollback(v2)
    check_view(kp_map.snapshot(), _state([f"k{i}" for i in range(12)]))
    check_view(kp_map.at_version(v2 + 1), state | {"k4": 0})
    for options in (OpenOptions(verify="lazy"), OpenOptions(verify_rows_on_read=False)):
        with store.open_map("kp", options) as again:
            check_view(again.snapshot(), _state([f"k{i}" for i in range(12)]))


def test_a_frame_without_keypoints_is_stored_with_none(kp_map: Map) -> None:
    bare = dataclasses.replace(make_record("bare", TINY_KP), keypoints=None)
    zero = make_record("zero", TINY_KP, n_keypoints=0)
    kp_map.add_frames([bare, zero])
    for kp in kp_map.fetch_keypoints(["bare", "zero"]):
        assert kp.count == 0 and kp.xyz.shape == (0, 3) and kp.descriptors.shape == (0, 32)
    stored = kp_map.get_frame("bare").keypoints
    assert stored is not None and stored.count == 0
    kp_map.verify()


def test_unknown_frames_raise_frame_not_found(kp_map: Map) -> None:
    with pytest.raises(FrameNotFound) as err:
        kp_map.fetch_keypoints(["k1", "nope"])
    assert err.value.frame_ids == ["nope"]
    with pytest.raises(TypeError):
        kp_map.fetch_keypoints("k1")


def test_map_without_keypoints_keeps_its_schema_and_refuses_keypoints(
    tiny_map: Map, store: MapStore, tmp_path: Path
) -> None:
    assert not tiny_map.has_keypoints and not tiny_map.snapshot().has_keypoints
    assert tiny_map.snapshot().dataset.schema.names == BASE_COLUMNS
    # Manifest and export headers are what they were before keypoints existed.
    manifest = json.loads((store.root / "tiny" / MANIFEST_NAME).read_bytes().partition(b"\n")[2])
    assert "keypoint_bytes" not in manifest["config"] and "max_keypoints" not in manifest["config"]
    header = read_export_header(tiny_map.export(tmp_path / "tiny.plmap"))
    assert set(header["config"]) == set(manifest["config"])
    assert tiny_map.get_frame("f1").keypoints is None

    with pytest.raises(KeypointsUnavailable, match="created without keypoints; re-ingest") as err:
        tiny_map.fetch_keypoints(["f1"])
    assert isinstance(err.value, StoreError) and err.value.map_name == "tiny"
    with pytest.raises(KeypointsUnavailable):
        tiny_map.snapshot().fetch_keypoints(["f1"])

    version = tiny_map.version
    with_kp = dataclasses.replace(make_record("kp"), keypoints=_keypoints(3))
    with pytest.raises(InvalidRecord, match="created without keypoints") as err:
        tiny_map.add_frames([make_record("good"), with_kp])
    assert err.value.field == "keypoints"
    assert tiny_map.version == version and "good" not in tiny_map and "kp" not in tiny_map
    # Empty keypoints (a frame without colour) carry nothing to drop: accepted, read back as None.
    tiny_map.add_frames([dataclasses.replace(make_record("empty"), keypoints=_keypoints(0))])
    assert tiny_map.get_frame("empty").keypoints is None
    check_view(tiny_map.snapshot(), _state([f"f{i}" for i in range(20)] + ["empty"]))
    tiny_map.verify()


def test_config_without_keypoint_fields_loads_with_zero() -> None:
    data = TINY.to_dict()
    assert "keypoint_bytes" not in data and "max_keypoints" not in data
    old = MapConfig.from_dict(data)
    assert old == TINY and (old.keypoint_bytes, old.max_keypoints) == (0, 0)
    data = TINY_KP.to_dict()
    assert (data["keypoint_bytes"], data["max_keypoints"]) == (32, 40)
    assert MapConfig.from_dict({**data, "some_future_field": 1}) == TINY_KP


@pytest.mark.parametrize(
    "change",
    [
        {"keypoint_bytes": -1},
        {"max_keypoints": -1},
        {"keypoint_bytes": 32},  # without max_keypoints
        {"keypoint_bytes": 32.0, "max_keypoints": 10},
        {"keypoint_bytes": True, "max_keypoints": 10},
    ],
)
def test_bad_keypoint_config_is_rejected(change: dict) -> None:
    with pytest.raises(ValueError, match="keypoint"):
        dataclasses.replace(TINY, **change)


@pytest.mark.parametrize(
    ("keypoints", "field", "needle"),
    [
        (Keypoints(np.zeros((4, 2), np.float32), np.zeros((4, 32), np.uint8)), "keypoints.xyz", "shape"),
        (Keypoints(np.zeros(12, np.float32), np.zeros((4, 32), np.uint8)), "keypoints.xyz", "shape"),
        (Keypoints(np.full((2, 3), np.nan, np.float32), np.zeros((2, 32), np.uint8)), "keypoints.xyz", "NaN"),
        (Keypoints(np.full((2, 3), -np.inf), np.zeros((2, 32), np.uint8)), "keypoints.xyz", "infinity"),
        (Keypoints(np.full((2, 3), 1e39), np.zeros((2, 32), np.uint8)), "keypoints.xyz", "overflow"),
        (Keypoints(np.zeros((2, 3), object), np.zeros((2, 32), np.uint8)), "keypoints.xyz", "numeric"),
        (
            Keypoints(np.zeros((2, 3), np.float32), np.zeros((2, 16), np.uint8)),
            "keypoints.descriptors",
            "shape",
        ),
        (
            Keypoints(np.zeros((2, 3), np.float32), np.zeros((2, 32), np.int64)),
            "keypoints.descriptors",
            "uint8",
        ),
        (
            Keypoints(np.zeros((2, 3), np.float32), np.zeros((2, 32), np.float32)),
            "keypoints.descriptors",
            "uint8",
        ),
        (
            Keypoints(np.zeros((2, 3), np.float32), np.zeros((3, 32), np.uint8)),
            "keypoints.descriptors",
            "3 descr",
        ),
        (_keypoints(41), "keypoints.xyz", "allows 40"),
        ((np.zeros((2, 3), np.float32), np.zeros((2, 32), np.uint8)), "keypoints", "Keypoints"),
    ],
)
def test_bad_keypoints_are_rejected_naming_the_field(
    kp_map: Map, keypoints: object, field: str, needle: str
) -> None:
    record = dataclasses.replace(make_record("bad", TINY_KP), keypoints=keypoints)
    version = kp_map.version
    with pytest.raises(InvalidRecord) as err:
        kp_map.add_frames([make_record("good", TINY_KP), record])
    assert err.value.field == field and needle in str(err.value), str(err.value)
    assert kp_map.version == version and "good" not in kp_map


def test_keypoints_digest_covers_the_key_and_both_arrays() -> None:
    from index.digests import keypoints_digest

    kp = _keypoints(5)
    base = keypoints_digest(7, kp.xyz, kp.descriptors)
    assert len(base) == 16
    assert keypoints_digest(8, kp.xyz, kp.descriptors) != base
    xyz, desc = kp.xyz.copy(), kp.descriptors.copy()
    xyz[2, 1] += 1e-3
    desc[4, 31] ^= 1
    assert keypoints_digest(7, xyz, kp.descriptors) != base
    assert keypoints_digest(7, kp.xyz, desc) != base
    empty = _keypoints(0)
    assert keypoints_digest(7, empty.xyz, empty.descriptors) != keypoints_digest(7, empty.xyz, desc[:0, :16])


def test_a_flipped_byte_in_stored_keypoints_is_caught_on_read(kp_map: Map, store: MapStore) -> None:
    kp_map.close()
    target = make_record("k6", TINY_KP, n_keypoints=TINY_KP.max_keypoints)
    with store.open_map("kp") as m:
        m.add_frames([target])
        data_files = [
            store.root / "kp" / "records.lance" / "data" / f.path
            for fr in m.snapshot().dataset.get_fragments()
            for f in fr.metadata.files
        ]
    needle = target.keypoints.descriptors.tobytes()
    path, offset = next((p, p.read_bytes().find(needle)) for p in data_files if needle in p.read_bytes())
    flipped = bytearray(path.read_bytes())
    flipped[offset + 100] ^= 0x04
    path.write_bytes(bytes(flipped))
    lazy = store.open_map("kp", OpenOptions(verify="lazy", write_index_cache=False))
    with pytest.raises(CorruptMapError, match="keypoints digest"):
        lazy.fetch_keypoints(["k1", "k6"])
    with pytest.raises(CorruptMapError, match="keypoints digest"):
        lazy.get_frame("k6")
    assert lazy.fetch_keypoints(["k1", "k5"])[0].count == make_record("k1", TINY_KP).keypoints.count
    lazy.close()
    with pytest.raises(CorruptMapError):  # full verification refuses the map outright
        store.open_map("kp", OpenOptions(write_index_cache=False))


def test_a_bad_keypoints_digest_is_caught_on_read_by_verify_and_by_export(
    kp_map: Map, monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    """A writer that stored a wrong keypoints digest (files intact, so only the row digests can tell):
    every read of that row, the deep verify, compaction and export refuse it."""
    real = index_map.records_to_table

    def bad_digest(records, keys, config):  # noqa: ANN001, ANN202
        table = real(records, keys, config)
        column = table.schema.get_field_index("keypoints_digest")
        wrong = pa.array([bytes(16)] * table.num_rows, pa.binary(16))
        return table.set_column(column, table.schema.field(column), wrong)

    monkeypatch.setattr(index_map, "records_to_table", bad_digest)
    kp_map.add_frames([make_record("evil", TINY_KP)])
    monkeypatch.undo()
    with pytest.raises(CorruptMapError, match="keypoints digest"):
        kp_map.fetch_keypoints(["k2", "evil"])
    with pytest.raises(CorruptMapError, match="keypoints digest"):
        kp_map.get_frame("evil")
    with pytest.raises(CorruptMapError, match="keypoints digest"):
        kp_map.verify()
    with pytest.raises(CorruptMapError, match="keypoints digest"):
        kp_map.export(tmp_path / "evil.plmap")
    assert not (tmp_path / "evil.plmap").exists()
    kp_map.add_frames([make_record("more", TINY_KP)])  # a second fragment, so compaction rewrites
    with pytest.raises(CorruptMapError, match="keypoints digest"):
        kp_map.compact()
    # The rows that verify still serve (geometry and centres have their own, intact digests).
    assert same_keypoints(kp_map.fetch_keypoints(["k2"])[0], make_record("k2", TINY_KP).keypoints)
    assert kp_map.fetch_geometry(["evil"]).points[0].shape[1] == 9
    # Re-sending the frame replaces the bad row; the map verifies again.
    kp_map.add_frames([make_record("evil", TINY_KP)])
    kp_map.verify()


def test_export_import_keeps_keypoints(kp_map: Map, store: MapStore, tmp_path: Path) -> None:
    kp_map.add_frames([make_record("k3", TINY_KP, generation=2)])
    path = kp_map.export(tmp_path / "kp.plmap")
    assert read_export_header(path)["config"]["keypoint_bytes"] == 32
    info = store.import_map(path, "copy")
    assert info.config == TINY_KP
    with store.open_map("copy") as copy:
        assert copy.has_keypoints
        assert copy.snapshot().dataset.schema.names == BASE_COLUMNS + KEYPOINT_COLUMNS
        check_view(copy.snapshot(), _state([f"k{i}" for i in range(12)]) | {"k3": 2}, full_records=12)
        copy.verify()


def test_fetch_keypoints_is_one_small_read(store: MapStore) -> None:
    """Frames of ORB size (1000 keypoints of 32 bytes): five of them come back in one read."""
    config = dataclasses.replace(TINY_KP, max_keypoints=1000)
    store.create_map("orb", config)
    with store.open_map("orb") as m:
        m.add_frames([make_record(f"o{i}", config, n_keypoints=1000) for i in range(20)])
        ids = ["o3", "o17", "o0", "o9", "o12"]
        got = m.fetch_keypoints(ids)
        assert [kp.count for kp in got] == [1000] * 5
        for fid, kp in zip(ids, got, strict=True):
            assert same_keypoints(kp, make_record(fid, config, n_keypoints=1000).keypoints)
