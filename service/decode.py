"""`FrameInput` -> a validated `RGBDFrame` (images) or `DecodedPoints` (a cloud), or `InvalidInput`.

Everything a client can get wrong is checked here, before any expensive work, and reported with the
field's name: undecodable or oversized images, depth that is not 16-bit, colour that is not 8-bit,
byte lengths that are not whole points, NaN/inf, non-positive intrinsics or depth scale, a pose that is
not a finite rigid transform. Image sizes are read from the headers before pixels are decoded, so a
decompression bomb is refused without being decoded.
"""

from __future__ import annotations

import io
import math
import uuid
import warnings
from concurrent.futures import Executor
from dataclasses import dataclass

import numpy as np
from PIL import Image, UnidentifiedImageError

from model.geometry.errors import GeometryError, InvalidPoseError
from model.geometry.frame import Intrinsics, RGBDFrame
from model.geometry.pose import NEAR_RIGID_TOLERANCE, project_rigid
from service.errors import InvalidInput, TooLarge
from service.frames import DecodedPoints, FrameInput

# PIL modes of a single-channel 16-bit PNG (``I`` on some Pillow versions; its values are range-checked).
_DEPTH_MODES = ("I;16", "I;16L", "I;16B", "I;16N", "I")
_COLOUR_MODES = ("RGB", "RGBA", "L", "LA", "P", "CMYK", "YCbCr")
# No camera has a focal length below a thousandth of a pixel or intrinsics beyond ten million pixels;
# such values would only overflow the back-projection (x = (u - cx) / fx * z) into inf/NaN.
MIN_FOCAL = 1e-3
MAX_PIXELS = 1e7


@dataclass(frozen=True)
class DecodeLimits:
    """Upper bounds on what one frame may decode to (from `Settings`)."""

    max_image_pixels: int = 4096 * 4096
    max_points: int = 2_000_000


def _open_image(data: bytes, field: str, formats: tuple[str, ...], limits: DecodeLimits) -> Image.Image:
    """Open an encoded image, check its header size against the limit, then decode it fully."""
    if not data:
        raise InvalidInput(f"{field} is empty", field)
    try:
        with warnings.catch_warnings():
            # PIL's own bomb check warns or raises by its global limit; ours is checked just below.
            warnings.simplefilter("ignore", Image.DecompressionBombWarning)
            image = Image.open(io.BytesIO(data), formats=list(formats))
            width, height = image.size
            if width * height > limits.max_image_pixels:
                raise TooLarge(
                    f"{field} is {width} x {height} pixels, the limit is {limits.max_image_pixels}", field
                )
            image.load()
    except TooLarge:
        raise
    except UnidentifiedImageError as exc:
        kinds = " or ".join(formats)
        raise InvalidInput(f"{field} is not a {kinds} image", field) from exc
    except (OSError, SyntaxError, ValueError, Image.DecompressionBombError) as exc:
        kinds = " or ".join(formats)
        raise InvalidInput(f"{field} is not a decodable {kinds} image ({exc})", field) from exc
    if width < 1 or height < 1:
        raise InvalidInput(f"{field} has no pixels", field)
    return image


def decode_depth(data: bytes, limits: DecodeLimits, field: str = "depth") -> np.ndarray:
    """16-bit single-channel PNG bytes -> depth [H x W] uint16."""
    image = _open_image(data, field, ("PNG",), limits)
    if image.mode not in _DEPTH_MODES:
        raise InvalidInput(f"{field} must be a single-channel 16-bit PNG, got PIL mode {image.mode!r}", field)
    depth = np.asarray(image)
    if image.mode == "I":
        if depth.size and (depth.min() < 0 or depth.max() > 65535):
            raise InvalidInput(f"{field} values do not fit 16 bits", field)
    return np.ascontiguousarray(depth.astype(np.uint16, copy=False))


def decode_colour(data: bytes, limits: DecodeLimits, field: str = "color") -> np.ndarray:
    """JPEG or PNG bytes (8-bit RGB, grey, palette, RGBA) -> color [H x W x 3] uint8 RGB."""
    image = _open_image(data, field, ("JPEG", "PNG"), limits)
    if image.mode not in _COLOUR_MODES:
        raise InvalidInput(
            f"{field} must be an 8-bit colour or grey image, got PIL mode {image.mode!r}", field
        )
    if image.mode != "RGB":
        image = image.convert("RGB")
    return np.ascontiguousarray(np.asarray(image, dtype=np.uint8))


def _finite_number(value: object, field: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise InvalidInput(f"{field} must be a number", field)
    number = float(value)
    if not math.isfinite(number):
        raise InvalidInput(f"{field} must be finite, got {number}", field)
    return number


def decode_intrinsics(values: object) -> Intrinsics:
    """(fx, fy, cx, cy) -> Intrinsics; fx, fy > 0, all finite."""
    if values is None:
        raise InvalidInput("intrinsics (fx, fy, cx, cy) are required", "intrinsics")
    try:
        fx, fy, cx, cy = values  # type: ignore[misc]
    except (TypeError, ValueError) as exc:
        raise InvalidInput("intrinsics must be four numbers (fx, fy, cx, cy)", "intrinsics") from exc
    named = {
        "intrinsics.fx": fx,
        "intrinsics.fy": fy,
        "intrinsics.cx": cx,
        "intrinsics.cy": cy,
    }
    numbers = {name: _finite_number(v, name) for name, v in named.items()}
    for name in ("intrinsics.fx", "intrinsics.fy"):
        if numbers[name] <= 0:
            raise InvalidInput(f"{name} must be > 0, got {numbers[name]}", name)
        if not MIN_FOCAL <= numbers[name] <= MAX_PIXELS:
            raise InvalidInput(f"{name} must lie in [{MIN_FOCAL:g}, {MAX_PIXELS:g}] pixels", name)
    for name in ("intrinsics.cx", "intrinsics.cy"):
        if abs(numbers[name]) > MAX_PIXELS:
            raise InvalidInput(f"{name} must lie in [-{MAX_PIXELS:g}, {MAX_PIXELS:g}] pixels", name)
    try:
        return Intrinsics(*numbers.values())
    except GeometryError as exc:
        raise InvalidInput(str(exc), "intrinsics") from exc


def decode_pose(values: object, field: str = "pose") -> np.ndarray:
    """16 numbers (row-major 4x4 camera->map) -> pose [4 x 4] float64, rigid and finite.

    A near-rigid pose (within NEAR_RIGID_TOLERANCE, as real ground truth is) is projected onto SO(3);
    one further off is refused with the measured error.
    """
    try:
        pose = np.asarray(values, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InvalidInput(f"{field} must be 16 numbers (row-major 4x4)", field) from exc
    if pose.size != 16:
        raise InvalidInput(f"{field} must be 16 numbers (row-major 4x4), got {pose.size}", field)
    try:
        return project_rigid(pose.reshape(4, 4), field, NEAR_RIGID_TOLERANCE)[0]
    except InvalidPoseError as exc:
        raise InvalidInput(f"{exc} (tolerance {NEAR_RIGID_TOLERANCE:g})", field) from exc


def _float_array(data: bytes, field: str, limits: DecodeLimits) -> np.ndarray:
    """Little-endian float32 bytes -> [N x 3] float32; whole points, finite, within the point limit."""
    if len(data) % 12:
        raise InvalidInput(
            f"{field} holds {len(data)} bytes, not a whole number of float32 x 3 points", field
        )
    count = len(data) // 12
    if count > limits.max_points:
        raise TooLarge(f"{field} holds {count} points, the limit is {limits.max_points}", field)
    arr = np.frombuffer(data, dtype="<f4").reshape(count, 3).astype(np.float32)
    if not np.isfinite(arr).all():
        bad = int((~np.isfinite(arr)).any(axis=1).sum())
        raise InvalidInput(f"{field} holds {bad} points with NaN or inf", field)
    return arr


def _points_rgb(data: bytes, count: int) -> np.ndarray:
    """uint8 (3N bytes) or float32 in [0, 1] (12N bytes) -> rgb [N x 3] float32 in [0, 1]."""
    field = "points.rgb"
    if len(data) == 3 * count:
        return np.frombuffer(data, dtype=np.uint8).reshape(count, 3).astype(np.float32) / np.float32(255)
    if len(data) == 12 * count:
        rgb = np.frombuffer(data, dtype="<f4").reshape(count, 3).astype(np.float32)
        if not np.isfinite(rgb).all():
            raise InvalidInput(f"{field} holds NaN or inf", field)
        if count and (rgb.min() < 0.0 or rgb.max() > 1.0):
            raise InvalidInput(f"float32 {field} must lie in [0, 1] (send uint8 for 0-255)", field)
        return rgb
    raise InvalidInput(
        f"{field} must be {3 * count} bytes (uint8) or {12 * count} bytes (float32) for {count} points, "
        f"got {len(data)}",
        field,
    )


def _image_size(frame: FrameInput, intrinsics: Intrinsics) -> tuple[int, int]:
    if frame.image_size is None:
        return max(1, round(2 * intrinsics.cx + 1)), max(1, round(2 * intrinsics.cy + 1))
    try:
        width, height = (int(v) for v in frame.image_size)
    except (TypeError, ValueError) as exc:
        raise InvalidInput("image_size must be (width, height)", "image_size") from exc
    if not (0 < width < 2**31 and 0 < height < 2**31):
        raise InvalidInput("image_size must be two positive integers", "image_size")
    return width, height


def decode_frame(
    frame: FrameInput, limits: DecodeLimits, *, need_pose: bool = False, executor: Executor | None = None
) -> RGBDFrame | DecodedPoints:
    """Validate and decode one frame. `need_pose`: ingestion requires a pose, queries ignore it.
    `executor` (a thread pool) decodes the colour image while this thread decodes the depth image; PIL
    releases the GIL while decoding, so on an idle multi-core machine that hides the shorter of the two.

    Returns RGBDFrame (depth [H x W] uint16, color [h x w x 3] uint8 or None) or DecodedPoints.
    Raises InvalidInput / TooLarge naming the field.
    """
    frame_id = frame.frame_id if frame.frame_id else uuid.uuid4().hex
    intrinsics = decode_intrinsics(frame.intrinsics)
    pose = None
    if frame.pose is not None:
        pose = decode_pose(frame.pose)
    elif need_pose:
        raise InvalidInput("pose (16 numbers, camera->map) is required to add a frame to a map", "pose")
    timestamp = None if frame.timestamp is None else _finite_number(frame.timestamp, "timestamp")
    if frame.is_points:
        if frame.depth is not None or frame.color is not None:
            raise InvalidInput("send either points or color/depth images, not both", "points")
        xyz = _float_array(frame.points_xyz or b"", "points.xyz", limits)
        rgb = None if frame.points_rgb is None else _points_rgb(frame.points_rgb, xyz.shape[0])
        normals = None
        if frame.points_normals is not None:
            normals = _float_array(frame.points_normals, "points.normals", limits)
            if normals.shape != xyz.shape:
                raise InvalidInput(
                    f"points.normals has {normals.shape[0]} points, points.xyz {xyz.shape[0]}",
                    "points.normals",
                )
        return DecodedPoints(
            frame_id=frame_id,
            xyz=xyz,
            rgb=rgb,
            normals=normals,
            intrinsics=intrinsics,
            image_size=_image_size(frame, intrinsics),
            pose=pose,
            timestamp=timestamp,
        )
    if frame.points_rgb is not None or frame.points_normals is not None:
        raise InvalidInput("points.rgb / points.normals need points.xyz", "points.xyz")
    if frame.depth is None:
        raise InvalidInput("depth (a 16-bit PNG) is required, or points instead of images", "depth")
    scale = _finite_number(frame.depth_scale, "depth_scale")
    if scale <= 0:
        raise InvalidInput(f"depth_scale must be > 0 (depth units per metre), got {scale}", "depth_scale")
    pending = None
    if executor is not None and frame.color is not None:
        pending = executor.submit(decode_colour, frame.color, limits)
    try:
        depth = decode_depth(frame.depth, limits)
    except BaseException:
        if pending is not None:
            pending.cancel()
        raise  # the depth's error is reported first, as without an executor
    if pending is not None:
        color = pending.result()
    else:
        color = None if frame.color is None else decode_colour(frame.color, limits)
    if frame.image_size is not None and tuple(frame.image_size) != (depth.shape[1], depth.shape[0]):
        raise InvalidInput(
            f"image_size {tuple(frame.image_size)} differs from the depth image's {depth.shape[1]} x "
            f"{depth.shape[0]}",
            "image_size",
        )
    return RGBDFrame(
        frame_id=frame_id,
        depth=depth,
        depth_scale=scale,
        intrinsics=intrinsics,
        color=color,
        pose=pose,
        timestamp=timestamp,
    )
