"""The depth sensor model: noise that grows with depth, quantisation, and missing depth where a Kinect has none."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np

from model.data.synthetic.noise import (
    DepthNoiseConfig,
    ideal_depth_mm,
    noise_pool,
    noisy_color,
    noisy_depth_mm,
)
from model.data.synthetic.raycast import look_pose

# Every way of losing depth off but the range limits (and grazing, which a wall seen head-on never
# reaches), to measure the axial noise and quantisation alone.
NO_HOLES = {
    "edge_dropout": 0.0,
    "pixel_dropout": 0.0,
    "holes_per_frame": 0.0,
    "blob_dropout": 0.0,
    "border": (0.0, 0.0, 0.0, 0.0),
    "dark_dropout": 0.0,
    "bright_dropout": 0.0,
}
CLEAN = DepthNoiseConfig(**NO_HOLES)


def _wall_view(synth: SimpleNamespace, distance: float, length: float = 9.0) -> SimpleNamespace:
    """A camera facing the far wall of a long room from ``distance`` metres."""
    scene = synth.make_room_scene((length, 6.0, 2.6))
    return synth.renderer(scene).render(look_pose(np.array([length - distance, 3.0, 1.3]), 0.0))


def _noisy(result: SimpleNamespace, seed: int, cfg: DepthNoiseConfig = CLEAN) -> np.ndarray:
    pool = noise_pool(0, result.depth.size)
    return noisy_depth_mm(result.depth, result.cos_incidence, np.random.default_rng(seed), pool, cfg)


def test_noise_grows_with_depth_like_a_kinect(synth: SimpleNamespace) -> None:
    measured = []
    for distance in (1.0, 2.0, 3.5, 5.0):
        result = _wall_view(synth, distance)
        wall = result.surface == 1
        error = _noisy(result, 1)[wall].astype(np.float64) / 1000.0 - result.depth[wall]
        assert abs(error.mean()) < 0.01 * distance  # unbiased (quantisation is symmetric on average)
        measured.append(error.std())
        # sigma(z) = 1.2 mm + 1.9 mm (z - 0.4)^2 plus the disparity step z^2 / 348 (uniform: step / sqrt 12)
        step = distance**2 / (CLEAN.focal_baseline * CLEAN.disparity_steps)
        # Per-pixel and smooth parts add up: sigma(z) sqrt(iid^2 + correlated^2).
        scale = math.hypot(CLEAN.iid_noise, CLEAN.correlated_noise)
        expected = math.hypot(scale * float(CLEAN.sigma(np.float64(distance))), step / math.sqrt(12))
        assert 0.6 * expected < error.std() < 1.6 * expected, (distance, error.std(), expected)
    assert all(a < b for a, b in zip(measured, measured[1:], strict=False))


def test_depth_is_quantised_in_disparity_steps(synth: SimpleNamespace) -> None:
    result = _wall_view(synth, 4.0)
    depth = _noisy(result, 2)[result.surface == 1]
    values = np.unique(depth)
    assert len(values) < 30  # a handful of disparity levels, not a continuum of millimetres
    assert np.median(np.diff(values)) > 30  # ~46 mm steps at 4 m


def test_no_depth_beyond_the_far_range_or_too_near(synth: SimpleNamespace) -> None:
    far = _wall_view(synth, 8.0, length=9.0)
    assert (_noisy(far, 3)[far.surface == 1] == 0).all()
    near = _wall_view(synth, 0.3)
    assert (_noisy(near, 3)[near.surface == 1] == 0).all()
    ok = _wall_view(synth, 6.0)
    assert (_noisy(ok, 3)[ok.surface == 1] > 0).mean() > 0.99


def test_grazing_surfaces_lose_their_depth(synth: SimpleNamespace) -> None:
    # Walk along a side wall (0.6 m away) looking almost parallel to it: incidence runs from ~50 to ~90 degrees.
    scene = synth.make_room_scene((9.0, 4.0, 2.6))
    result = synth.renderer(scene).render(look_pose(np.array([0.5, 0.6, 1.3]), math.radians(-10.0)))
    depth = _noisy(result, 4, CLEAN)
    incidence = np.degrees(np.arccos(np.clip(result.cos_incidence, 0.0, 1.0)))
    usable = (result.depth > 0.5) & (result.depth < 6.5)
    steep = usable & (incidence > 80.5)
    facing = usable & (incidence < 65.0)
    assert steep.sum() > 200 and facing.sum() > 200
    assert (depth[steep] == 0).all()
    assert (depth[facing] > 0).all()
    ramp = usable & (incidence > 72.0) & (incidence < 78.0)
    assert 0.1 < (depth[ramp] == 0).mean() < 0.9  # partly missing in between


def test_holes_and_dropouts_are_few_and_seeded(synth: SimpleNamespace) -> None:
    result = _wall_view(synth, 2.5)
    cfg = DepthNoiseConfig(holes_per_frame=4.0)
    a, b, c = _noisy(result, 5, cfg), _noisy(result, 5, cfg), _noisy(result, 6, cfg)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    missing = (a == 0).mean()
    # Real Kinect frames miss 14-26 % of their depth (experiments/data_realism); a plain wall at 2.5 m
    # loses the border band, blobs and holes: a tenth or so, never most of it.
    assert 0.02 < missing < 0.25


def test_colour_noise_is_small_and_seeded(synth: SimpleNamespace) -> None:
    result = _wall_view(synth, 2.0)
    pool = noise_pool(0, result.depth.size)
    a = noisy_color(result.color, np.random.default_rng(7), pool, DepthNoiseConfig())
    b = noisy_color(result.color, np.random.default_rng(7), pool, DepthNoiseConfig())
    assert a.dtype == np.uint8 and a.shape == result.color.shape and a.flags.c_contiguous
    np.testing.assert_array_equal(a, b)
    difference = a.astype(np.float64) - result.color * 255.0
    assert np.abs(difference.mean()) < 0.05 * 255 and difference.std() < 0.05 * 255


def test_ideal_depth_is_millimetres() -> None:
    np.testing.assert_array_equal(
        ideal_depth_mm(np.array([[0.0, 1.2344, 2.0006]], dtype=np.float32)), [[0, 1234, 2001]]
    )


def test_projector_shadow_is_a_band_left_of_near_edges(synth: SimpleNamespace) -> None:
    # A box 1.5 m from the camera in front of a wall 4 m away: the wall loses a band left of the box,
    # f b (1 / 1.5 - 1 / 4) x edge_dropout pixels wide, and nothing right of it.
    from model.data.synthetic.noise import _projector_shadow

    depth = np.full((40, 320), 4.0, dtype=np.float32)
    depth[:, 150:200] = 1.5
    cfg = DepthNoiseConfig(edge_dropout=1.0)
    shadow = _projector_shadow(depth, cfg)
    width = cfg.focal_baseline * 320 / 640 * (1 / 1.5 - 1 / 4.0)
    band = shadow[0].nonzero()[0]
    assert band.max() == 149 and abs(len(band) - width) <= 1.0
    assert not shadow[:, 150:].any()
    assert (shadow == shadow[0]).all()  # every row alike


def test_blob_holes_are_regions_not_pixels(synth: SimpleNamespace) -> None:
    from scipy.ndimage import label

    result = _wall_view(synth, 2.5)
    cfg = DepthNoiseConfig(**{**NO_HOLES, "blob_dropout": 0.1})
    missing = _noisy(result, 8, cfg)[result.surface == 1] == 0
    assert 0.03 < missing.mean() < 0.25
    depth = _noisy(result, 8, cfg)
    labels, count = label(depth == 0)
    sizes = np.bincount(labels.reshape(-1))[1:]
    assert sizes[sizes < 5].sum() < 0.05 * sizes.sum()  # hardly any isolated pixels


def test_dark_surfaces_lose_more_depth(synth: SimpleNamespace) -> None:
    result = _wall_view(synth, 2.0)
    pool = noise_pool(0, result.depth.size)
    cfg = DepthNoiseConfig(**{**NO_HOLES, "dark_dropout": 0.5})
    dark = np.zeros_like(result.color)
    dark[:, : result.color.shape[1] // 2] = 0.02  # left half black, right half white-ish grey
    dark[:, result.color.shape[1] // 2 :] = 0.6
    depth = noisy_depth_mm(
        result.depth, result.cos_incidence, np.random.default_rng(1), pool, cfg, color=dark
    )
    half = depth.shape[1] // 2
    assert 0.25 < (depth[:, :half] == 0).mean() < 0.75
    assert (depth[:, half:] == 0).mean() < 0.01


def test_correlated_noise_tilts_small_planes_like_real_depth(synth: SimpleNamespace) -> None:
    # The same total noise, all per-pixel or mostly smooth: the smooth part tilts 8-pixel windows.
    from model.data.realism import plane_windows
    from model.data.synthetic.raycast import kinect_intrinsics

    result = _wall_view(synth, 2.5)
    spread = []
    for iid, corr in ((math.hypot(0.85, 1.6), 0.0), (0.85, 1.6)):
        cfg = DepthNoiseConfig(**{**NO_HOLES, "iid_noise": iid, "correlated_noise": corr})
        depth = _noisy(result, 11, cfg).astype(np.float32) / 1000.0
        win = plane_windows(depth, kinect_intrinsics(synth.width, synth.height), 8, 40, 0.1)
        # The wall faces the camera: its true normal is the optical axis.
        tilt = np.degrees(np.arccos(np.clip(np.abs(win["normal"][win["ok"]][:, 2]), 0.0, 1.0)))
        spread.append(float(np.median(tilt)))
    assert spread[1] > 1.5 * spread[0], spread
