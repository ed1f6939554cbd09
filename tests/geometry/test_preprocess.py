"""Frame / point cloud -> network input: shapes, determinism, both entry points agree, typed errors."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from model.geometry.errors import GeometryError, InvalidPointsError, TooLittleGeometryError
from model.geometry.frame import Intrinsics, RGBDFrame
from model.geometry.preprocess import (
    NetworkInput,
    PreprocessConfig,
    choose_voxel_size,
    pixel_stride,
    preprocess_frame,
    preprocess_points,
)
from model.geometry.rgbd import depth_to_points
from model.geometry.voxel import count_voxels

K_VGA = Intrinsics(fx=525.0, fy=525.0, cx=319.5, cy=239.5)


def room_frame(height: int = 480, width: int = 640, intrinsics: Intrinsics = K_VGA) -> RGBDFrame:
    """A camera looking at a back wall (z = 3.5 m), a floor (y = 1.2 m) and a side wall (x = -1.8 m)."""
    v, u = np.mgrid[0:height, 0:width].astype(np.float64)
    rx, ry = (u - intrinsics.cx) / intrinsics.fx, (v - intrinsics.cy) / intrinsics.fy
    t = np.full((height, width), 3.5)  # back wall: z = 3.5
    with np.errstate(divide="ignore"):
        floor = np.where(ry > 0, 1.2 / ry, np.inf)
        side = np.where(rx < 0, -1.8 / rx, np.inf)
    t = np.minimum(np.minimum(t, floor), side)
    depth = (t * 1000.0).astype(np.uint16)
    colour = np.stack([u % 256, v % 256, (u + v) % 256], axis=-1).astype(np.uint8)
    return RGBDFrame("room", depth, 1000.0, intrinsics, colour)


@pytest.fixture(scope="module")
def room() -> RGBDFrame:
    return room_frame()


@pytest.fixture(scope="module")
def room_input(room: RGBDFrame) -> NetworkInput:
    return preprocess_frame(room)


def test_network_input_shapes_and_values(room_input: NetworkInput) -> None:
    cfg = PreprocessConfig()
    ni = room_input
    assert ni.points.shape == (3000, 9) and ni.points.dtype == np.float32
    assert not ni.points.flags.writeable
    assert ni.xyz.shape == ni.normals.shape == ni.rgb.shape == (3000, 3)
    assert np.isfinite(ni.points).all()
    assert (ni.xyz[:, 2] > cfg.min_range).all() and (ni.xyz[:, 2] <= cfg.max_range).all()
    np.testing.assert_allclose(np.linalg.norm(ni.normals, axis=1), 1.0, atol=1e-5)
    assert (np.einsum("ni,ni->n", ni.normals, -ni.xyz) >= 0).all()  # facing the camera
    assert ni.rgb.min() >= 0.0 and ni.rgb.max() <= 1.0 and ni.rgb.max() > 0.0
    assert cfg.voxel_target[0] <= ni.num_distinct <= cfg.voxel_target[1]
    assert cfg.voxel_min <= ni.voxel_size <= cfg.voxel_max
    assert [e.shape for e in ni.edges] == [(800, 98), (300, 50), (100, 20), (40, 10), (20, 10)]
    assert [e.shape for e in ni.self_edges] == [(800, 98), (300, 50), (100, 20), (40, 10), (20, 10)]
    assert [len(level) for level in ni.levels] == [800, 300, 100, 40, 20]
    for level, size in enumerate((3000, 800, 300, 100, 40, 20)):
        assert ni.level_geometry(level).shape == (size, 6)
        assert ni.level_points(level).shape == (size, 9)
    np.testing.assert_array_equal(ni.level_geometry(1), ni.points[ni.pyramid.absolute[1], :6])


def test_planes_get_their_normals(room_input: NetworkInput) -> None:
    xyz, normals = room_input.xyz, room_input.normals
    back = np.abs(xyz[:, 2] - 3.5) < 0.01
    floor = (np.abs(xyz[:, 1] - 1.2) < 0.01) & ~back
    assert back.sum() > 300 and floor.sum() > 300
    # Away from the seams, the walls' normals point back at the camera.
    assert np.median(normals[back, 2]) < -0.99
    assert np.median(normals[floor, 1]) < -0.99


def test_deterministic(room: RGBDFrame, room_input: NetworkInput) -> None:
    again = preprocess_frame(room)
    assert np.array_equal(again.points, room_input.points)
    for a, b in zip(again.edges + again.self_edges, room_input.edges + room_input.self_edges, strict=True):
        assert np.array_equal(a, b)
    other_seed = preprocess_frame(room, PreprocessConfig(seed=1))
    assert other_seed.voxel_size == room_input.voxel_size
    assert not np.array_equal(other_seed.points, room_input.points)
    by_rng = preprocess_frame(room, rng=np.random.default_rng(0))
    assert np.array_equal(by_rng.points, room_input.points)  # the default rng is default_rng(seed)


def test_points_entry_point_agrees_with_frames(room: RGBDFrame, room_input: NetworkInput) -> None:
    cfg = PreprocessConfig()
    stride = pixel_stride(*room.shape, cfg.max_pixels)
    cloud = depth_to_points(room.depth, room.depth_scale, room.intrinsics, room.color, stride=stride)
    from_points = preprocess_points(cloud.xyz, cloud.rgb, cfg)
    assert np.array_equal(from_points.points, room_input.points)
    as_uint8 = preprocess_points(cloud.xyz, np.round(cloud.rgb * 255).astype(np.uint8), cfg)
    np.testing.assert_allclose(as_uint8.points, room_input.points, atol=1e-6)
    no_colour = preprocess_points(cloud.xyz, None, cfg)
    assert not no_colour.rgb.any()
    np.testing.assert_array_equal(no_colour.xyz, room_input.xyz)


def test_voxel_size_is_sensor_independent(room_input: NetworkInput) -> None:
    # The same room seen by a camera of a quarter of the pixels: the voxel size adapts to the scene.
    qvga = room_frame(240, 320, K_VGA.scaled(0.5, 0.5))
    small = preprocess_frame(qvga)
    assert small.voxel_size == pytest.approx(room_input.voxel_size, rel=0.15)
    assert 3000 <= small.num_distinct <= 4000


def test_small_view_repeats_points() -> None:
    # A 0.5 m x 0.4 m patch of wall at 0.6 m: below the target even at the finest voxel.
    rng = np.random.default_rng(0)
    xyz = np.column_stack(
        [rng.uniform(-0.25, 0.25, 20000), rng.uniform(-0.2, 0.2, 20000), np.full(20000, 0.6)]
    )
    ni = preprocess_points(xyz.astype(np.float32))
    cfg = PreprocessConfig()
    assert ni.voxel_size == cfg.voxel_min
    assert cfg.min_points <= ni.num_distinct < 3000
    assert ni.points.shape == (3000, 9)
    assert len(np.unique(ni.xyz, axis=0)) == ni.num_distinct


def test_choose_voxel_size_window() -> None:
    rng = np.random.default_rng(1)
    cfg = PreprocessConfig()
    # A 6 m x 3 m wall densely sampled: needs a coarser voxel than the first guess.
    wall = np.column_stack([rng.uniform(-3, 3, 60000), rng.uniform(-1.5, 1.5, 60000), np.full(60000, 4.0)])
    size = choose_voxel_size(wall.astype(np.float32), cfg)
    assert 3000 <= count_voxels(wall.astype(np.float32), size) <= 4000
    assert choose_voxel_size(wall[:2000].astype(np.float32), cfg) == cfg.voxel_min


def test_too_little_geometry() -> None:
    depth = np.zeros((480, 640), np.uint16)
    depth[200:205, 300:310] = 1500  # 50 valid pixels
    frame = RGBDFrame("tiny", depth, 1000.0, K_VGA)
    with pytest.raises(TooLittleGeometryError, match="too little geometry"):
        preprocess_frame(frame)
    with pytest.raises(TooLittleGeometryError, match="too little geometry"):
        preprocess_frame(RGBDFrame("empty", np.zeros((480, 640), np.uint16), 1000.0, K_VGA))
    # Enough raw points, too few distinct voxels: 2000 points in a 2 cm cube are one or a few voxels.
    rng = np.random.default_rng(0)
    blob = (rng.uniform(0, 0.02, size=(2000, 3)) + [0.0, 0.0, 1.0]).astype(np.float32)
    with pytest.raises(TooLittleGeometryError, match="too little geometry") as info:
        preprocess_points(blob)
    assert "300" in str(info.value)


def test_out_of_range_points_are_dropped() -> None:
    rng = np.random.default_rng(2)
    xyz = np.column_stack(
        [rng.uniform(-2, 2, 40000), rng.uniform(-1.5, 1.5, 40000), rng.uniform(-1, 9, 40000)]
    )
    ni = preprocess_points(xyz.astype(np.float32), cfg=PreprocessConfig(max_range=6.0))
    assert ni.xyz[:, 2].min() > 0.1 and ni.xyz[:, 2].max() <= 6.0


def test_invalid_points_raise_typed_errors() -> None:
    good = np.random.default_rng(0).uniform(0.5, 2.0, size=(1000, 3)).astype(np.float32)
    bad = good.copy()
    bad[3, 1] = np.nan
    with pytest.raises(InvalidPointsError, match="NaN"):
        preprocess_points(bad)
    bad[3, 1] = np.inf
    with pytest.raises(InvalidPointsError):
        preprocess_points(bad)
    with pytest.raises(InvalidPointsError):
        preprocess_points(good[:, :2])
    with pytest.raises(InvalidPointsError):
        preprocess_points(good, good[:10])
    with pytest.raises(InvalidPointsError, match=r"\[0, 1\]"):
        preprocess_points(good, good * 255.0)
    with pytest.raises(InvalidPointsError):
        preprocess_points(np.array([["a", "b", "c"]]))
    assert issubclass(InvalidPointsError, GeometryError) and issubclass(TooLittleGeometryError, GeometryError)


def test_config_validation() -> None:
    with pytest.raises(GeometryError):
        PreprocessConfig(voxel_target=(4000, 3000))
    with pytest.raises(GeometryError):
        PreprocessConfig(voxel_min=0.05, voxel_init=0.03)
    with pytest.raises(GeometryError):
        PreprocessConfig(min_range=5.0, max_range=4.0)
    with pytest.raises(GeometryError):
        PreprocessConfig(min_points=4000)
    with pytest.raises(GeometryError):
        PreprocessConfig(num_points=800)


def test_pixel_stride() -> None:
    assert pixel_stride(480, 640, 80_000) == 2
    assert pixel_stride(192, 256, 80_000) == 1
    assert pixel_stride(720, 1280, 80_000) == 4
    for h, w in [(480, 640), (720, 1280), (1080, 1920), (7, 5)]:
        s = pixel_stride(h, w, 80_000)
        assert -(-h // s) * -(-w // s) <= 80_000


@pytest.mark.data
def test_real_tum_frame(shared_data: Path) -> None:
    from PIL import Image

    seq = shared_data / "tum" / "rgbd_dataset_freiburg1_xyz_first10"
    if not seq.is_dir():
        pytest.skip(f"{seq} not found; set PLACEREC_SHARED_DATA")
    depth_path = sorted((seq / "depth").glob("*.png"))[0]
    colour_path = sorted((seq / "rgb").glob("*"))[0]
    depth = np.asarray(Image.open(depth_path))
    colour = np.asarray(Image.open(colour_path).convert("RGB"))
    assert depth.dtype == np.uint16 and depth.shape == (480, 640)
    frame = RGBDFrame(str(depth_path.name), depth, 5000.0, Intrinsics(517.3, 516.5, 318.6, 255.3), colour)
    ni = preprocess_frame(frame)
    assert ni.points.shape == (3000, 9) and np.isfinite(ni.points).all()
    assert 3000 <= ni.num_distinct <= 4000
    assert 0.01 <= ni.voxel_size <= 0.1  # an office desk at 1-4 m
    assert (np.einsum("ni,ni->n", ni.normals, -ni.xyz) >= 0).all()
    assert 0.05 < ni.rgb.mean() < 0.95
    assert [e.shape for e in ni.edges] == [(800, 98), (300, 50), (100, 20), (40, 10), (20, 10)]
    assert np.array_equal(preprocess_frame(frame).points, ni.points)


@pytest.mark.slow
def test_served_tables_are_prefixes_on_real_frames(shared_data: Path) -> None:
    # The served cpu model reads narrowed kNN tables; on real sensor frames they must be exactly the
    # first columns of the tables it was trained on.
    from itertools import islice

    from model.data.sources import open_source
    from model.variants import get_variant

    cfg = get_variant("cpu")
    widths = cfg.encoder.table_widths(cfg.preprocess.pyramid)
    sequences = [
        ("tum", shared_data / "tum" / "rgbd_dataset_freiburg1_rpy"),
        ("tum", shared_data / "tum" / "rgbd_dataset_freiburg3_cabinet_keyframes"),
        ("7scenes", shared_data / "7scenes_layout" / "3dmatch_lounge"),
    ]
    checked = 0
    for kind, path in sequences:
        if not path.is_dir():
            continue
        for frame in islice(iter(open_source(kind, path)), 0, 60, 12):
            full = preprocess_frame(frame, cfg.preprocess)
            narrow = preprocess_frame(frame, cfg.preprocess, widths=widths)
            assert np.array_equal(full.points, narrow.points)
            assert full.pyramid.narrowed(widths).edges[0].shape == narrow.edges[0].shape == (800, 16)
            for a, b in zip(full.pyramid.narrowed(widths).edges, narrow.edges, strict=True):
                assert np.array_equal(a, b)
            for a, b in zip(full.pyramid.narrowed(widths).self_edges, narrow.self_edges, strict=True):
                assert np.array_equal(a, b)
            checked += 1
    if not checked:
        pytest.skip(f"no TUM or 7-Scenes sequences under {shared_data}")
