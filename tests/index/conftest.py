"""Fixtures of the map-store tests; puts this folder on sys.path for the shared helper modules."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

HERE = Path(__file__).resolve().parent
if str(HERE) not in sys.path:
    sys.path.insert(0, str(HERE))

from index_synth import TINY, make_record  # noqa: E402

from index import Map, MapStore  # noqa: E402


@pytest.fixture()
def store(tmp_path: Path) -> MapStore:
    """An empty store in a temporary folder."""
    return MapStore(tmp_path / "store")


@pytest.fixture()
def tiny_map(store: MapStore) -> Map:
    """Map "tiny" (16-d descriptors, 8 x 16 centres, <= 64 points) holding frames f0..f19 at version 2."""
    store.create_map("tiny", TINY)
    m = store.open_map("tiny")
    m.add_frames([make_record(f"f{i}") for i in range(20)])
    yield m
    m.close()
