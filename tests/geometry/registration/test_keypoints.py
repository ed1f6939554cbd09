"""RGB-D keypoints: ORB features lifted with depth sit on the depth surface, and their descriptor matches.

Real frames: TUM fr3/teddy (skipped when ../shared/data is absent). Synthetic frames: a random texture
over a known depth plane or step.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from model.geometry.errors import GeometryError
from model.geometry.frame import Intrinsics, RGBDFrame
from model.geometry.registration.keypoints import (
    ORB_BYTES,
    FrameKeypoints,
    KeypointConfig,
    KeypointMatchConfig,
    QueryMatcher,
    extract_keypoints,
    frame_keypoints,
    match_keypoints,
)
from model.geometry.rgbd import depth_to_metres

TEDDY = "tum/rgbd_dataset_freiburg3_teddy_first200"
K_SYNTH = Intrinsics(fx=525.0, fy=525.0, cx=319.5, cy=239.5)


@pytest.fixture(scope="module")
def teddy_frame(shared_data: Path) -> RGBDFrame:
    from model.data.sources import open_source

    path = shared_data / TEDDY
    if not path.is_dir():
        pytest.skip(f"{path} not found; set PLACEREC_SHARED_DATA")
    return open_source("tum", path)[10]


@pytest.fixture(scope="module")
def teddy_keypoints(teddy_frame: RGBDFrame) -> FrameKeypoints:
    return frame_keypoints(teddy_frame)


def _texture(height: int = 480, width: int = 640, seed: int = 0) -> np.ndarray:
    """A corner-rich RGB texture: random grey blocks of 8 px, blurred a little."""
    import cv2

    rng = np.random.default_rng(seed)
    blocks = rng.integers(0, 256, size=(height // 8, width // 8), dtype=np.uint8)
    grey = cv2.resize(blocks, (width, height), interpolation=cv2.INTER_NEAREST)
    grey = cv2.GaussianBlur(grey, (3, 3), 0)
    return np.repeat(grey[:, :, None], 3, axis=2)


def _rays(height: int, width: int, k: Intrinsics) -> np.ndarray:
    """[H x W x 3] pixel rays with z = 1 (pixel centres at integer coordinates)."""
    v, u = np.mgrid[0:height, 0:width].astype(np.float64)
    return np.stack([(u - k.cx) / k.fx, (v - k.cy) / k.fy, np.ones_like(u)], axis=-1)


def _window(depth_m: np.ndarray, u: float, v: float, radius: int) -> np.ndarray:
    h, w = depth_m.shape
    ui, vi = int(np.clip(np.rint(u), 0, w - 1)), int(np.clip(np.rint(v), 0, h - 1))
    win = depth_m[max(vi - radius, 0) : vi + radius + 1, max(ui - radius, 0) : ui + radius + 1]
    return win[np.isfinite(win) & (win > 0)]


# --- real frames ---------------------------------------------------------------------------------------


@pytest.mark.slow
@pytest.mark.data
def test_real_frame_keypoints_reproject_to_their_pixels_and_sit_on_the_depth(
    teddy_frame: RGBDFrame, teddy_keypoints: FrameKeypoints
) -> None:
    kp = teddy_keypoints
    cfg = KeypointConfig()
    assert len(kp) >= 100
    assert kp.xyz.shape == (len(kp), 3) and kp.xyz.dtype == np.float32
    assert kp.descriptors.shape == (len(kp), ORB_BYTES) and kp.descriptors.dtype == np.uint8
    assert kp.uv.shape == (len(kp), 2)
    assert np.isfinite(kp.xyz).all()
    k = teddy_frame.intrinsics
    x, y, z = kp.xyz.T.astype(np.float64)
    assert (z >= cfg.min_depth).all() and (z <= cfg.max_depth).all()
    # The 3D position projects back onto the keypoint's depth pixel with the depth intrinsics.
    u = k.fx * x / z + k.cx
    v = k.fy * y / z + k.cy
    np.testing.assert_allclose(u, kp.uv[:, 0], atol=0.05)
    np.testing.assert_allclose(v, kp.uv[:, 1], atol=0.05)
    h, w = teddy_frame.shape
    assert (kp.uv[:, 0] > -1).all() and (kp.uv[:, 0] < w).all()
    assert (kp.uv[:, 1] > -1).all() and (kp.uv[:, 1] < h).all()
    # Its depth is one the depth image holds around that pixel (valid, in range), never invented.
    depth = depth_to_metres(teddy_frame.depth, teddy_frame.depth_scale)
    radius = cfg.depth_window // 2
    for (ku, kv), kz in zip(kp.uv, z, strict=True):
        win = _window(depth, ku, kv, radius)
        win = win[(win >= cfg.min_depth) & (win <= cfg.max_depth)]
        assert win.size > 0, (ku, kv)
        assert win.min() - 1e-5 <= kz <= win.max() + 1e-5
        # Not on a depth edge: the window agrees with the keypoint's depth.
        assert win.max() - win.min() <= max(cfg.max_depth_spread, cfg.relative_spread * kz) + 1e-5


@pytest.mark.data
def test_no_keypoint_where_the_depth_is_invalid(
    teddy_frame: RGBDFrame, teddy_keypoints: FrameKeypoints
) -> None:
    depth = depth_to_metres(teddy_frame.depth, teddy_frame.depth_scale).copy()
    h, w = depth.shape
    depth[:, : w // 2] = 0.0  # left half: no depth (0 = invalid)
    depth[: h // 3, w // 2 :] = np.nan  # top of the right half: NaN (invalid too)
    kp = extract_keypoints(teddy_frame.color, depth, teddy_frame.intrinsics)
    # The full frame has keypoints in the blanked parts, so losing them there is the depth's doing.
    full = teddy_keypoints.uv
    assert ((full[:, 0] < w // 2 - 2) | (full[:, 1] < h // 3 - 2)).sum() > 20
    assert len(kp) > 0
    radius = KeypointConfig().depth_window // 2
    assert (np.rint(kp.uv[:, 0]) >= w // 2 - radius).all()
    right_top = np.rint(kp.uv[:, 1]) < h // 3 - radius
    assert not right_top.any()
    assert np.isfinite(kp.xyz).all() and (kp.xyz[:, 2] > 0).all()


@pytest.mark.data
def test_a_frame_without_colour_has_no_keypoints(teddy_frame: RGBDFrame) -> None:
    colourless = RGBDFrame(
        teddy_frame.frame_id, teddy_frame.depth, teddy_frame.depth_scale, teddy_frame.intrinsics, None
    )
    kp = frame_keypoints(colourless)
    assert len(kp) == 0
    assert kp.xyz.shape == (0, 3) and kp.descriptors.shape == (0, ORB_BYTES) and kp.uv.shape == (0, 2)
    depth = depth_to_metres(teddy_frame.depth, teddy_frame.depth_scale)
    assert len(extract_keypoints(None, depth, teddy_frame.intrinsics)) == 0


@pytest.mark.data
def test_half_size_colour_gives_keypoints_at_the_same_3d_positions(
    teddy_frame: RGBDFrame, teddy_keypoints: FrameKeypoints
) -> None:
    import cv2
    from scipy.spatial import cKDTree

    h, w = teddy_frame.shape
    half = cv2.resize(teddy_frame.color, (w // 2, h // 2), interpolation=cv2.INTER_AREA)
    depth = depth_to_metres(teddy_frame.depth, teddy_frame.depth_scale)
    kp = extract_keypoints(half, depth, teddy_frame.intrinsics)
    assert len(kp) >= 50
    # Keypoint pixels are given in depth-image pixels, over the whole depth image.
    assert kp.uv[:, 0].max() > w * 0.6 and kp.uv[:, 1].max() > h * 0.6
    dist, _ = cKDTree(teddy_keypoints.xyz).query(kp.xyz)
    assert np.median(dist) < 0.02, np.median(dist)
    assert np.mean(dist < 0.02) > 0.6


@pytest.mark.data
def test_a_frame_matched_with_itself_matches_every_keypoint_to_itself(
    teddy_keypoints: FrameKeypoints,
) -> None:
    q, c = match_keypoints(teddy_keypoints.descriptors, teddy_keypoints.descriptors)
    n = len(teddy_keypoints)
    assert len(q) >= 0.95 * n
    assert np.mean(q == c) >= 0.99
    assert len(np.unique(q)) == len(q) and len(np.unique(c)) == len(c)


@pytest.mark.data
def test_random_descriptors_match_almost_nothing(teddy_keypoints: FrameKeypoints) -> None:
    rng = np.random.default_rng(0)
    noise = rng.integers(0, 256, size=(500, ORB_BYTES), dtype=np.uint8)
    q, _ = match_keypoints(teddy_keypoints.descriptors, noise)
    assert len(q) <= 5
    q, _ = match_keypoints(noise, teddy_keypoints.descriptors)
    assert len(q) <= 5


@pytest.mark.data
def test_one_query_matcher_serves_many_candidates(teddy_keypoints: FrameKeypoints) -> None:
    desc = teddy_keypoints.descriptors
    matcher = QueryMatcher(desc)
    first = matcher.match(desc[::2])
    second = matcher.match(desc[1::2])
    for got, cand in ((first, desc[::2]), (second, desc[1::2])):
        expected = match_keypoints(desc, cand)
        np.testing.assert_array_equal(got[0], expected[0])
        np.testing.assert_array_equal(got[1], expected[1])
    # Candidate keypoint j of desc[::2] is query keypoint 2 j.
    assert np.mean(first[0] == 2 * first[1]) >= 0.99


# --- synthetic frames ----------------------------------------------------------------------------------


def test_a_textured_plane_lifts_onto_that_plane() -> None:
    h, w = 480, 640
    normal = np.array([0.25, -0.15, 1.0])
    normal /= np.linalg.norm(normal)
    offset = 1.6  # n . X = offset
    rays = _rays(h, w, K_SYNTH)
    depth = (offset / (rays @ normal)).astype(np.float32)
    assert depth.min() > 1.0 and depth.max() < 2.5
    kp = extract_keypoints(_texture(h, w), depth, K_SYNTH)
    assert len(kp) >= 100
    residual = kp.xyz.astype(np.float64) @ normal - offset
    assert np.abs(residual).max() < 0.005, np.abs(residual).max()
    # Spread over the image, not bunched in one corner.
    assert np.ptp(kp.uv[:, 0]) > w / 2 and np.ptp(kp.uv[:, 1]) > h / 2


def test_keypoints_on_a_depth_step_are_dropped_not_averaged() -> None:
    h, w = 480, 640
    edge = w // 2
    depth = np.full((h, w), 1.0, np.float32)
    depth[:, edge:] = 2.0
    kp = extract_keypoints(_texture(h, w, seed=1), depth, K_SYNTH)
    assert len(kp) >= 100
    z = kp.xyz[:, 2]
    assert (np.isclose(z, 1.0, atol=1e-4) | np.isclose(z, 2.0, atol=1e-4)).all()
    # A 3 x 3 window centred on column edge - 1 or edge sees both surfaces.
    cols = np.rint(kp.uv[:, 0])
    assert not np.isin(cols, [edge - 1, edge]).any()
    # Both sides keep their keypoints.
    assert (cols < edge - 1).sum() > 20 and (cols > edge).sum() > 20


def test_depth_outside_the_range_gives_no_keypoints() -> None:
    h, w = 480, 640
    cfg = KeypointConfig()
    too_far = np.full((h, w), cfg.max_depth + 1.0, np.float32)
    too_near = np.full((h, w), cfg.min_depth / 2, np.float32)
    for depth in (too_far, too_near):
        assert len(extract_keypoints(_texture(h, w), depth, K_SYNTH)) == 0


def test_an_untextured_image_gives_no_keypoints() -> None:
    flat = np.full((480, 640, 3), 128, np.uint8)
    kp = extract_keypoints(flat, np.ones((480, 640), np.float32), K_SYNTH)
    assert len(kp) == 0 and kp.descriptors.shape == (0, ORB_BYTES)


def test_grey_uint16_and_float_colour_give_the_same_keypoints_as_rgb() -> None:
    rgb = _texture()
    depth = np.ones((480, 640), np.float32)
    reference = extract_keypoints(rgb, depth, K_SYNTH)
    grey = rgb[..., 0]
    for colour in (grey, grey.astype(np.uint16) * 257, grey.astype(np.float32) / 255.0):
        other = extract_keypoints(colour, depth, K_SYNTH)
        assert len(other) == len(reference)
        np.testing.assert_allclose(other.xyz, reference.xyz, atol=1e-6)
    with pytest.raises(GeometryError):
        extract_keypoints(np.zeros((480, 640, 2), np.uint8), depth, K_SYNTH)
    with pytest.raises(GeometryError):
        extract_keypoints(rgb, np.ones((480, 640, 1, 1), np.float32), K_SYNTH)


def _flip_bits(desc: np.ndarray, bits: range) -> np.ndarray:
    out = desc.copy()
    for b in bits:
        out[b // 8] ^= np.uint8(1 << (b % 8))
    return out


def test_the_ratio_test_drops_ambiguous_matches() -> None:
    rng = np.random.default_rng(3)
    base = rng.integers(0, 256, size=(50, ORB_BYTES), dtype=np.uint8)
    # Candidate 0 is query 0 with 5 bits flipped: an unambiguous match.
    cand = _flip_bits(base[0], range(0, 5))[None]
    q, c = match_keypoints(base, cand)
    assert q.tolist() == [0] and c.tolist() == [0]
    # The query holds an exact duplicate of query 0: the nearest two are equally close, no match.
    dup = np.concatenate([base, base[:1]])
    q, _ = match_keypoints(dup, base[:1])
    assert len(q) == 0
    # A query keypoint 10 bits from query 0, the candidate 5 bits from both: ambiguous, dropped.
    near = _flip_bits(base[0], range(0, 10))[None]
    q, _ = match_keypoints(np.concatenate([base, near]), cand)
    assert len(q) == 0
    # With a lenient ratio (1.0: best < second) the tie is still not a match; a clear one still is.
    lenient = KeypointMatchConfig(ratio=1.0)
    assert len(match_keypoints(np.concatenate([base, near]), cand, lenient)[0]) == 0
    assert len(match_keypoints(base, cand, lenient)[0]) == 1


def test_distant_descriptors_fail_the_absolute_gate() -> None:
    rng = np.random.default_rng(4)
    base = rng.integers(0, 256, size=(50, ORB_BYTES), dtype=np.uint8)
    far = _flip_bits(base[7], range(0, 60))[None]  # 60 bits off, still far nearer than other rows (~128)
    assert match_keypoints(base, far)[0].tolist() == [7]
    assert len(match_keypoints(base, far, KeypointMatchConfig(max_distance=50))[0]) == 0


def test_each_query_keypoint_is_matched_at_most_once_to_its_closest_candidate() -> None:
    rng = np.random.default_rng(5)
    base = rng.integers(0, 256, size=(50, ORB_BYTES), dtype=np.uint8)
    # Candidates 0 and 1 both choose query 3; candidate 1 is closer (2 bits vs 6).
    cands = np.stack([_flip_bits(base[3], range(0, 6)), _flip_bits(base[3], range(10, 12)), base[9]])
    q, c = match_keypoints(base, cands)
    pairs = sorted(zip(q.tolist(), c.tolist(), strict=True))
    assert pairs == [(3, 1), (9, 2)]


def test_matching_degenerate_inputs() -> None:
    rng = np.random.default_rng(6)
    desc = rng.integers(0, 256, size=(20, ORB_BYTES), dtype=np.uint8)
    empty = np.zeros((0, ORB_BYTES), np.uint8)
    for query, cand in ((empty, desc), (desc, empty), (empty, empty)):
        q, c = match_keypoints(query, cand)
        assert len(q) == 0 and len(c) == 0
    with pytest.raises(GeometryError):
        QueryMatcher(np.zeros((5, 16), np.uint8))


@pytest.mark.parametrize(
    "kwargs",
    [
        {"max_keypoints": 0},
        {"image_scale": 0.05},
        {"image_scale": 1.5},
        {"depth_window": 4},
        {"depth_window": 0},
        {"min_depth": 0.0},
        {"min_depth": 3.0, "max_depth": 2.0},
    ],
)
def test_bad_keypoint_config_values_raise(kwargs: dict) -> None:
    with pytest.raises(ValueError):
        KeypointConfig(**kwargs)


@pytest.mark.parametrize(
    "kwargs", [{"ratio": 0.0}, {"ratio": 1.2}, {"max_distance": 0}, {"max_distance": 300}]
)
def test_bad_match_config_values_raise(kwargs: dict) -> None:
    with pytest.raises(ValueError):
        KeypointMatchConfig(**kwargs)
