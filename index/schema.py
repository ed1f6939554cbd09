"""The Arrow/Lance schema of frame records, and conversion between `FrameRecord`s and Arrow tables.

One row per frame. Arrays are Arrow fixed-size lists (flattened row-major) so the table is readable
by any Arrow tool (Ray Data, DuckDB, pandas) without our code; points are a list of 9-float rows.

  key            int64                           FAISS id, unique, never reused within a map
  frame_id       string                          API id, unique per map
  timestamp      float64 (nullable)              seconds
  model_fingerprint string
  pose           fixed_size_list<float64>[16]    row-major 4x4 camera->map
  fx fy cx cy    float64; width height int32
  descriptor     fixed_size_list<float32>[D]
  centres        fixed_size_list<float16>[C*Dc]  row-major [C x Dc]
  centre_xyz     fixed_size_list<float32>[C*3]
  points         list<fixed_size_list<float16>[9]>
  *_digest       fixed_size_binary[16]           see `index.digests`
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from index.config import MapConfig
from index.digests import (
    DIGEST_SIZE,
    centres_digest,
    descriptor_digest,
    ident_digest,
    record_digest,
)
from index.records import POINT_CHANNELS, FrameRecord, Intrinsics

IDENT_COLUMNS = ["key", "frame_id", "ident_digest"]
DESCRIPTOR_COLUMNS = ["key", "descriptor", "descriptor_digest"]
CENTRES_COLUMNS = ["key", "centres", "centre_xyz", "centres_digest"]
# What pose refinement reads, and exactly what the "record" digest covers.
GEOMETRY_COLUMNS = [
    "key",
    "frame_id",
    "timestamp",
    "model_fingerprint",
    "pose",
    "fx",
    "fy",
    "cx",
    "cy",
    "width",
    "height",
    "points",
    "record_digest",
]


def arrow_schema(config: MapConfig) -> pa.Schema:
    """The record schema for a map of this config."""
    digest = pa.binary(DIGEST_SIZE)
    return pa.schema(
        [
            pa.field("key", pa.int64(), nullable=False),
            pa.field("frame_id", pa.string(), nullable=False),
            pa.field("timestamp", pa.float64()),
            pa.field("model_fingerprint", pa.string(), nullable=False),
            pa.field("pose", pa.list_(pa.float64(), 16), nullable=False),
            pa.field("fx", pa.float64(), nullable=False),
            pa.field("fy", pa.float64(), nullable=False),
            pa.field("cx", pa.float64(), nullable=False),
            pa.field("cy", pa.float64(), nullable=False),
            pa.field("width", pa.int32(), nullable=False),
            pa.field("height", pa.int32(), nullable=False),
            pa.field("descriptor", pa.list_(pa.float32(), config.descriptor_dim), nullable=False),
            pa.field(
                "centres", pa.list_(pa.float16(), config.num_centres * config.centre_dim), nullable=False
            ),
            pa.field("centre_xyz", pa.list_(pa.float32(), config.num_centres * 3), nullable=False),
            pa.field("points", pa.list_(pa.list_(pa.float16(), POINT_CHANNELS)), nullable=False),
            pa.field("ident_digest", digest, nullable=False),
            pa.field("descriptor_digest", digest, nullable=False),
            pa.field("centres_digest", digest, nullable=False),
            pa.field("record_digest", digest, nullable=False),
        ]
    )


def _fixed(values: np.ndarray, width: int, type_: pa.DataType) -> pa.FixedSizeListArray:
    return pa.FixedSizeListArray.from_arrays(pa.array(values.reshape(-1), type=type_), width)


def records_to_table(records: list[FrameRecord], keys: np.ndarray, config: MapConfig) -> pa.Table:
    """Arrow table of validated records (see `records.normalize_record`) with their keys and digests."""
    n = len(records)
    intr = [r.intrinsics for r in records]
    points = [r.points for r in records]
    offsets = np.zeros(n + 1, dtype=np.int32)
    np.cumsum([p.shape[0] for p in points], out=offsets[1:])
    flat_points = np.concatenate(points).reshape(-1) if offsets[-1] else np.zeros(0, dtype=np.float16)
    inner = pa.FixedSizeListArray.from_arrays(pa.array(flat_points, type=pa.float16()), POINT_CHANNELS)
    columns = {
        "key": pa.array(keys, type=pa.int64()),
        "frame_id": pa.array([r.frame_id for r in records], type=pa.string()),
        "timestamp": pa.array([r.timestamp for r in records], type=pa.float64()),
        "model_fingerprint": pa.array([r.model_fingerprint for r in records], type=pa.string()),
        "pose": _fixed(np.stack([r.pose for r in records]) if n else np.zeros(0), 16, pa.float64()),
        "fx": pa.array([k.fx for k in intr], type=pa.float64()),
        "fy": pa.array([k.fy for k in intr], type=pa.float64()),
        "cx": pa.array([k.cx for k in intr], type=pa.float64()),
        "cy": pa.array([k.cy for k in intr], type=pa.float64()),
        "width": pa.array([k.width for k in intr], type=pa.int32()),
        "height": pa.array([k.height for k in intr], type=pa.int32()),
        "descriptor": _fixed(
            np.stack([r.descriptor for r in records]) if n else np.zeros(0, np.float32),
            config.descriptor_dim,
            pa.float32(),
        ),
        "centres": _fixed(
            np.stack([r.centres for r in records]) if n else np.zeros(0, np.float16),
            config.num_centres * config.centre_dim,
            pa.float16(),
        ),
        "centre_xyz": _fixed(
            np.stack([r.centre_xyz for r in records]) if n else np.zeros(0, np.float32),
            config.num_centres * 3,
            pa.float32(),
        ),
        "points": pa.ListArray.from_arrays(pa.array(offsets), inner),
        "ident_digest": pa.array(
            [ident_digest(k, r.frame_id) for k, r in zip(keys, records, strict=True)], pa.binary(DIGEST_SIZE)
        ),
        "descriptor_digest": pa.array(
            [descriptor_digest(k, r.descriptor) for k, r in zip(keys, records, strict=True)],
            pa.binary(DIGEST_SIZE),
        ),
        "centres_digest": pa.array(
            [centres_digest(k, r.centres, r.centre_xyz) for k, r in zip(keys, records, strict=True)],
            pa.binary(DIGEST_SIZE),
        ),
        "record_digest": pa.array(
            [
                record_digest(
                    k,
                    r.frame_id,
                    r.timestamp,
                    r.model_fingerprint,
                    r.pose,
                    (
                        r.intrinsics.fx,
                        r.intrinsics.fy,
                        r.intrinsics.cx,
                        r.intrinsics.cy,
                        r.intrinsics.width,
                        r.intrinsics.height,
                    ),
                    r.points,
                )
                for k, r in zip(keys, records, strict=True)
            ],
            pa.binary(DIGEST_SIZE),
        ),
    }
    return pa.Table.from_pydict(columns, schema=arrow_schema(config))


def _column(table: pa.Table, name: str) -> pa.Array:
    col = table.column(name)
    return col.combine_chunks() if isinstance(col, pa.ChunkedArray) else col


def fixed_to_numpy(table: pa.Table, name: str, dtype: type, shape: tuple[int, ...]) -> np.ndarray:
    """A fixed-size-list column as an array [N, *shape] (`flatten` honours slice offsets)."""
    values = _column(table, name).flatten().to_numpy(zero_copy_only=False)
    return np.asarray(values, dtype=dtype).reshape((table.num_rows, *shape))


def digests_of(table: pa.Table, name: str) -> list[bytes]:
    """A digest column as Python bytes."""
    return _column(table, name).to_pylist()


def points_of(table: pa.Table) -> list[np.ndarray]:
    """The points column as one [P x 9] float16 array per row."""
    col = _column(table, "points")
    lengths = pc.list_value_length(col).to_numpy(zero_copy_only=False).astype(np.int64)
    flat = np.asarray(col.flatten().flatten().to_numpy(zero_copy_only=False), dtype=np.float16)
    flat = flat.reshape(-1, POINT_CHANNELS)
    bounds = np.concatenate([[0], np.cumsum(lengths)])
    return [flat[bounds[i] : bounds[i + 1]] for i in range(len(lengths))]


@dataclass(frozen=True)
class GeometryColumns:
    """The "record"-digest columns of N rows: poses [N x 4 x 4] float64, points [P_i x 9] float16 each."""

    frame_ids: list[str]
    timestamps: list[float | None]
    fingerprints: list[str]
    poses: np.ndarray
    intrinsics: list[Intrinsics]
    points: list[np.ndarray]


def geometry_of(table: pa.Table) -> GeometryColumns:
    """The `GEOMETRY_COLUMNS` of a table (arrays read-only)."""
    pose = fixed_to_numpy(table, "pose", np.float64, (4, 4))
    pose.setflags(write=False)
    points = points_of(table)
    for a in points:
        a.setflags(write=False)
    cols = {
        name: _column(table, name).to_pylist()
        for name in ("frame_id", "timestamp", "model_fingerprint", "fx", "fy", "cx", "cy", "width", "height")
    }
    intrinsics = [
        Intrinsics(fx, fy, cx, cy, w, h)
        for fx, fy, cx, cy, w, h in zip(
            cols["fx"], cols["fy"], cols["cx"], cols["cy"], cols["width"], cols["height"], strict=True
        )
    ]
    return GeometryColumns(
        cols["frame_id"], cols["timestamp"], cols["model_fingerprint"], pose, intrinsics, points
    )


def table_to_records(table: pa.Table, config: MapConfig) -> list[FrameRecord]:
    """Rows of a full-schema table as `FrameRecord`s (arrays read-only)."""
    geo = geometry_of(table)
    desc = fixed_to_numpy(table, "descriptor", np.float32, (config.descriptor_dim,))
    centres = fixed_to_numpy(table, "centres", np.float16, (config.num_centres, config.centre_dim))
    xyz = fixed_to_numpy(table, "centre_xyz", np.float32, (config.num_centres, 3))
    for a in (desc, centres, xyz):
        a.setflags(write=False)
    return [
        FrameRecord(
            frame_id=geo.frame_ids[i],
            pose=geo.poses[i],
            intrinsics=geo.intrinsics[i],
            model_fingerprint=geo.fingerprints[i],
            descriptor=desc[i],
            centres=centres[i],
            centre_xyz=xyz[i],
            points=geo.points[i],
            timestamp=geo.timestamps[i],
        )
        for i in range(table.num_rows)
    ]


def bad_rows(table: pa.Table, group: str, config: MapConfig) -> list[int]:
    """Keys of the rows of `table` whose `group` digest (see `index.digests`) does not verify.

    `table` must hold the group's columns (`IDENT_COLUMNS`, `DESCRIPTOR_COLUMNS`, `CENTRES_COLUMNS`,
    `GEOMETRY_COLUMNS`).
    """
    keys = _column(table, "key").to_numpy(zero_copy_only=False)
    if group == "ident":
        ids = _column(table, "frame_id").to_pylist()
        stored = digests_of(table, "ident_digest")
        computed = [ident_digest(k, f) for k, f in zip(keys, ids, strict=True)]
    elif group == "descriptor":
        desc = fixed_to_numpy(table, "descriptor", np.float32, (config.descriptor_dim,))
        stored = digests_of(table, "descriptor_digest")
        computed = [descriptor_digest(k, d) for k, d in zip(keys, desc, strict=True)]
    elif group == "centres":
        centres = fixed_to_numpy(table, "centres", np.float16, (config.num_centres, config.centre_dim))
        xyz = fixed_to_numpy(table, "centre_xyz", np.float32, (config.num_centres, 3))
        stored = digests_of(table, "centres_digest")
        computed = [centres_digest(k, c, x) for k, c, x in zip(keys, centres, xyz, strict=True)]
    elif group == "record":
        geo = geometry_of(table)
        stored = digests_of(table, "record_digest")
        computed = [
            record_digest(
                k,
                geo.frame_ids[i],
                geo.timestamps[i],
                geo.fingerprints[i],
                geo.poses[i],
                (intr.fx, intr.fy, intr.cx, intr.cy, intr.width, intr.height),
                geo.points[i],
            )
            for i, (k, intr) in enumerate(zip(keys, geo.intrinsics, strict=True))
        ]
    else:
        raise ValueError(f"unknown digest group {group!r}")
    return [int(k) for k, s, c in zip(keys, stored, computed, strict=True) if s != c]
