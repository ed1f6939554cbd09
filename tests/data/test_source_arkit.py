"""ARKitScenes reader on a scene written in the 3DOD release's layout."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from model.data.sources.arkit import ARKitOptions, ARKitScenesSource, read_traj


def test_scene_folder_and_frames_folder_both_open(tmp_path: Path, writers) -> None:
    written = writers.arkit(tmp_path)
    by_scene = ARKitScenesSource(written.root)
    by_frames = ARKitScenesSource(written.root / "41069021_frames")
    assert by_scene.name == by_frames.name == "41069021"
    assert by_scene.frame_ids == by_frames.frame_ids == written.ids


def test_frames_poses_intrinsics_are_returned_exactly(tmp_path: Path, writers) -> None:
    written = writers.arkit(tmp_path)
    source = ARKitScenesSource(written.root)
    # frame 0: exact key (traj 6845.23412 -> "6845.234"); frame 1: 3 ms off; frame 2: 11 ms off -> dropped;
    # frame 3: the .pincam is named 1 ms later.
    assert source.frame_ids == ["41069021_6845.234", "41069021_6845.317", "41069021_6845.484"]
    assert source.dropped_without_pose == ["41069021_6845.401"] and source.dropped_without_intrinsics == []
    for frame in source:
        assert frame.depth_scale == 1000.0
        assert np.array_equal(frame.depth, written.depths[frame.frame_id])
        assert np.array_equal(frame.color, written.colors[frame.frame_id])
        assert np.allclose(frame.pose, written.poses[frame.frame_id], atol=1e-9)  # camera->world
        assert frame.intrinsics == written.intrinsics
        assert frame.timestamp == pytest.approx(float(frame.frame_id.split("_")[1]))


def test_trajectory_is_world_to_camera_inverted(tmp_path: Path, writers) -> None:
    written = writers.arkit(tmp_path)
    by_key, times, poses = read_traj(written.root / "41069021_frames" / "lowres_wide.traj")
    assert sorted(by_key) == ["6845.234", "6845.320", "6845.390", "6845.484"]
    assert np.allclose(poses[0], writers.pose_of(0), atol=1e-9)
    camera_centre = poses[0][:3, 3]
    assert np.allclose(camera_centre, writers.pose_of(0)[:3, 3])


def test_intrinsics_are_rescaled_when_depth_size_differs(tmp_path: Path, writers) -> None:
    written = writers.arkit(tmp_path)
    pincam = written.root / "41069021_frames" / "lowres_wide_intrinsics" / "41069021_6845.234.pincam"
    pincam.write_text("16 12 423.8 424.2 7.7 5.3\n")  # calibrated at twice the depth resolution
    frame = ARKitScenesSource(written.root)[0]
    assert frame.intrinsics.fx == pytest.approx(211.9) and frame.intrinsics.cx == pytest.approx(3.6)


def test_missing_intrinsics_drop_the_frame_and_tolerance_is_an_option(tmp_path: Path, writers) -> None:
    written = writers.arkit(tmp_path)
    strict = ARKitScenesSource(
        written.root, ARKitOptions(intrinsics_dt=(0.0,), max_pose_dt=0.002, load_color=False)
    )
    assert strict.dropped_without_intrinsics == ["41069021_6845.484"]
    assert strict.dropped_without_pose == ["41069021_6845.317", "41069021_6845.401"]
    assert strict.frame_ids == ["41069021_6845.234"] and strict[0].color is None
