"""Image decoding for the readers: 16-bit depth PNGs and colour images, with errors that name the file."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
from PIL import Image, UnidentifiedImageError

from model.data.errors import DatasetFormatError

# PIL modes a single-channel 16-bit PNG can open as (``I`` on some Pillow versions, values checked).
_DEPTH_MODES = ("I;16", "I;16L", "I;16B", "I;16N", "I")


def _open(source: Path | bytes, name: Path | str) -> Image.Image:
    """Open and fully decode an image (PIL decodes lazily, so a truncated file fails here, not later)."""
    try:
        image = Image.open(io.BytesIO(source) if isinstance(source, bytes) else source)
        image.load()
    except FileNotFoundError as error:
        raise DatasetFormatError(name, "file not found") from error
    except (UnidentifiedImageError, OSError, SyntaxError, ValueError) as error:
        raise DatasetFormatError(name, f"cannot decode image ({error})") from error
    return image


def decode_depth(source: Path | bytes, name: Path | str | None = None) -> np.ndarray:
    """A single-channel 16-bit depth image (PNG path or encoded bytes) -> depth [H x W] uint16.

    ``name`` is the file named in errors (defaults to the path). 8-bit, RGB or float images raise
    DatasetFormatError: depth must keep its 16-bit units.
    """
    label = name if name is not None else source if isinstance(source, Path) else "<depth bytes>"
    image = _open(source, label)
    if image.mode not in _DEPTH_MODES:
        raise DatasetFormatError(
            label, f"depth must be a single-channel 16-bit image, got PIL mode {image.mode!r}"
        )
    depth = np.asarray(image)
    if image.mode == "I":
        if depth.size and (depth.min() < 0 or depth.max() > 65535):
            raise DatasetFormatError(label, "depth values do not fit 16 bits")
        depth = depth.astype(np.uint16)
    elif depth.dtype != np.uint16:
        depth = depth.astype(np.uint16)
    return np.ascontiguousarray(depth)


def decode_color(source: Path | bytes, name: Path | str | None = None) -> np.ndarray:
    """A colour image (JPEG/PNG path or encoded bytes) -> color [H x W x 3] uint8 RGB.

    Greyscale and RGBA/palette images are converted to RGB; 16-bit images raise DatasetFormatError.
    """
    label = name if name is not None else source if isinstance(source, Path) else "<colour bytes>"
    image = _open(source, label)
    if image.mode.startswith("I") or image.mode == "F":
        raise DatasetFormatError(label, f"colour must be an 8-bit image, got PIL mode {image.mode!r}")
    if image.mode != "RGB":
        image = image.convert("RGB")
    return np.ascontiguousarray(np.asarray(image, dtype=np.uint8))
