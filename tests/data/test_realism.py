"""Frame statistics of model.data.realism on inputs with known answers, and `placerec dataset realism`."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from PIL import Image
from typer.testing import CliRunner

from model.data.realism import SequenceSample, measure_frame, motion, summarise, up_axis
from model.geometry.frame import Intrinsics

K = Intrinsics(262.5, 262.5, 159.5, 119.5)  # a Kinect at 320 x 240
H, W = 240, 320


def _plane(z0: float, slope: float = 0.0) -> np.ndarray:
    """Depth [H x W] of the plane z = z0 + slope * x (camera frame), solved per pixel ray."""
    u = (np.arange(W) - K.cx) / K.fx
    z = z0 / (1.0 - slope * u)
    return np.broadcast_to(z[None, :], (H, W)).astype(np.float64)


def _noise_at(figures: dict, depth: float) -> float:
    noise = figures["depth"]["noise_mm_by_range"]
    k = int(np.digitize(depth, noise["bins_m"]) - 1)
    return noise["median"][k]


def _summary(depth: np.ndarray, color: np.ndarray | None = None) -> dict:
    m = measure_frame(depth.astype(np.float32), color, K)
    pose = np.eye(4)
    return summarise([SequenceSample([m, m], [pose, pose])])


def test_a_plane_with_known_axial_noise_gives_that_noise() -> None:
    rng = np.random.default_rng(0)
    for slope, sigma in ((0.0, 0.005), (0.8, 0.004)):  # head-on, and about 39 degrees of incidence
        depth = _plane(2.2, slope) + rng.normal(0.0, sigma, (H, W))
        figures = _summary(depth)
        centre = float(np.median(depth))
        measured = _noise_at(figures, centre) / 1000.0
        assert abs(measured - sigma) < 0.12 * sigma, (slope, measured, sigma)
    assert figures["depth"]["missing_fraction"] == 0.0


def test_holes_at_depth_edges_count_as_edge_holes_and_others_elsewhere() -> None:
    depth = np.full((H, W), 3.0)
    depth[:, 160:] = 1.0  # a near box on the right half
    depth[60:180, 158:160] = 0.0  # a 2-pixel shadow on the far side of its edge
    depth[100:110, 40:50] = 0.0  # a hole in the middle of the wall
    m = measure_frame(depth.astype(np.float32), None, K)
    assert m.missing == 120 * 2 + 100
    assert m.cause_counts["edge"] == 240
    assert m.cause_counts["interior"] == 100
    assert sum(m.cause_counts.values()) == m.missing


def test_border_and_dark_holes_are_told_apart() -> None:
    depth = np.full((H, W), 2.0)
    colour = np.full((H, W, 3), 128, dtype=np.uint8)
    colour[50:90, 50:90] = 5  # a black patch that loses its depth
    depth[50:90, 50:90] = 0.0
    depth[:, :3] = 0.0  # the registration border
    figures = _summary(depth, colour)
    d = figures["depth"]
    assert d["missing_fraction"] == (40 * 40 + 3 * H) / (H * W)
    assert d["missing_by_cause"]["dark"] == 40 * 40 / (40 * 40 + 3 * H)
    assert d["missing_by_cause"]["border"] == 3 * H / (40 * 40 + 3 * H)
    assert d["missing_rate_on"]["dark"] == 1.0
    assert d["missing_rate_on"]["interior"] == 0.0


def test_motion_speeds_from_poses() -> None:
    a = np.stack([np.eye(4)] * 3)
    b = a.copy()
    b[:, 0, 3] = 0.1
    c, s = math.cos(math.radians(10.0)), math.sin(math.radians(10.0))
    b[:, :3, :3] = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
    m = motion(a, b, np.full(3, 0.5))
    np.testing.assert_allclose(m["speed_m_s"], 0.2)
    np.testing.assert_allclose(m["turn_deg_s"], 20.0)


def test_up_axis_follows_the_floor_not_the_tilted_cameras() -> None:
    # Cameras pitched down 25 degrees (their -y leans forward) over a floor whose normal is world +z.
    poses = []
    for yaw in np.radians([0.0, 20.0, 40.0]):
        pitch = math.radians(-25.0)
        forward = np.array(
            [math.cos(pitch) * math.cos(yaw), math.cos(pitch) * math.sin(yaw), math.sin(pitch)]
        )
        right = np.cross(forward, [0.0, 0.0, 1.0])
        right /= np.linalg.norm(right)
        down = np.cross(forward, right)
        pose = np.eye(4)
        pose[:3, :3] = np.stack([right, down, forward], axis=1)
        poses.append(pose)
    rng = np.random.default_rng(1)
    floor = np.array([0.0, 0.0, 1.0]) + rng.normal(0, 0.01, (200, 3))
    walls = np.array([1.0, 0.0, 0.0]) + rng.normal(0, 0.01, (300, 3))
    up = up_axis(np.stack(poses), np.concatenate([floor, walls]))
    assert math.degrees(math.acos(min(1.0, up @ [0.0, 0.0, 1.0]))) < 2.0


def _write_sevenscenes(root: Path, frames: int = 4) -> Path:
    """A tiny 7-Scenes folder: a room corner seen from a camera sliding along x."""
    seq = root / "seq-01"
    seq.mkdir(parents=True)
    (root / "camera-intrinsics.txt").write_text("525 0 319.5\n0 525 239.5\n0 0 1\n")
    rng = np.random.default_rng(2)
    for i in range(frames):
        depth = np.full((480, 640), 2500, dtype=np.uint16)
        depth[:, 400:] = 1500 + (np.arange(240) * 3)[None, :].astype(np.uint16)
        depth[:, :6] = 0
        colour = rng.integers(60, 200, (480, 640, 3), dtype=np.uint8)
        Image.fromarray(depth).save(seq / f"frame-{i:06d}.depth.png")
        Image.fromarray(colour).save(seq / f"frame-{i:06d}.color.png")
        pose = np.eye(4)
        pose[0, 3] = 0.05 * i
        np.savetxt(seq / f"frame-{i:06d}.pose.txt", pose)
    return root


@pytest.mark.slow
def test_cli_writes_the_report_and_small_pngs(tmp_path: Path) -> None:
    from service.cli.app import app

    real = _write_sevenscenes(tmp_path / "corner")
    out = tmp_path / "out"
    rendered = _write_sevenscenes(tmp_path / "rendered", frames=2)
    args = ["dataset", "realism", "--real", f"7scenes:{real}", "--photoreal", f"7scenes:{rendered}"]
    args += ["--synthetic-scenes", "1"]
    args += ["--synthetic-frames", "2", "--frames", "3", "--seed", "1", "--out", str(out)]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.output
    report = json.loads((out / "realism.json").read_text())
    corner = report["real"][f"7scenes:{real.name}"]
    assert corner["frames"] == 3
    assert 0.009 < corner["depth"]["missing_fraction"] < 0.011  # the 6-column border of 640
    assert corner["depth"]["missing_by_cause"]["border"] == 1.0
    assert corner["camera"]["speed_m_s"]["p50"] != corner["camera"]["speed_m_s"]["p50"]  # NaN: no timestamps
    assert report["synthetic"]["frames"] == 2
    assert list(report["photoreal"]) == ["7scenes:rendered"]  # measured, but not in the real range
    assert list(report["comparison"][0]["real"]) == [f"7scenes:{real.name}"]
    labels = {row["figure"] for row in report["comparison"]}
    assert "missing fraction" in labels and "noise at 2.0-2.5 m (mm)" in labels
    pngs = sorted(p.name for p in out.glob("*.png"))
    assert pngs == ["camera.png", "colour_geometry.png", "missing_depth.png", "noise_vs_range.png"]
    assert all((out / p).stat().st_size < 300_000 for p in pngs)
    # The report as 'before': drawn beside the new synthetic figures.
    again = CliRunner().invoke(
        app, [*args[:-1], str(tmp_path / "out2"), "--before", str(out / "realism.json")]
    )
    assert again.exit_code == 0, again.output
    assert json.loads((tmp_path / "out2" / "realism.json").read_text())["synthetic_before"]["frames"] == 2


def test_cli_rejects_a_malformed_real_option(tmp_path: Path) -> None:
    from service.cli.app import app

    result = CliRunner().invoke(app, ["dataset", "realism", "--real", "no-colon", "--out", str(tmp_path)])
    assert result.exit_code == 2
    assert "SOURCE:PATH" in result.output
