"""ScanNet's ``.sens`` container (version 4): header, a per-frame index, and decoding of one frame.

Layout (little-endian), as ScanNet's SensReader documents it:

header   uint32 version (= 4); uint64 n + n bytes sensor name; float32[16] intrinsic_color,
         extrinsic_color, intrinsic_depth, extrinsic_depth (row-major 4 x 4); int32 color compression
         (-1 unknown, 0 raw, 1 png, 2 jpeg); int32 depth compression (-1 unknown, 0 raw ushort,
         1 zlib ushort, 2 occi ushort); uint32 color width, color height, depth width, depth height;
         float32 depth_shift (depth units per metre, typically 1000); uint64 number of frames.
frame    float32[16] camera_to_world; uint64 timestamp_color, timestamp_depth, color_size_bytes,
         depth_size_bytes; color bytes; depth bytes (uint16 little-endian H x W after decompression).

IMU frames that may follow the RGB-D frames are ignored. Opening the file reads the header and walks the
frame headers (seeking over the image bytes), so it is cheap and detects truncation early.
"""

from __future__ import annotations

import os
import struct
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from model.data.errors import DatasetFormatError
from model.data.sources.images import decode_color

SENS_VERSION = 4
COLOR_COMPRESSION = {-1: "unknown", 0: "raw", 1: "png", 2: "jpeg"}
DEPTH_COMPRESSION = {-1: "unknown", 0: "raw_ushort", 1: "zlib_ushort", 2: "occi_ushort"}
_FRAME_HEADER = struct.Struct("<16f4Q")


@dataclass(frozen=True)
class SensHeader:
    """The ``.sens`` header. Matrices are [4 x 4] float64; sizes are (width, height) in pixels."""

    version: int
    sensor_name: str
    intrinsic_color: np.ndarray
    extrinsic_color: np.ndarray
    intrinsic_depth: np.ndarray
    extrinsic_depth: np.ndarray
    color_compression: str
    depth_compression: str
    color_size: tuple[int, int]
    depth_size: tuple[int, int]
    depth_shift: float
    num_frames: int


@dataclass(frozen=True)
class SensFrameRecord:
    """Where one frame lives in the file: camera_to_world [4 x 4] float64 (as stored), stamps, byte ranges."""

    index: int
    camera_to_world: np.ndarray
    timestamp_color: int
    timestamp_depth: int
    color_offset: int
    color_bytes: int
    depth_offset: int
    depth_bytes: int


def _read_exact(handle, size: int, path: Path, what: str) -> bytes:
    data = handle.read(size)
    if len(data) != size:
        raise DatasetFormatError(path, f"truncated file: {what} needs {size} bytes, {len(data)} left")
    return data


def read_sens_index(path: Path) -> tuple[SensHeader, list[SensFrameRecord]]:
    """Parse the header and every frame header of a ``.sens`` file (no image is decoded)."""
    try:
        handle = open(path, "rb")  # closed by the with block below
    except OSError as error:
        raise DatasetFormatError(path, f"cannot open .sens file ({error})") from error
    with handle:
        size = os.fstat(handle.fileno()).st_size
        (version,) = struct.unpack("<I", _read_exact(handle, 4, path, "version"))
        if version != SENS_VERSION:
            raise DatasetFormatError(path, f"unsupported .sens version {version} (expected {SENS_VERSION})")
        (name_length,) = struct.unpack("<Q", _read_exact(handle, 8, path, "sensor name length"))
        if name_length > 4096:
            raise DatasetFormatError(path, f"implausible sensor name length {name_length}")
        sensor_name = _read_exact(handle, name_length, path, "sensor name").decode("utf-8", errors="replace")
        matrices = np.frombuffer(_read_exact(handle, 4 * 64, path, "calibration"), dtype="<f4")
        matrices = matrices.reshape(4, 4, 4).astype(np.float64)
        rest = struct.unpack("<2i4IfQ", _read_exact(handle, 4 * 7 + 8, path, "image formats"))
        color_type, depth_type, cw, ch, dw, dh, depth_shift, num_frames = rest
        if color_type not in COLOR_COMPRESSION or depth_type not in DEPTH_COMPRESSION:
            raise DatasetFormatError(path, f"unknown compression types color={color_type} depth={depth_type}")
        header = SensHeader(
            version=version,
            sensor_name=sensor_name,
            intrinsic_color=matrices[0],
            extrinsic_color=matrices[1],
            intrinsic_depth=matrices[2],
            extrinsic_depth=matrices[3],
            color_compression=COLOR_COMPRESSION[color_type],
            depth_compression=DEPTH_COMPRESSION[depth_type],
            color_size=(cw, ch),
            depth_size=(dw, dh),
            depth_shift=float(depth_shift),
            num_frames=int(num_frames),
        )
        records = []
        for index in range(header.num_frames):
            values = _FRAME_HEADER.unpack(
                _read_exact(handle, _FRAME_HEADER.size, path, f"frame {index} header")
            )
            pose = np.array(values[:16], dtype=np.float64).reshape(4, 4)
            stamp_color, stamp_depth, color_bytes, depth_bytes = values[16:]
            color_offset = handle.tell()
            depth_offset = color_offset + color_bytes
            end = depth_offset + depth_bytes
            if end > size:
                raise DatasetFormatError(
                    path, f"truncated file: frame {index} runs past the end ({size} bytes)"
                )
            handle.seek(end)
            records.append(
                SensFrameRecord(
                    index,
                    pose,
                    stamp_color,
                    stamp_depth,
                    color_offset,
                    color_bytes,
                    depth_offset,
                    depth_bytes,
                )
            )
    return header, records


def read_sens_bytes(path: Path, offset: int, size: int) -> bytes:
    """size bytes at offset of the file (one frame's colour or depth payload)."""
    try:
        with open(path, "rb") as handle:
            handle.seek(offset)
            data = handle.read(size)
    except OSError as error:
        raise DatasetFormatError(path, f"cannot read ({error})") from error
    if len(data) != size:
        raise DatasetFormatError(path, f"truncated file at byte {offset}")
    return data


def decode_sens_depth(data: bytes, header: SensHeader, path: Path, index: int) -> np.ndarray:
    """One frame's depth payload -> depth [H x W] uint16 (depth_shift units per metre)."""
    width, height = header.depth_size
    if header.depth_compression == "zlib_ushort":
        try:
            data = zlib.decompress(data)
        except zlib.error as error:
            raise DatasetFormatError(path, f"frame {index}: corrupt zlib depth ({error})") from error
    elif header.depth_compression != "raw_ushort":
        raise DatasetFormatError(path, f"unsupported depth compression {header.depth_compression!r}")
    if len(data) != 2 * width * height:
        raise DatasetFormatError(
            path, f"frame {index}: depth has {len(data)} bytes, expected {2 * width * height}"
        )
    return np.frombuffer(data, dtype="<u2").reshape(height, width).astype(np.uint16)


def decode_sens_color(data: bytes, header: SensHeader, path: Path, index: int) -> np.ndarray:
    """One frame's colour payload -> color [H x W x 3] uint8 RGB."""
    label = f"{path} (frame {index} colour)"
    if header.color_compression in ("jpeg", "png"):
        return decode_color(data, label)
    if header.color_compression == "raw":
        width, height = header.color_size
        if len(data) != 3 * width * height:
            raise DatasetFormatError(
                path, f"frame {index}: raw colour has {len(data)} bytes, expected {3 * width * height}"
            )
        return np.frombuffer(data, dtype=np.uint8).reshape(height, width, 3).copy()
    raise DatasetFormatError(path, f"unsupported colour compression {header.color_compression!r}")
