"""Reader, intrinsics, depth scale and pose convention checked together on the real sequences.

Frame A's depth is back-projected with A's intrinsics, moved into B's camera with inv(pose_B) @ pose_A and
projected with B's intrinsics. Where several points land on one pixel of B, the nearest one counts (a
z-buffer: points hidden behind a surface in B say nothing about B's depth). The measured quantity is the
fraction of the B pixels that receive a point and have valid depth in B whose depth agrees within 5 cm.

Depth beyond 4 m is left out, in A and in B: structured-light sensors (Kinect v1, Xtion) quantise depth
in steps of several centimetres there, so a 5 cm test would measure the sensor rather than the reader
(3DMatch lounge, frames 0/1: 0.79 with all depths, 0.96 within 4 m; the other sequences barely change).

The pairs are 10 frames apart where the sequence allows it. fr1/xyz_first10 has 10 frames: 0 and 8 are
used (0 and 9 measure 0.80, at the threshold). The 7-Scenes extract's frames 0, 1, 2 barely move (1.5 cm),
so a wide-baseline pair (0 vs 116) checks that the pose is what makes the views agree. A pose convention
error (world->camera read as camera->world) drops the fraction far below the threshold (negative control).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from model.data.sources import open_source
from model.geometry.frame import RGBDFrame
from model.geometry.pose import rigid_inverse
from model.geometry.rgbd import depth_to_metres, depth_to_points

pytestmark = pytest.mark.data

TOLERANCE_M = 0.05
MAX_RANGE_M = 4.0
MIN_FRACTION = 0.8

# (source, folder under shared data, frame index A, frame index B)
PAIRS = [
    ("tum", "tum/rgbd_dataset_freiburg1_rpy", 0, 10),
    ("tum", "tum/rgbd_dataset_freiburg1_rpy", 180, 190),
    ("tum", "tum/rgbd_dataset_freiburg1_rpy", 360, 370),
    ("tum", "tum/rgbd_dataset_freiburg1_xyz_first10", 0, 8),
    ("tum", "tum/rgbd_dataset_freiburg3_cabinet_keyframes", 6, 16),
    ("tum", "tum/rgbd_dataset_freiburg3_cabinet_keyframes", 39, 49),
    ("redwood", "icl_nuim/livingroom1_clean_micro", 0, 10),
    ("redwood", "icl_nuim/livingroom1_clean_micro", 100, 110),
    ("redwood", "icl_nuim/livingroom1_clean_micro", 200, 210),
    ("7scenes", "7scenes_layout/3dmatch_lounge", 0, 2),
    ("7scenes", "7scenes_layout/3dmatch_lounge", 0, 1),
]


def depth_agreement(
    a: RGBDFrame, b: RGBDFrame, tolerance: float = TOLERANCE_M, max_range: float = MAX_RANGE_M
) -> tuple[float, int]:
    """(fraction of B's hit pixels whose depth agrees with A's projected depth, number of such pixels)."""
    points = depth_to_points(a.depth, a.depth_scale, a.intrinsics, max_range=max_range).xyz.astype(np.float64)
    a_to_b = rigid_inverse(b.pose) @ a.pose
    p = points @ a_to_b[:3, :3].T + a_to_b[:3, 3]
    p = p[p[:, 2] > 1e-6]
    k = b.intrinsics
    u = np.rint(k.fx * p[:, 0] / p[:, 2] + k.cx).astype(np.int64)
    v = np.rint(k.fy * p[:, 1] / p[:, 2] + k.cy).astype(np.int64)
    height, width = b.depth.shape
    inside = (u >= 0) & (u < width) & (v >= 0) & (v < height)
    zbuffer = np.full(height * width, np.inf)
    np.minimum.at(zbuffer, v[inside] * width + u[inside], p[inside, 2])
    depth_b = depth_to_metres(b.depth, b.depth_scale).reshape(-1)
    hit = np.isfinite(zbuffer) & (depth_b > 0) & (depth_b <= max_range)
    count = int(hit.sum())
    if count == 0:
        return 0.0, 0
    return float(np.mean(np.abs(zbuffer[hit] - depth_b[hit]) < tolerance)), count


def _pair(shared_data: Path, source: str, folder: str, a: int, b: int) -> tuple[RGBDFrame, RGBDFrame]:
    frames = open_source(source, shared_data / folder, load_color=False)
    return frames[a], frames[b]


@pytest.mark.parametrize(
    ("source", "folder", "a", "b"), PAIRS, ids=[f"{f.split('/')[-1]}-{a}-{b}" for _, f, a, b in PAIRS]
)
def test_depth_of_one_frame_lands_on_the_depth_of_another(
    shared_data: Path, source: str, folder: str, a: int, b: int, record_property
) -> None:
    frame_a, frame_b = _pair(shared_data, source, folder, a, b)
    fraction, count = depth_agreement(frame_a, frame_b)
    record_property("agreement", round(fraction, 4))
    print(f"{folder} {frame_a.frame_id} -> {frame_b.frame_id}: {fraction:.3f} of {count} pixels within 5 cm")
    assert count > 10_000, "too few pixels overlap to say anything"
    assert fraction >= MIN_FRACTION


@pytest.mark.parametrize(
    ("source", "folder", "a", "b"),
    [
        ("tum", "tum/rgbd_dataset_freiburg1_rpy", 0, 10),
        ("tum", "tum/rgbd_dataset_freiburg3_cabinet_keyframes", 39, 49),
        ("redwood", "icl_nuim/livingroom1_clean_micro", 0, 10),
    ],
)
def test_the_inverse_pose_convention_would_fail(
    shared_data: Path, source: str, folder: str, a: int, b: int
) -> None:
    frame_a, frame_b = _pair(shared_data, source, folder, a, b)
    wrong_a = dataclasses.replace(frame_a, pose=rigid_inverse(frame_a.pose))
    wrong_b = dataclasses.replace(frame_b, pose=rigid_inverse(frame_b.pose))
    assert depth_agreement(frame_a, frame_b)[0] >= MIN_FRACTION
    assert depth_agreement(wrong_a, wrong_b)[0] < 0.5


def test_sevenscenes_wide_baseline_agrees_only_with_the_poses(shared_data: Path) -> None:
    frames = open_source("7scenes", shared_data / "7scenes_layout/3dmatch_lounge", load_color=False)
    a, b = frames[0], frames[frames.frame_ids.index("frame-000116")]
    with_poses, count = depth_agreement(a, b)
    without, _ = depth_agreement(dataclasses.replace(a, pose=b.pose), b)
    print(f"3dmatch_lounge frame-000000 -> frame-000116: {with_poses:.3f} with poses, {without:.3f} without")
    assert count > 10_000
    assert with_poses > 0.5 and without < 0.2
