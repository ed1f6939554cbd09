"""Validation of frame records and names: every bad field is rejected with an error naming it."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from index_synth import TINY, make_record

from index import InvalidMapName, InvalidRecord, Map, MapStore, ModelMismatch
from index.names import validate_map_name


@pytest.mark.parametrize(
    ("field", "value", "needle"),
    [
        ("frame_id", "", "empty"),
        ("frame_id", "a\nb", "control"),
        ("frame_id", "x" * 300, "longer"),
        ("frame_id", 12, "string"),
        ("descriptor", np.ones(15, np.float32) / np.sqrt(15), "shape"),
        ("descriptor", np.ones(16, np.float32), "normalised"),
        ("descriptor", np.full(16, np.nan, np.float32), "NaN"),
        ("centres", np.zeros((7, 16), np.float16), "shape"),
        ("centres", np.full((8, 16), 1e6), "overflow"),
        ("centre_xyz", np.zeros((8, 2), np.float32), "shape"),
        ("points", np.zeros((65, 9), np.float16), "allows 64"),
        ("points", np.zeros((3, 6), np.float16), "shape"),
        ("points", np.full((2, 9), np.inf), "NaN or infinity"),
        ("pose", np.eye(3), "shape"),
        ("pose", np.diag([2.0, 1.0, 1.0, 1.0]), "orthonormal"),
        ("pose", np.diag([-1.0, 1.0, 1.0, 1.0]), "reflection"),
        ("pose", np.array([[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 1, 1.0]]), "bottom row"),
        ("timestamp", float("nan"), "finite"),
        ("timestamp", "yesterday", "seconds"),
    ],
)
def test_bad_field_is_rejected_naming_it(tiny_map: Map, field: str, value: object, needle: str) -> None:
    record = dataclasses.replace(make_record("bad"), **{field: value})
    version = tiny_map.version
    with pytest.raises(InvalidRecord) as err:
        tiny_map.add_frames([make_record("good"), record])
    assert err.value.field == field and needle in str(err.value), str(err.value)
    assert tiny_map.version == version and "good" not in tiny_map  # nothing of the batch was written


def test_bad_intrinsics_are_rejected(tiny_map: Map) -> None:
    base = make_record("k")
    for change, field in [
        ({"fx": -1.0}, "intrinsics.fx/fy"),
        ({"width": 0}, "intrinsics.width"),
        ({"cy": float("inf")}, "intrinsics.cy"),
    ]:
        record = dataclasses.replace(base, intrinsics=dataclasses.replace(base.intrinsics, **change))
        with pytest.raises(InvalidRecord) as err:
            tiny_map.add_frames([record])
        assert err.value.field == field


def test_other_models_records_are_refused(tiny_map: Map) -> None:
    record = dataclasses.replace(make_record("m"), model_fingerprint="another-model")
    with pytest.raises(ModelMismatch) as err:
        tiny_map.add_frames([record])
    assert err.value.expected == TINY.model_fingerprint and err.value.got == "another-model"


def test_duplicate_id_in_one_batch_is_rejected(tiny_map: Map) -> None:
    with pytest.raises(InvalidRecord, match="twice"):
        tiny_map.add_frames([make_record("d"), make_record("d", generation=1)])


def test_validated_records_are_stored_as_validated_and_still_unique(tiny_map: Map) -> None:
    record = tiny_map.validate(make_record("v"))
    assert record.points.dtype == np.float16 and record.pose.dtype == np.float64
    with pytest.raises(InvalidRecord, match="twice"):  # the store's own invariant, validated or not
        tiny_map.add_frames([record, tiny_map.validate(make_record("v", generation=1))], validated=True)
    version = tiny_map.add_frames([record], validated=True)
    assert tiny_map.snapshot().version == version and "v" in tiny_map.snapshot()
    with pytest.raises(InvalidRecord, match="control characters"):
        tiny_map.validate(make_record("tab\tid"))


def test_a_record_without_points_or_timestamp_is_fine(tiny_map: Map) -> None:
    record = dataclasses.replace(make_record("bare", n_points=0), timestamp=None)
    tiny_map.add_frames([record])
    stored = tiny_map.get_frame("bare")
    assert stored.points.shape == (0, 9) and stored.timestamp is None


@pytest.mark.parametrize(
    "name",
    ["", "A", "Map", "../etc", "a/b", "a\\b", ".hidden", "-x", "_x", "x" * 65, "x\n", "café", None, ".."],
)
def test_invalid_map_names_are_rejected_everywhere(store: MapStore, name: object) -> None:
    for call in (
        lambda: store.create_map(name, TINY),
        lambda: store.open_map(name),
        lambda: store.describe(name),
        lambda: store.delete_map(name),
    ):
        with pytest.raises(InvalidMapName):
            call()
    assert store.list_maps() == []
    assert {p.name for p in store.root.iterdir()} <= {".staging", ".store.lock"}


@pytest.mark.parametrize("name", ["a", "0", "office-2.floor_3", "x" * 64])
def test_valid_map_names(name: str) -> None:
    assert validate_map_name(name) == name
