"""ScanNet reader on files written in the published formats: a v4 ``.sens`` file and the exported folders."""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np
import pytest

from model.data.errors import DatasetFormatError
from model.data.sources.scannet import ScanNetExportSource, ScanNetOptions, ScanNetSensSource, open_scannet
from model.data.sources.sens import read_sens_index


def test_sens_header_is_parsed(tmp_path: Path, writers) -> None:
    writers.sens(tmp_path / "scene0000_00" / "scene0000_00.sens")
    header, records = read_sens_index(tmp_path / "scene0000_00" / "scene0000_00.sens")
    assert header.version == 4 and header.sensor_name == "StructureSensor"
    assert header.color_compression == "raw" and header.depth_compression == "zlib_ushort"
    assert header.depth_size == (8, 6) and header.color_size == (8, 6) and header.depth_shift == 1000.0
    assert header.num_frames == len(records) == 4
    assert header.intrinsic_depth[0, 0] == pytest.approx(577.6)
    assert [r.timestamp_depth for r in records] == [2000, 2001, 2002, 2003]


def test_sens_frames_are_returned_exactly_and_invalid_poses_skipped(tmp_path: Path, writers) -> None:
    written = writers.sens(tmp_path / "scene0000_00" / "scene0000_00.sens", invalid=(2,))
    source = open_scannet(tmp_path / "scene0000_00")
    assert isinstance(source, ScanNetSensSource) and source.name == "scene0000_00"
    assert source.frame_ids == ["0", "1", "3"] and source.skipped_invalid_pose == ["2"]
    assert source.intrinsics.fx == pytest.approx(577.6) and source.intrinsics.cy == pytest.approx(2.6)
    for frame in source:
        assert frame.depth.dtype == np.uint16 and frame.depth_scale == 1000.0
        assert np.array_equal(frame.depth, written.depths[frame.frame_id])
        assert np.array_equal(frame.color, written.colors[frame.frame_id])
        # float32 in the file, projected onto SO(3) by the reader
        assert np.allclose(frame.pose, written.poses[frame.frame_id], atol=1e-6)
        assert frame.timestamp == 2000 + int(frame.frame_id)


def test_sens_depth_shift_is_read_and_overridable(tmp_path: Path, writers) -> None:
    path = tmp_path / "s.sens"
    writers.sens(path, depth_shift=5000.0)
    assert ScanNetSensSource(path)[0].depth_scale == 5000.0
    assert ScanNetSensSource(path, ScanNetOptions(depth_scale=1000.0))[0].depth_scale == 1000.0


def test_sens_jpeg_colour(tmp_path: Path, writers) -> None:
    written = writers.sens(tmp_path / "s.sens", color_compression=2, invalid=())
    frame = ScanNetSensSource(tmp_path / "s.sens")[1]
    assert frame.color.shape == (6, 8, 3) and frame.color.dtype == np.uint8
    assert np.abs(frame.color.astype(int) - written.colors["1"].astype(int)).mean() < 25  # lossy


def test_truncated_and_wrong_version_sens_files_raise(tmp_path: Path, writers) -> None:
    path = tmp_path / "s.sens"
    writers.sens(path)
    data = path.read_bytes()
    (tmp_path / "short.sens").write_bytes(data[:-10])
    with pytest.raises(DatasetFormatError, match="short.sens.*truncated"):
        ScanNetSensSource(tmp_path / "short.sens")
    (tmp_path / "v3.sens").write_bytes(struct.pack("<I", 3) + data[4:])
    with pytest.raises(DatasetFormatError, match="v3.sens.*version 3"):
        ScanNetSensSource(tmp_path / "v3.sens")


def test_exported_scene(tmp_path: Path, writers) -> None:
    written = writers.scannet_export(tmp_path / "scene0001_00", invalid=(1,))
    source = open_scannet(written.root)
    assert isinstance(source, ScanNetExportSource)
    assert source.frame_ids == ["0", "2", "3"] and source.skipped_invalid_pose == ["1"]
    assert source.intrinsics == written.intrinsics
    for frame in source:
        assert frame.depth_scale == 1000.0
        assert np.array_equal(frame.depth, written.depths[frame.frame_id])
        assert np.array_equal(frame.color, written.colors[frame.frame_id])
        assert np.allclose(frame.pose, written.poses[frame.frame_id], atol=1e-11)


def test_exported_scene_orders_frames_numerically(tmp_path: Path, writers) -> None:
    written = writers.scannet_export(tmp_path / "scene", frames=12, invalid=())
    assert ScanNetExportSource(written.root).frame_ids == [str(k) for k in range(12)]


def test_neither_layout_is_a_clear_error(tmp_path: Path) -> None:
    (tmp_path / "empty").mkdir()
    with pytest.raises(DatasetFormatError, match="neither a .sens file nor an exported scene"):
        open_scannet(tmp_path / "empty")
