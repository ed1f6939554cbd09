"""7-Scenes layout reader: written sequences (ids, order, intrinsics) and the shared 3DMatch lounge."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from model.data.sources.sevenscenes import SEVEN_SCENES_INTRINSICS, SevenScenesOptions, SevenScenesSource
from model.geometry.frame import Intrinsics


def test_single_sequence_returns_what_was_written(tmp_path: Path, writers) -> None:
    written = writers.sevenscenes(tmp_path / "scene")
    source = SevenScenesSource(written.root)
    assert source.name == "scene" and source.frame_ids == ["frame-000000", "frame-000001", "frame-000002"]
    assert source.intrinsics == written.intrinsics
    for frame in source:
        assert frame.depth_scale == 1000.0 and frame.depth.dtype == np.uint16
        assert np.array_equal(frame.depth, written.depths[frame.frame_id])
        assert np.array_equal(frame.color, written.colors[frame.frame_id])
        assert np.allclose(frame.pose, written.poses[frame.frame_id], atol=1e-11)


def test_colliding_stems_across_sequences_get_the_sequence_prefix(tmp_path: Path, writers) -> None:
    written = writers.sevenscenes(tmp_path / "scene", sequences=("seq-02", "seq-01"), frames=2)
    source = SevenScenesSource(written.root)
    assert source.frame_ids == [
        "seq-01/frame-000000",
        "seq-01/frame-000001",
        "seq-02/frame-000000",
        "seq-02/frame-000001",
    ]
    frame = source[2]
    assert np.allclose(frame.pose, written.poses["seq-02/frame-000000"])


def test_default_and_overridden_intrinsics_and_jpg_colour(tmp_path: Path, writers) -> None:
    written = writers.sevenscenes(tmp_path / "scene")
    (written.root / "camera-intrinsics.txt").unlink()
    colour = written.root / "seq-01" / "frame-000001.color.png"
    colour.rename(colour.with_suffix(".jpg"))  # PIL sniffs the content, the reader only needs the name
    assert SevenScenesSource(written.root).intrinsics == SEVEN_SCENES_INTRINSICS
    mine = Intrinsics(1.0, 2.0, 3.0, 4.0)
    source = SevenScenesSource(written.root, SevenScenesOptions(intrinsics=mine, load_color=False))
    assert source.intrinsics == mine and source[1].color is None
    assert SevenScenesSource(written.root)[1].color.shape == (6, 8, 3)


def test_a_sequence_folder_can_be_opened_directly(tmp_path: Path, writers) -> None:
    written = writers.sevenscenes(tmp_path / "scene")
    source = SevenScenesSource(written.root / "seq-01")
    assert len(source) == 3 and source.intrinsics == written.intrinsics


@pytest.mark.data
def test_3dmatch_lounge(shared_data: Path) -> None:
    source = SevenScenesSource(shared_data / "7scenes_layout" / "3dmatch_lounge")
    assert source.frame_ids == [
        "frame-000000",
        "frame-000001",
        "frame-000002",
        "frame-000116",
        "frame-000422",
    ]
    assert source.intrinsics.fx == pytest.approx(570.342205) and source.intrinsics.fy == pytest.approx(
        570.342205
    )
    assert (source.intrinsics.cx, source.intrinsics.cy) == (320.0, 240.0)
    frame = source[0]
    assert frame.depth.shape == (480, 640) and frame.color.shape == (480, 640, 3)
