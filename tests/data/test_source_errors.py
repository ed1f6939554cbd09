"""Broken datasets raise DatasetFormatError naming the file and the problem, never a bare numpy/PIL error."""

from __future__ import annotations

import zlib
from pathlib import Path

import numpy as np
import pytest

from model.data.errors import DatasetFormatError
from model.data.sources import open_source
from model.data.sources.arkit import ARKitScenesSource
from model.data.sources.redwood import RedwoodSource
from model.data.sources.scannet import ScanNetExportSource, ScanNetSensSource
from model.data.sources.sevenscenes import SevenScenesOptions, SevenScenesSource
from model.data.sources.tum import TUMSource


def test_error_type_is_a_value_error_with_the_path() -> None:
    error = DatasetFormatError(Path("/x/y.png"), "broken")
    assert (
        isinstance(error, ValueError) and error.path == Path("/x/y.png") and str(error) == "/x/y.png: broken"
    )


# --- missing files and folders -------------------------------------------------------------------------


@pytest.mark.parametrize("missing", ["rgb.txt", "depth.txt", "groundtruth.txt"])
def test_tum_missing_list_file(tmp_path: Path, writers, missing: str) -> None:
    written = writers.tum(tmp_path)
    (written.root / missing).unlink()
    with pytest.raises(DatasetFormatError, match=f"{missing}: missing"):
        TUMSource(written.root)


def test_missing_folder(tmp_path: Path) -> None:
    for name in ("tum", "7scenes", "redwood", "scannet", "arkit"):
        with pytest.raises(DatasetFormatError, match="nowhere"):
            open_source(name, tmp_path / "nowhere")


def test_tum_missing_image_is_reported_when_the_frame_is_read(tmp_path: Path, writers) -> None:
    written = writers.tum(tmp_path)
    (written.root / written.ids[1]).unlink()
    source = TUMSource(written.root)
    source[0]
    with pytest.raises(DatasetFormatError, match=r"depth/1000\.100000\.png: file not found"):
        source[1]


def test_sevenscenes_missing_pose_and_colour(tmp_path: Path, writers) -> None:
    written = writers.sevenscenes(tmp_path / "a")
    (written.root / "seq-01" / "frame-000001.pose.txt").unlink()
    with pytest.raises(DatasetFormatError, match=r"frame-000001\.pose\.txt: missing pose file"):
        SevenScenesSource(written.root)
    written = writers.sevenscenes(tmp_path / "b")
    (written.root / "seq-01" / "frame-000002.color.png").unlink()
    with pytest.raises(DatasetFormatError, match=r"frame-000002\.color\.png: missing colour"):
        SevenScenesSource(written.root)
    assert len(SevenScenesSource(written.root, SevenScenesOptions(load_color=False))) == 3


def test_scannet_export_missing_intrinsics(tmp_path: Path, writers) -> None:
    written = writers.scannet_export(tmp_path / "scene")
    (written.root / "intrinsic" / "intrinsic_depth.txt").unlink()
    with pytest.raises(DatasetFormatError, match=r"intrinsic_depth\.txt: missing intrinsics file"):
        ScanNetExportSource(written.root)


def test_arkit_missing_trajectory(tmp_path: Path, writers) -> None:
    written = writers.arkit(tmp_path)
    (written.root / "41069021_frames" / "lowres_wide.traj").unlink()
    with pytest.raises(DatasetFormatError, match=r"lowres_wide\.traj: missing trajectory"):
        ARKitScenesSource(written.root)


# --- corrupt or wrong-mode images ------------------------------------------------------------------------


def test_corrupt_png(tmp_path: Path, writers) -> None:
    written = writers.redwood(tmp_path / "room")
    (written.root / "depth" / "00001.png").write_bytes(b"\x89PNG\r\n\x1a\n this is not a png")
    source = RedwoodSource(written.root)
    with pytest.raises(DatasetFormatError, match=r"00001\.png: cannot decode image"):
        source[1]


def test_truncated_png(tmp_path: Path, writers) -> None:
    written = writers.sevenscenes(tmp_path / "s")
    path = written.root / "seq-01" / "frame-000000.depth.png"
    path.write_bytes(path.read_bytes()[:60])
    with pytest.raises(DatasetFormatError, match=r"frame-000000\.depth\.png: cannot decode"):
        SevenScenesSource(written.root)[0]


def test_depth_that_is_not_16_bit(tmp_path: Path, writers) -> None:
    written = writers.redwood(tmp_path / "room")
    writers.rgb(written.root / "depth" / "00002.png", np.zeros((6, 8, 3), np.uint8))
    with pytest.raises(DatasetFormatError, match=r"00002\.png: depth must be a single-channel 16-bit image"):
        RedwoodSource(written.root)[2]


def test_corrupt_zlib_depth_in_sens(tmp_path: Path, writers) -> None:
    path = tmp_path / "s.sens"
    writers.sens(path, invalid=())
    data = bytearray(path.read_bytes())
    first = zlib.compress(np.zeros(1, "<u2").tobytes())[:2]  # the zlib header starts every depth payload
    index = data.rfind(first)
    data[index + 2 : index + 12] = b"\xff" * 10
    path.write_bytes(bytes(data))
    source = ScanNetSensSource(path)
    with pytest.raises(DatasetFormatError, match=r"s\.sens: frame 3: corrupt zlib depth"):
        source[3]


# --- non-rigid poses -----------------------------------------------------------------------------------------


def test_non_rigid_pose_file(tmp_path: Path, writers) -> None:
    written = writers.sevenscenes(tmp_path / "s")
    writers.matrix(written.root / "seq-01" / "frame-000001.pose.txt", np.diag([2.0, 2.0, 2.0, 1.0]))
    source = SevenScenesSource(written.root)
    source[0]
    with pytest.raises(DatasetFormatError, match=r"frame-000001\.pose\.txt: pose is not a rigid transform"):
        source[1]


def test_non_rigid_trajectory_log_entry(tmp_path: Path, writers) -> None:
    written = writers.redwood(tmp_path / "room")
    log = written.root / "trajectory.log"
    lines = log.read_text().splitlines()
    lines[6] = "1.0 0.3 0.0 0.0"  # entry 1, first row: sheared
    log.write_text("\n".join(lines) + "\n")
    with pytest.raises(
        DatasetFormatError, match=r"trajectory\.log: pose of entry 1 \(line 6\) is not a rigid"
    ):
        RedwoodSource(written.root)


def test_non_rigid_scannet_pose(tmp_path: Path, writers) -> None:
    written = writers.scannet_export(tmp_path / "scene")
    writers.matrix(written.root / "pose" / "2.txt", np.vstack([np.eye(4)[:3], [0.0, 0.0, 1.0, 1.0]]))
    with pytest.raises(DatasetFormatError, match=r"2\.txt: pose is not a rigid transform: bottom row"):
        ScanNetExportSource(written.root)


# --- mismatched counts -------------------------------------------------------------------------------------


def test_trajectory_log_shorter_than_depth_folder(tmp_path: Path, writers) -> None:
    written = writers.redwood(tmp_path / "room")
    writers.png16(written.root / "depth" / "00004.png", np.ones((6, 8), np.uint16))
    writers.rgb(written.root / "image" / "00004.png", np.zeros((6, 8, 3), np.uint8))
    with pytest.raises(DatasetFormatError, match=r"trajectory\.log: 4 trajectory entries but 5 depth images"):
        RedwoodSource(written.root)


def test_colour_and_depth_counts_differ(tmp_path: Path, writers) -> None:
    written = writers.redwood(tmp_path / "room")
    (written.root / "image" / "00003.png").unlink()
    with pytest.raises(DatasetFormatError, match=r"image: 3 colour images but 4 depth images"):
        RedwoodSource(written.root)


def test_extra_pose_files(tmp_path: Path, writers) -> None:
    written = writers.scannet_export(tmp_path / "scene")
    writers.matrix(written.root / "pose" / "9.txt", np.eye(4))
    with pytest.raises(DatasetFormatError, match=r"pose: 5 pose files but 4 depth images"):
        ScanNetExportSource(written.root)


# --- malformed lines ---------------------------------------------------------------------------------------


def test_malformed_tum_lines(tmp_path: Path, writers) -> None:
    written = writers.tum(tmp_path)
    gt = written.root / "groundtruth.txt"
    gt.write_text(gt.read_text() + "1000.9 1 2 3\n")
    with pytest.raises(DatasetFormatError, match=r"groundtruth\.txt: line \d+: expected 8 columns"):
        TUMSource(written.root)
    written = writers.tum(tmp_path / "again")
    depth = written.root / "depth.txt"
    depth.write_text(depth.read_text() + "not-a-time depth/x.png\n")
    with pytest.raises(DatasetFormatError, match=r"depth\.txt: line 8: expected numbers"):
        TUMSource(written.root)


def test_malformed_arkit_lines(tmp_path: Path, writers) -> None:
    written = writers.arkit(tmp_path)
    traj = written.root / "41069021_frames" / "lowres_wide.traj"
    traj.write_text(traj.read_text() + "6846.0 0.1 0.2\n")
    with pytest.raises(DatasetFormatError, match=r"lowres_wide\.traj: line 5: expected 7 numbers"):
        ARKitScenesSource(written.root)
    written = writers.arkit(tmp_path / "again")
    pincam = written.root / "41069021_frames" / "lowres_wide_intrinsics" / "41069021_6845.234.pincam"
    pincam.write_text("256 192 211.9\n")
    with pytest.raises(DatasetFormatError, match=r"6845\.234\.pincam: expected 6 numbers"):
        ARKitScenesSource(written.root)[0]


def test_malformed_matrix_file(tmp_path: Path, writers) -> None:
    written = writers.sevenscenes(tmp_path / "s")
    (written.root / "camera-intrinsics.txt").write_text("570 0 320\n0 570\n0 0 1\n")
    with pytest.raises(DatasetFormatError, match=r"camera-intrinsics\.txt: expected a 3 x 3 matrix"):
        SevenScenesSource(written.root)
