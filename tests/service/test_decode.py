"""decode_frame: every malformed field is refused with InvalidInput/TooLarge naming it; good input decodes."""

from __future__ import annotations

import io
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest
from PIL import Image

from service.decode import DecodeLimits, decode_frame
from service.errors import InvalidInput, TooLarge
from service.frames import DecodedPoints, FrameInput

K = (525.0, 525.0, 15.5, 11.5)


def _png(array: np.ndarray) -> bytes:
    buffer = io.BytesIO()
    Image.fromarray(array).save(buffer, format="PNG")
    return buffer.getvalue()


DEPTH = np.full((24, 32), 2000, np.uint16)
GOOD = FrameInput(frame_id="a", depth=_png(DEPTH), color=_png(np.zeros((24, 32, 3), np.uint8)), intrinsics=K)


def test_images_decode_to_an_rgbd_frame() -> None:
    frame = decode_frame(GOOD, DecodeLimits())
    assert frame.depth.dtype == np.uint16 and frame.depth.shape == (24, 32)
    assert frame.color.shape == (24, 32, 3) and frame.intrinsics.fx == 525.0 and frame.pose is None


def test_points_decode_with_uint8_or_float_colour() -> None:
    xyz = np.ones((5, 3), "<f4")
    as_u8 = decode_frame(
        FrameInput(points_xyz=xyz.tobytes(), points_rgb=bytes(15), intrinsics=K), DecodeLimits()
    )
    as_f32 = decode_frame(
        FrameInput(points_xyz=xyz.tobytes(), points_rgb=np.full((5, 3), 0.5, "<f4").tobytes(), intrinsics=K),
        DecodeLimits(),
    )
    assert isinstance(as_u8, DecodedPoints) and as_u8.xyz.shape == (5, 3)
    assert as_u8.image_size == (32, 24)  # 2 c + 1
    assert np.allclose(as_f32.rgb, 0.5)


@pytest.mark.parametrize(
    ("changes", "field", "error"),
    [
        ({"depth": b"junk"}, "depth", InvalidInput),
        ({"depth": b""}, "depth", InvalidInput),
        ({"depth": _png(np.zeros((4, 4), np.uint8))}, "depth", InvalidInput),  # 8-bit depth
        ({"depth": _png(np.zeros((4, 4, 3), np.uint8))}, "depth", InvalidInput),  # colour as depth
        ({"color": b"\xff\xd8 truncated"}, "color", InvalidInput),
        ({"depth": None}, "depth", InvalidInput),
        ({"depth_scale": 0.0}, "depth_scale", InvalidInput),
        ({"depth_scale": float("nan")}, "depth_scale", InvalidInput),
        ({"intrinsics": None}, "intrinsics", InvalidInput),
        ({"intrinsics": (0.0, 1.0, 1.0, 1.0)}, "intrinsics.fx", InvalidInput),
        ({"intrinsics": (1.0, -1.0, 1.0, 1.0)}, "intrinsics.fy", InvalidInput),
        ({"intrinsics": (1.0, 1.0, float("inf"), 1.0)}, "intrinsics.cx", InvalidInput),
        ({"intrinsics": (1e-40, 1e-40, 1.0, 1.0)}, "intrinsics.fx", InvalidInput),  # overflows x = u / fx
        ({"intrinsics": (525.0, 525.0, 1.0, -1e30)}, "intrinsics.cy", InvalidInput),
        ({"pose": (1.0,) * 16}, "pose", InvalidInput),
        ({"pose": (1.0,) * 15}, "pose", InvalidInput),
        ({"pose": tuple(np.diag([2.0, 2.0, 2.0, 1.0]).reshape(-1))}, "pose", InvalidInput),  # scaled
        ({"pose": (float("nan"),) + tuple(np.eye(4).reshape(-1)[1:])}, "pose", InvalidInput),
        ({"timestamp": float("inf")}, "timestamp", InvalidInput),
        ({"image_size": (10, 10)}, "image_size", InvalidInput),  # disagrees with the depth image
        ({"points_xyz": bytes(12)}, "points", InvalidInput),  # points and images together
    ],
)
def test_each_bad_field_is_named(changes: dict, field: str, error: type) -> None:
    values = {**GOOD.__dict__, **changes}
    with pytest.raises(error) as info:
        decode_frame(FrameInput(**values), DecodeLimits())
    assert info.value.field == field


@pytest.mark.parametrize(
    ("frame", "field", "error"),
    [
        (FrameInput(points_xyz=bytes(13), intrinsics=K), "points.xyz", InvalidInput),
        (
            FrameInput(points_xyz=np.full((2, 3), np.nan, "<f4").tobytes(), intrinsics=K),
            "points.xyz",
            InvalidInput,
        ),
        (FrameInput(points_xyz=bytes(24), points_rgb=bytes(5), intrinsics=K), "points.rgb", InvalidInput),
        (
            FrameInput(points_xyz=bytes(24), points_rgb=np.full((2, 3), 2.0, "<f4").tobytes(), intrinsics=K),
            "points.rgb",
            InvalidInput,
        ),
        (
            FrameInput(points_xyz=bytes(24), points_normals=bytes(12), intrinsics=K),
            "points.normals",
            InvalidInput,
        ),
        (FrameInput(points_xyz=bytes(12 * 11), intrinsics=K), "points.xyz", TooLarge),
    ],
)
def test_bad_points_are_named(frame: FrameInput, field: str, error: type) -> None:
    with pytest.raises(error) as info:
        decode_frame(frame, DecodeLimits(max_points=10))
    assert info.value.field == field


def test_ingestion_needs_a_pose_and_oversized_images_are_refused_unread() -> None:
    with pytest.raises(InvalidInput) as info:
        decode_frame(GOOD, DecodeLimits(), need_pose=True)
    assert info.value.field == "pose"
    with pytest.raises(TooLarge) as too_big:
        decode_frame(GOOD, DecodeLimits(max_image_pixels=100))
    assert too_big.value.field == "depth"


def test_decoding_on_two_threads_gives_the_same_frame() -> None:
    colour = np.random.default_rng(0).integers(0, 256, (24, 32, 3), dtype=np.uint8)
    frame = FrameInput(frame_id="b", depth=_png(DEPTH), color=_png(colour), intrinsics=K)
    with ThreadPoolExecutor(1) as pool:
        both = decode_frame(frame, DecodeLimits(), executor=pool)
        # both images broken: the depth's error is the one reported, as on one thread
        with pytest.raises(InvalidInput) as err:
            decode_frame(
                FrameInput(frame_id="c", depth=b"junk", color=b"junk", intrinsics=K),
                DecodeLimits(),
                executor=pool,
            )
        with pytest.raises(InvalidInput) as colour_err:
            decode_frame(
                FrameInput(frame_id="d", depth=_png(DEPTH), color=b"junk", intrinsics=K),
                DecodeLimits(),
                executor=pool,
            )
    one = decode_frame(frame, DecodeLimits())
    assert np.array_equal(both.depth, one.depth) and np.array_equal(both.color, colour)
    assert err.value.field == "depth" and colour_err.value.field == "color"
