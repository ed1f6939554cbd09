"""Poses as real ground truth has them: near-rigid rotations are projected onto SO(3), not refused.

Original 7-Scenes pose files have det R 0.9995-0.9999; TUM quaternions printed with 4 decimals are not
unit. Every reader stores the projected (exactly rigid) pose; a pose beyond NEAR_RIGID_TOLERANCE is
still a format error naming the file and the measured error.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from model.data.errors import DatasetFormatError
from model.data.sources.redwood import RedwoodSource
from model.data.sources.scannet import open_scannet
from model.data.sources.sevenscenes import SevenScenesSource
from model.data.sources.tum import TUMSource
from model.geometry.errors import InvalidPoseError
from model.geometry.pose import NEAR_RIGID_TOLERANCE, is_rigid, make_pose, project_rigid

# The cube root of the determinant real 7-Scenes files show at their worst (0.9995).
_SHRINK = 0.9995 ** (1.0 / 3.0)


def _near_rigid(pose: np.ndarray, factor: float = _SHRINK) -> np.ndarray:
    out = pose.copy()
    out[:3, :3] *= factor
    return out


def _assert_projected(got: np.ndarray, truth: np.ndarray) -> None:
    assert is_rigid(got, tol=1e-12), got
    assert np.allclose(got, truth, atol=1e-9)


def test_project_rigid_returns_the_nearest_rotation_and_the_correction(writers) -> None:
    truth = writers.pose_of(2)
    given = _near_rigid(truth)
    assert abs(np.linalg.det(given[:3, :3]) - 0.9995) < 1e-9
    projected, correction = project_rigid(given)
    _assert_projected(projected, truth)
    assert correction == pytest.approx(float(np.abs(given - truth).max()), rel=1e-9)
    assert project_rigid(truth)[1] < 1e-12


@pytest.mark.parametrize(
    ("matrix", "measured"),
    [
        (make_pose(1.01 * np.eye(3), np.zeros(3)), "determinant is 1.0303"),
        (make_pose(np.array([[1.0, 0.02, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]), np.zeros(3)), "0.02"),
    ],
)
def test_project_rigid_refuses_beyond_the_tolerance_with_the_measured_error(
    matrix: np.ndarray, measured: str
) -> None:
    with pytest.raises(InvalidPoseError, match=measured) as info:
        project_rigid(matrix, name="frame 7 pose")
    assert "frame 7 pose" in str(info.value)
    assert NEAR_RIGID_TOLERANCE == 1e-2


def _rewrite_poses(files: dict[Path, np.ndarray], writers, factor: float = _SHRINK) -> None:
    for path, pose in files.items():
        writers.matrix(path, _near_rigid(pose, factor))


def test_sevenscenes_original_determinants_are_projected(tmp_path: Path, writers) -> None:
    written = writers.sevenscenes(tmp_path / "scene")
    seq = written.root / "seq-01"
    _rewrite_poses({seq / f"{fid}.pose.txt": written.poses[fid] for fid in written.ids}, writers)
    for frame in SevenScenesSource(written.root):
        _assert_projected(frame.pose, written.poses[frame.frame_id])


def test_sevenscenes_pose_beyond_the_tolerance_names_file_and_error(tmp_path: Path, writers) -> None:
    written = writers.sevenscenes(tmp_path / "scene")
    bad = written.root / "seq-01" / "frame-000001.pose.txt"
    writers.matrix(bad, _near_rigid(written.poses["frame-000001"], 1.02))
    with pytest.raises(DatasetFormatError, match="determinant is 1.06") as info:
        SevenScenesSource(written.root)[1]
    assert "frame-000001.pose.txt" in str(info.value)


def test_scannet_export_and_redwood_poses_are_projected(tmp_path: Path, writers) -> None:
    scannet = writers.scannet_export(tmp_path / "scene0000_00")
    _rewrite_poses({scannet.root / "pose" / f"{fid}.txt": scannet.poses[fid] for fid in scannet.ids}, writers)
    for frame in open_scannet(scannet.root):
        _assert_projected(frame.pose, scannet.poses[frame.frame_id])
    redwood = writers.redwood(tmp_path / "livingroom")
    log = redwood.root / "trajectory.log"
    lines = log.read_text().splitlines()
    for k, fid in enumerate(redwood.ids):  # rows 1-3 of each 5-line entry hold the rotation
        pose = _near_rigid(redwood.poses[fid])
        for r in range(4):
            lines[5 * k + 1 + r] = " ".join(f"{v:.12g}" for v in pose[r])
    log.write_text("\n".join(lines) + "\n")
    for frame in RedwoodSource(redwood.root):
        _assert_projected(frame.pose, redwood.poses[frame.frame_id])


def test_scannet_sens_poses_are_projected(tmp_path: Path, writers) -> None:
    written = writers.sens(tmp_path / "scene0000_00.sens", rotation_scale=_SHRINK)
    for frame in open_scannet(written.root):
        assert is_rigid(frame.pose, tol=1e-12)
        assert np.allclose(frame.pose, writers.pose_of(int(frame.frame_id)), atol=1e-6)  # float32 file


@pytest.mark.data
def test_tum_four_decimal_quaternions_give_rigid_poses(shared_data: Path) -> None:
    source = TUMSource(shared_data / "tum" / "rgbd_dataset_freiburg3_cabinet_keyframes")
    for frame in [source[0], source[len(source) // 2], source[len(source) - 1]]:
        assert is_rigid(frame.pose, tol=1e-12)
