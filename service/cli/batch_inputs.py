"""Query frames for `placerec batch`: frame files (the REST frame JSON), a Parquet table, a dataset folder.

Frame files hold the REST API's frame objects, so a frame written for ``POST .../localize`` works here:

    {"frame_id": "q1", "color": "<base64 JPEG/PNG>", "depth": "<base64 16-bit PNG>", "depth_scale": 5000,
     "intrinsics": {"fx": 517.3, "fy": 516.5, "cx": 318.6, "cy": 255.3}, "timestamp": 1305031102.2}
    {"frame_id": "q2", "points": {"xyz": "<base64 float32 N x 3>", "rgb": "<base64 uint8 N x 3>",
     "width": 640, "height": 480}, "intrinsics": {...}}

A ``.jsonl`` file has one frame object per line; a ``.json`` file holds one frame object, a list of them,
or ``{"frames": [...]}`` (an ingest body). A folder means every ``*.json`` / ``*.jsonl`` file in it, by
name. A `pose` in a frame is not sent (queries have none) but is kept as the known pose of the query.

A Parquet table (a ``.parquet`` file, or a folder of them read by name) holds one frame per row, with the
columns of `PARQUET_SCHEMA`: the same fields, the images as raw encoded bytes (not base64):

    frame_id string, color binary (JPEG/PNG, optional), depth binary (16-bit PNG), depth_scale double,
    fx, fy, cx, cy double, width, height int32 (optional), pose list<double> of 16 (optional, the known
    camera->map pose), timestamp double (optional)

Columns not listed are ignored; a missing required column or one of the wrong type is a BatchInputError
naming it (`check_parquet_schema`), before any frame is read.

Dataset folders (``--source tum|7scenes|redwood|scannet|arkit``) are read with `model.data.sources` and
re-encoded for the wire: depth as a 16-bit PNG (lossless), colour as JPEG quality 95.
"""

from __future__ import annotations

import base64
import binascii
import io
import json
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa

from service.frames import FrameInput


class BatchInputError(ValueError):
    """A query file or folder that cannot be read: names the file (and line) and the problem."""


@dataclass(frozen=True)
class QueryFrame:
    """One query to send, and its known camera->map pose (16 numbers) when the input has one."""

    frame: FrameInput
    known_pose: tuple[float, ...] | None = None


@dataclass(frozen=True)
class QueryInput:
    """The queries of one batch, produced lazily; ``count`` is known before anything is decoded."""

    count: int
    frames: Iterator[QueryFrame]


def _b64(value: Any, where: str, field: str) -> bytes:
    if not isinstance(value, str):
        raise BatchInputError(f"{where}: {field} must be a base64 string")
    try:
        return base64.b64decode(value, validate=True)
    except (binascii.Error, ValueError) as exc:
        raise BatchInputError(f"{where}: {field} is not valid base64 ({exc})") from exc


def frame_from_json(obj: Any, where: str) -> QueryFrame:
    """A REST frame object (see the module docstring) as a QueryFrame; raises BatchInputError."""
    if not isinstance(obj, dict):
        raise BatchInputError(f"{where}: a frame must be a JSON object")
    intrinsics = obj.get("intrinsics")
    if isinstance(intrinsics, dict):
        try:
            intrinsics = tuple(float(intrinsics[k]) for k in ("fx", "fy", "cx", "cy"))
        except (KeyError, TypeError, ValueError) as exc:
            raise BatchInputError(f"{where}: intrinsics needs numbers fx, fy, cx, cy") from exc
    elif intrinsics is not None:
        raise BatchInputError(f"{where}: intrinsics must be an object {{fx, fy, cx, cy}}")
    points = obj.get("points")
    xyz = rgb = normals = None
    image_size = None
    if points is not None:
        if not isinstance(points, dict) or "xyz" not in points:
            raise BatchInputError(f"{where}: points must be an object with base64 xyz (and rgb, normals)")
        xyz = _b64(points["xyz"], where, "points.xyz")
        rgb = _b64(points["rgb"], where, "points.rgb") if points.get("rgb") else None
        normals = _b64(points["normals"], where, "points.normals") if points.get("normals") else None
        if points.get("width") is not None or points.get("height") is not None:
            image_size = (int(points.get("width") or 0), int(points.get("height") or 0))
    pose = obj.get("pose")
    try:
        frame = FrameInput(
            frame_id=None if obj.get("frame_id") is None else str(obj["frame_id"]),
            color=_b64(obj["color"], where, "color") if obj.get("color") else None,
            depth=_b64(obj["depth"], where, "depth") if obj.get("depth") else None,
            depth_scale=float(obj.get("depth_scale", FrameInput().depth_scale)),
            intrinsics=intrinsics,
            timestamp=None if obj.get("timestamp") is None else float(obj["timestamp"]),
            points_xyz=xyz,
            points_rgb=rgb,
            points_normals=normals,
            image_size=image_size,
        )
    except (TypeError, ValueError) as exc:
        raise BatchInputError(f"{where}: {exc}") from exc
    known = tuple(float(v) for v in pose) if isinstance(pose, list) and len(pose) == 16 else None
    return QueryFrame(frame, known)


def _json_frames(path: Path) -> list[Any]:
    """The frame objects of one .json file (an object, a list, or {"frames": [...]})."""
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise BatchInputError(f"{path}: not a readable JSON file ({exc})") from exc
    if isinstance(data, dict) and isinstance(data.get("frames"), list):
        return data["frames"]
    return data if isinstance(data, list) else [data]


def _jsonl_lines(path: Path) -> list[int]:
    """1-based numbers of the non-blank lines of a JSON-lines file (one frame each)."""
    try:
        with path.open("rb") as handle:
            return [n for n, line in enumerate(handle, 1) if line.strip()]
    except OSError as exc:
        raise BatchInputError(f"{path}: cannot read ({exc})") from exc


def _file_frames(path: Path) -> Iterator[QueryFrame]:
    if path.suffix == ".jsonl":
        with path.open(encoding="utf-8") as handle:
            for number, line in enumerate(handle, 1):
                if not line.strip():
                    continue
                try:
                    obj = json.loads(line)
                except json.JSONDecodeError as exc:
                    raise BatchInputError(f"{path}:{number}: not JSON ({exc})") from exc
                yield frame_from_json(obj, f"{path}:{number}")
    else:
        for k, obj in enumerate(_json_frames(path)):
            yield frame_from_json(obj, f"{path}[{k}]")


def frame_files(path: Path) -> list[Path]:
    """The frame files a FILE_OR_FOLDER argument names (a folder: its .json/.jsonl files by name)."""
    if path.is_dir():
        files = sorted(p for p in path.iterdir() if p.suffix in (".json", ".jsonl") and p.is_file())
        if not files:
            raise BatchInputError(f"{path}: no .json or .jsonl frame files in this folder")
        return files
    if not path.is_file():
        raise BatchInputError(f"{path}: no such file or folder")
    if path.suffix not in (".json", ".jsonl"):
        raise BatchInputError(f"{path}: frame files are .json or .jsonl (or pass --source for a dataset)")
    return [path]


def from_files(path: Path) -> QueryInput:
    """Queries from a frame file or a folder of them (see the module docstring)."""
    files = frame_files(path)
    count = sum(len(_jsonl_lines(f)) if f.suffix == ".jsonl" else len(_json_frames(f)) for f in files)

    def frames() -> Iterator[QueryFrame]:
        for f in files:
            yield from _file_frames(f)

    return QueryInput(count, frames())


# The Parquet form of the REST frame (one row per frame); required columns must be present.
PARQUET_SCHEMA = pa.schema(
    [
        pa.field("frame_id", pa.string(), nullable=False),
        pa.field("color", pa.binary()),
        pa.field("depth", pa.binary(), nullable=False),
        pa.field("depth_scale", pa.float64(), nullable=False),
        pa.field("fx", pa.float64(), nullable=False),
        pa.field("fy", pa.float64(), nullable=False),
        pa.field("cx", pa.float64(), nullable=False),
        pa.field("cy", pa.float64(), nullable=False),
        pa.field("width", pa.int32()),
        pa.field("height", pa.int32()),
        pa.field("pose", pa.list_(pa.float64(), 16)),
        pa.field("timestamp", pa.float64()),
    ]
)
_PARQUET_REQUIRED = tuple(f.name for f in PARQUET_SCHEMA if not f.nullable)


def _type_fits(wanted: pa.DataType, got: pa.DataType) -> bool:
    """Whether a column of type `got` reads as `wanted` without loss of meaning (any width of number,
    string or large_string, binary or large_binary, a fixed or variable list of numbers for the pose)."""
    if pa.types.is_string(wanted):
        return pa.types.is_string(got) or pa.types.is_large_string(got)
    if pa.types.is_binary(wanted):
        return pa.types.is_binary(got) or pa.types.is_large_binary(got)
    if pa.types.is_floating(wanted):
        return pa.types.is_floating(got) or pa.types.is_integer(got)
    if pa.types.is_integer(wanted):
        return pa.types.is_integer(got)
    if pa.types.is_list(wanted) or pa.types.is_fixed_size_list(wanted):
        lists = pa.types.is_list(got) or pa.types.is_fixed_size_list(got) or pa.types.is_large_list(got)
        return lists and (pa.types.is_floating(got.value_type) or pa.types.is_integer(got.value_type))
    return got == wanted


def check_parquet_schema(schema: pa.Schema, where: str) -> None:
    """Raise BatchInputError naming the first missing required column or column of the wrong type."""
    names = set(schema.names)
    for name in _PARQUET_REQUIRED:
        if name not in names:
            needed = ", ".join(_PARQUET_REQUIRED)
            raise BatchInputError(f"{where}: missing column {name!r} (a query table needs {needed})")
    for wanted in PARQUET_SCHEMA:
        if wanted.name in names and not _type_fits(wanted.type, schema.field(wanted.name).type):
            raise BatchInputError(
                f"{where}: column {wanted.name!r} is {schema.field(wanted.name).type}, expected {wanted.type}"
            )


def is_parquet(path: Path) -> bool:
    """Whether PATH names a Parquet query table: a .parquet file, or a folder holding .parquet files."""
    if path.is_dir():
        return any(p.suffix == ".parquet" and p.is_file() for p in path.iterdir())
    return path.suffix == ".parquet"


def parquet_files(path: Path) -> list[Path]:
    """The .parquet files of a table argument (a folder: its .parquet files by name), schemas checked."""
    import pyarrow.parquet as pq

    if path.is_dir():
        files = sorted(p for p in path.iterdir() if p.suffix == ".parquet" and p.is_file())
    elif path.is_file():
        files = [path]
    else:
        raise BatchInputError(f"{path}: no such file or folder")
    for f in files:
        try:
            schema = pq.read_schema(f)
        except (OSError, pa.ArrowException) as exc:
            raise BatchInputError(f"{f}: not a readable Parquet file ({exc})") from exc
        check_parquet_schema(schema, str(f))
    return files


def frame_from_row(row: dict[str, Any], where: str) -> QueryFrame:
    """One row of a query table (`PARQUET_SCHEMA`, as `Table.to_pylist` gives it) as a QueryFrame."""
    for name in _PARQUET_REQUIRED:
        if row.get(name) is None:
            raise BatchInputError(f"{where}: {name} is null")
    pose = row.get("pose")
    if pose is not None and len(pose) != 16:
        raise BatchInputError(f"{where}: pose has {len(pose)} numbers, expected 16")
    width, height = row.get("width"), row.get("height")
    frame = FrameInput(
        frame_id=str(row["frame_id"]),
        color=row.get("color") or None,
        depth=row["depth"],
        depth_scale=float(row["depth_scale"]),
        intrinsics=tuple(float(row[k]) for k in ("fx", "fy", "cx", "cy")),
        timestamp=None if row.get("timestamp") is None else float(row["timestamp"]),
        image_size=None if width is None or height is None else (int(width), int(height)),
    )
    return QueryFrame(frame, None if pose is None else tuple(float(v) for v in pose))


def _present_columns(schema: pa.Schema) -> list[str]:
    return [f.name for f in PARQUET_SCHEMA if f.name in schema.names]


def read_row_group(path: Path, row_group: int) -> tuple[pa.Table, int]:
    """One row group of one table file (our columns only) and the file row number of its first row."""
    import pyarrow.parquet as pq

    handle = pq.ParquetFile(path)
    first = sum(handle.metadata.row_group(g).num_rows for g in range(row_group))
    return handle.read_row_group(row_group, columns=_present_columns(handle.schema_arrow)), first


def parquet_rows(path: Path, row_group: int) -> list[QueryFrame]:
    """The frames of one row group of one table file."""
    table, first = read_row_group(path, row_group)
    return [frame_from_row(row, f"{path}:row {first + k}") for k, row in enumerate(table.to_pylist())]


def from_parquet(path: Path) -> QueryInput:
    """Queries from a Parquet table (a file or a folder of them), in file then row order."""
    import pyarrow.parquet as pq

    files = parquet_files(path)
    count = sum(pq.ParquetFile(f).metadata.num_rows for f in files)

    def frames() -> Iterator[QueryFrame]:
        for f in files:
            for group in range(pq.ParquetFile(f).num_row_groups):
                yield from parquet_rows(f, group)

    return QueryInput(count, frames())


def from_path(path: Path) -> QueryInput:
    """Queries from PATH without --source: a Parquet table, else frame JSON files (picked by path)."""
    return from_parquet(path) if is_parquet(path) else from_files(path)


def encode_depth_png(depth: np.ndarray) -> bytes:
    """depth [H x W] (uint16, or float units that fit 16 bits) -> 16-bit PNG bytes."""
    from PIL import Image

    buffer = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(np.clip(np.rint(depth), 0, 65535).astype(np.uint16))).save(
        buffer, format="PNG"
    )
    return buffer.getvalue()


def encode_color_jpeg(color: np.ndarray, quality: int = 95) -> bytes:
    """color [H x W x 3] uint8 RGB -> JPEG bytes."""
    from PIL import Image

    buffer = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(color, dtype=np.uint8)).save(buffer, format="JPEG", quality=quality)
    return buffer.getvalue()


def from_source(
    name: str, path: Path, *, stride: int = 1, limit: int | None = None, indices: list[int] | None = None
) -> QueryInput:
    """Queries from a dataset folder read by the ``name`` reader: every ``stride``-th frame, at most ``limit``
    (or exactly the frames at ``indices``, in that order).

    Raises BatchInputError for an unknown reader or a folder that does not follow its layout.
    """
    from model.data.errors import DatasetFormatError, UnknownSourceError
    from model.data.sources import open_source

    try:
        source = open_source(name, path)
    except (UnknownSourceError, DatasetFormatError, FileNotFoundError, NotADirectoryError) as exc:
        raise BatchInputError(f"{path}: {exc}") from exc
    if indices is None:
        indices = list(range(0, len(source), max(1, stride)))
    if limit is not None:
        indices = indices[: max(0, limit)]

    return QueryInput(len(indices), (query_frame(source[index]) for index in indices))


def query_frame(rgbd) -> QueryFrame:  # noqa: ANN001 - an RGBDFrame of a dataset reader
    """A dataset frame encoded for the wire (JPEG colour, PNG depth) with its known pose."""
    k = rgbd.intrinsics
    frame = FrameInput(
        frame_id=rgbd.frame_id,
        color=None if rgbd.color is None else encode_color_jpeg(rgbd.color),
        depth=encode_depth_png(rgbd.depth),
        depth_scale=float(rgbd.depth_scale),
        intrinsics=(k.fx, k.fy, k.cx, k.cy),
        timestamp=rgbd.timestamp,
    )
    pose = None if rgbd.pose is None else tuple(float(v) for v in np.asarray(rgbd.pose).reshape(16))
    return QueryFrame(frame, pose)
