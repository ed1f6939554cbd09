"""Redwood / ICL-NUIM reader (Open3D layout): a written folder and the shared living room."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from model.data.sources.redwood import REDWOOD_INTRINSICS, RedwoodOptions, RedwoodSource
from model.geometry.frame import Intrinsics


def test_written_folder_round_trips(tmp_path: Path, writers) -> None:
    written = writers.redwood(tmp_path / "room")
    source = RedwoodSource(written.root)
    assert source.name == "room" and source.frame_ids == ["00000", "00001", "00002", "00003"]
    assert source.intrinsics == REDWOOD_INTRINSICS
    for frame in source:
        assert frame.depth_scale == 1000.0
        assert np.array_equal(frame.depth, written.depths[frame.frame_id])
        assert np.array_equal(frame.color, written.colors[frame.frame_id])
        assert np.allclose(frame.pose, written.poses[frame.frame_id], atol=1e-11)


def test_options(tmp_path: Path, writers) -> None:
    written = writers.redwood(tmp_path / "room")
    mine = Intrinsics(400.0, 401.0, 3.5, 2.5)
    source = RedwoodSource(
        written.root, RedwoodOptions(intrinsics=mine, load_color=False, depth_scale=5000.0)
    )
    frame = source[1]
    assert frame.intrinsics == mine and frame.color is None and frame.depth_scale == 5000.0


@pytest.mark.data
def test_icl_nuim_livingroom(shared_data: Path) -> None:
    source = RedwoodSource(shared_data / "icl_nuim" / "livingroom1_clean_micro")
    assert len(source) == 211
    assert source.frame_ids[:3] == ["00000", "00001", "00002"] and source.frame_ids[-1] == "00210"
    frame = source[12]
    assert (
        frame.frame_id == "00012" and frame.depth.shape == (480, 640) and frame.color.shape == (480, 640, 3)
    )
    assert np.allclose(source[0].pose, np.eye(4), atol=1e-6)  # the log is relative to frame 0
