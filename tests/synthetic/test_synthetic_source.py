"""SyntheticSource and synthetic_scenes: frames, determinism, camera paths, geometry consistency, variants."""

from __future__ import annotations

import hashlib
import math
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from model.data.sources.source import FrameSource
from model.data.synthetic import SyntheticConfig, SyntheticSource, build_scene, synthetic_scenes
from model.data.synthetic.freespace import MIN_OBSTACLE_TOP
from model.data.synthetic.layout import Layout
from model.data.synthetic.scene import Scene, variant_kind
from model.geometry.frame import RGBDFrame
from model.geometry.pose import is_rigid, rigid_inverse
from model.geometry.rgbd import depth_to_points

ROOT = Path(__file__).resolve().parents[2]
TINY = SyntheticConfig(scene_index=2, seed=5, width=64, height=48, frames=20)


def test_frames_look_like_a_dataset_reader(small_source: SyntheticSource) -> None:
    assert isinstance(small_source, FrameSource)
    assert len(small_source) == 120 and small_source.frame_ids[:2] == ["000000", "000001"]
    assert small_source.name == "synth_0001"
    frame = next(iter(small_source))
    assert isinstance(frame, RGBDFrame)
    assert (
        frame.frame_id == "000000"
        and frame.timestamp == 0.0
        and small_source[5].timestamp == pytest.approx(0.5)
    )
    assert frame.depth.dtype == np.uint16 and frame.depth.shape == (120, 160) and frame.depth_scale == 1000.0
    assert frame.color is not None and frame.color.dtype == np.uint8 and frame.color.shape == (120, 160, 3)
    assert frame.intrinsics.fx == pytest.approx(131.25) and frame.intrinsics.cx == pytest.approx(79.5)
    assert frame.pose is not None and frame.pose.dtype == np.float64 and is_rigid(frame.pose)
    assert (frame.depth > 0).mean() > 0.5 and frame.color.std() > 5  # it sees a textured room


@pytest.mark.slow
def test_same_config_gives_identical_frames_and_another_seed_other_frames() -> None:
    a, b = SyntheticSource(TINY), SyntheticSource(TINY)
    other = SyntheticSource(SyntheticConfig(scene_index=2, seed=6, width=64, height=48, frames=20))
    for index in (0, 13):
        fa, fb = a[index], b[index]
        assert fa.depth.tobytes() == fb.depth.tobytes() and fa.color.tobytes() == fb.color.tobytes()
        np.testing.assert_array_equal(fa.pose, fb.pose)
        assert fa.depth.tobytes() != other[index].depth.tobytes()
    assert a[3].depth.tobytes() != a[4].depth.tobytes()


def _frame_digest(cfg: SyntheticConfig, index: int) -> str:
    frame = SyntheticSource(cfg)[index]
    return hashlib.sha256(frame.depth.tobytes() + frame.color.tobytes() + frame.pose.tobytes()).hexdigest()


@pytest.mark.slow
def test_frames_are_byte_identical_across_processes() -> None:
    code = (
        "from model.data.synthetic import SyntheticConfig, SyntheticSource; import hashlib\n"
        "f = SyntheticSource(SyntheticConfig(scene_index=2, seed=5, width=64, height=48, frames=20))[7]\n"
        "print(hashlib.sha256(f.depth.tobytes() + f.color.tobytes() + f.pose.tobytes()).hexdigest())\n"
    )
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, check=True)
    assert out.stdout.strip() == _frame_digest(TINY, 7)


# -- camera paths ------------------------------------------------------------------------------------


def _wall_segments(layout: Layout) -> np.ndarray:
    """[S x 4] (x0, y0, x1, y1) of every wall face in the plan: room sides minus door openings, door jambs."""
    segments = []
    for room in layout.rooms:
        r = room.rect
        openings: dict[int, list[tuple[float, float]]] = {0: [], 1: [], 2: [], 3: []}
        for door in layout.doors:
            side = 2 * door.axis + (1 if door.room_a == room.index else 0)
            if room.index in (door.room_a, door.room_b):
                d = door.rect
                openings[side].append((d.y0, d.y1) if door.axis == 0 else (d.x0, d.x1))
        for side, (lo, hi) in enumerate([(r.y0, r.y1), (r.y0, r.y1), (r.x0, r.x1), (r.x0, r.x1)]):
            cuts = sorted(openings[side])
            start = lo
            for a, b in [*cuts, (hi, hi)]:
                if a > start:
                    fixed = (r.x0, r.x1, r.x0, r.x1)[side] if side < 2 else (r.y0, r.y1, r.y0, r.y1)[side]
                    segments.append((fixed, start, fixed, a) if side < 2 else (start, fixed, a, fixed))
                start = b
    for door in layout.doors:
        d = door.rect
        if door.axis == 0:
            segments += [(d.x0, d.y0, d.x1, d.y0), (d.x0, d.y1, d.x1, d.y1)]
        else:
            segments += [(d.x0, d.y0, d.x0, d.y1), (d.x1, d.y0, d.x1, d.y1)]
    return np.array(segments)


def _distance_to_walls(layout: Layout, xy: np.ndarray) -> np.ndarray:
    seg = _wall_segments(layout)
    a, b = seg[None, :, :2], seg[None, :, 2:]
    p = xy[:, None, :]
    ab = b - a
    t = np.clip(((p - a) * ab).sum(-1) / np.maximum((ab * ab).sum(-1), 1e-12), 0.0, 1.0)
    return np.linalg.norm(p - (a + t[..., None] * ab), axis=-1).min(axis=1)


def _distance_to_furniture(scene: Scene, xy: np.ndarray) -> np.ndarray:
    prims = scene.prims
    out = np.full(len(xy), np.inf)
    for k in range(len(prims.box_yaw)):
        if prims.box_centre[k, 2] + prims.box_half[k, 2] < MIN_OBSTACLE_TOP:
            continue  # rugs are walked on
        c, s = math.cos(prims.box_yaw[k]), math.sin(prims.box_yaw[k])
        w = xy - prims.box_centre[k, :2]
        local = np.stack([c * w[:, 0] + s * w[:, 1], -s * w[:, 0] + c * w[:, 1]], axis=1)
        out = np.minimum(out, np.linalg.norm(np.maximum(np.abs(local) - prims.box_half[k, :2], 0.0), axis=1))
    for k in range(len(prims.cyl_radius)):
        out = np.minimum(
            out, np.maximum(np.linalg.norm(xy - prims.cyl_centre[k], axis=1) - prims.cyl_radius[k], 0.0)
        )
    return out


@pytest.mark.parametrize("index", [0, 1, 3])
def test_cameras_are_rigid_at_head_height_inside_the_plan_and_clear_of_walls_and_furniture(
    index: int,
) -> None:
    source = SyntheticSource(SyntheticConfig(scene_index=index, seed=3, frames=200))
    poses, scene = source.poses, source.scene
    assert poses.shape == (200, 4, 4) and all(is_rigid(p) for p in poses)
    xyz = poses[:, :3, 3]
    assert all(scene.layout.cell_at(x, y) >= 0 for x, y in xyz[:, :2])
    assert 1.2 <= xyz[:, 2].min() and xyz[:, 2].max() <= 1.7
    assert _distance_to_walls(scene.layout, xyz[:, :2]).min() > 0.3
    assert _distance_to_furniture(scene, xyz[:, :2]).min() > 0.3
    # The image x axis stays near horizontal (hand-held, small roll) and y points down.
    assert np.abs(poses[:, 2, 0]).max() < 0.1 and (poses[:, 2, 1] < 0).all()


def test_the_tour_walks_through_several_rooms_and_revisits_a_place(small_source: SyntheticSource) -> None:
    poses = small_source.poses
    rooms = {
        small_source.scene.layout.cell_room[small_source.scene.layout.cell_at(x, y)]
        for x, y in poses[:, :2, 3]
    }
    assert len(rooms) >= 3
    assert len(small_source.trajectory.room_visits) > len(set(small_source.trajectory.room_visits))
    xy = poses[:, :2, 3]
    heading = np.arctan2(poses[:, 1, 2], poses[:, 0, 2])
    n = len(poses)
    near = np.linalg.norm(xy[:, None] - xy[None], axis=-1) < 0.5
    alike = np.abs((heading[:, None] - heading[None] + np.pi) % (2 * np.pi) - np.pi) < math.radians(30)
    apart = np.abs(np.arange(n)[:, None] - np.arange(n)[None]) > n // 4
    assert (near & alike & apart).any()


def test_depth_of_one_frame_reprojects_onto_the_depth_of_another(small_source: SyntheticSource) -> None:
    """Back-project frame A, move the points to camera B with the poses, project with the intrinsics:
    where B sees the same surface its depth must agree. Fails for a wrong pose convention or intrinsics."""
    poses = small_source.poses
    # Consecutive frames that overlap: turned by under 25 degrees; three of them spread over the tour.
    turn = np.degrees(
        np.arccos(np.clip(np.einsum("ij,ij->i", poses[:-1, :3, 2], poses[1:, :3, 2]), -1.0, 1.0))
    )
    candidates = np.flatnonzero(turn < 25.0)
    assert len(candidates) >= 3
    for a in candidates[np.linspace(0, len(candidates) - 1, 3).astype(int)].tolist():
        b = a + 1
        fa, fb = small_source[a], small_source[b]
        k = fb.intrinsics
        points = depth_to_points(fa.depth, fa.depth_scale, fa.intrinsics)
        world = points.xyz.astype(np.float64) @ fa.pose[:3, :3].T + fa.pose[:3, 3]
        cam = world @ rigid_inverse(fb.pose)[:3, :3].T + rigid_inverse(fb.pose)[:3, 3]
        z = cam[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            u = np.rint(k.fx * cam[:, 0] / z + k.cx)
            v = np.rint(k.fy * cam[:, 1] / z + k.cy)
        inside = (z > 0.1) & (u >= 0) & (u < fb.depth.shape[1]) & (v >= 0) & (v < fb.depth.shape[0])
        depth_b = fb.depth[v[inside].astype(int), u[inside].astype(int)] / fb.depth_scale
        seen = depth_b > 0
        error = np.abs(z[inside][seen] - depth_b[seen])
        assert inside.mean() > 0.3, (a, b)
        assert np.median(error) < 0.01, (
            a,
            b,
            np.median(error),
        )  # nearest-pixel sampling; a wrong convention gives > 3 cm
        assert (error < 0.01 + 0.01 * z[inside][seen]).mean() > 0.8, (a, b)


# -- similar scenes and repeated furniture ----------------------------------------------------------


def _find_variant(kind: str, seed: int = 3) -> tuple[int, int]:
    for index in range(40):
        for variant in (1, 2):
            if variant_kind(seed, index, variant) == kind:
                return index, variant
    raise AssertionError(f"no {kind} variant in the first 40 scenes")


def test_variants_share_the_layout_and_differ_in_furniture_or_lighting() -> None:
    index, variant = _find_variant("rearranged")
    base, moved = build_scene(3, index), build_scene(3, index, variant)
    assert moved.name == base.name + "_" + "abcdefgh"[variant]
    np.testing.assert_array_equal(base.layout.cell_bounds, moved.layout.cell_bounds)
    assert [r.wall_material for r in base.layout.rooms] == [r.wall_material for r in moved.layout.rooms]
    np.testing.assert_array_equal(base.lighting.positions, moved.lighting.positions)
    base_poses = {
        (p.set.name, p.room, round(p.x, 6), round(p.y, 6), round(p.yaw, 6)) for p in base.placements
    }
    moved_poses = {
        (p.set.name, p.room, round(p.x, 6), round(p.y, 6), round(p.yaw, 6)) for p in moved.placements
    }
    assert base_poses != moved_poses and base_poses & moved_poses  # some moved, some stayed
    assert {p.set.name for p in moved.placements} <= {p.set.name for p in base.placements}

    index, variant = _find_variant("relit")
    base, relit = build_scene(3, index), build_scene(3, index, variant)
    np.testing.assert_array_equal(base.layout.cell_bounds, relit.layout.cell_bounds)
    np.testing.assert_array_equal(base.prims.box_centre, relit.prims.box_centre)
    np.testing.assert_array_equal(base.prims.cyl_centre, relit.prims.cyl_centre)
    assert not np.array_equal(base.lighting.intensities, relit.lighting.intensities)
    # Same view, same geometry, other colours.
    cfg = SyntheticConfig(scene_index=index, seed=3, width=64, height=48, frames=10, noise=False)
    a, b = SyntheticSource(cfg), SyntheticSource(SyntheticConfig(**{**cfg.__dict__, "variant": variant}))
    ra, rb = a.renderer.render(a.poses[0]), b.renderer.render(a.poses[0])
    np.testing.assert_array_equal(ra.depth, rb.depth)
    assert np.abs(ra.color - rb.color).mean() > 0.01


def test_synthetic_scenes_groups_variants_and_repeats_furniture_sets() -> None:
    sources = synthetic_scenes(10, seed=3, cfg=SyntheticConfig(frames=5))
    names = [s.name for s in sources]
    assert len(names) == 10 and len(set(names)) == 10
    assert all(re.fullmatch(r"synth_\d{4}(_[b-z])?", n) for n in names)
    by_name = {s.name: s for s in sources}
    pairs = [(s.name, other) for s in sources for other in s.similar_scenes]
    assert pairs, "no similar scenes"
    for name, other in pairs:
        assert other in by_name and name in by_name[other].similar_scenes
        assert name[:10] == other[:10]  # same floor plan: synth_NNNN prefix
    assert all(s.cfg.frames == 5 and s.cfg.seed == 3 for s in sources)
    # Library sets recur in different floor plans (hard negatives).
    sets_of_plan: dict[str, set[str]] = {}
    for s in sources:
        sets_of_plan.setdefault(s.name[:10], set()).update(p.set.name for p in s.scene.placements)
    plans = list(sets_of_plan.values())
    shared = [a & b for i, a in enumerate(plans) for b in plans[i + 1 :]]
    assert sum(bool(x) for x in shared) >= len(shared) // 2


def test_config_is_validated() -> None:
    with pytest.raises(ValueError):
        SyntheticConfig(width=4)
    with pytest.raises(ValueError):
        SyntheticConfig(frames=0)
