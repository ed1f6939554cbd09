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

A map created with keypoints (`MapConfig.keypoint_bytes` = B > 0) has three more columns; a map
without them has exactly the columns above (maps written before keypoints existed are such maps):

  kp_xyz            list<fixed_size_list<float32>[3]>   keypoint positions [K x 3], camera frame
  kp_desc           list<fixed_size_list<uint8>[B]>     binary descriptors [K x B]
  keypoints_digest  fixed_size_binary[16]
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pyarrow as pa

from index.config import MapConfig
from index.digests import (
    DIGEST_SIZE,
    centres_digest,
    descriptor_digest,
    ident_digest,
    keypoints_digest,
    record_digest,
)
from index.records import POINT_CHANNELS, FrameRecord, Intrinsics, Keypoints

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
# What `fetch_keypoints` reads, and exactly what the "keypoints" digest covers (keypoint maps only).
KEYPOINT_COLUMNS = ["key", "kp_xyz", "kp_desc", "keypoints_digest"]

# The digest groups every map has, in the order full reads check them.
BASE_DIGEST_GROUPS = ("ident", "descriptor", "centres", "record")


def digest_groups(config: MapConfig) -> tuple[str, ...]:
    """The digest groups of a map of this config: the base four, plus "keypoints" if it stores them."""
    return (*BASE_DIGEST_GROUPS, "keypoints") if config.has_keypoints else BASE_DIGEST_GROUPS


def arrow_schema(config: MapConfig) -> pa.Schema:
    """The record schema for a map of this config (see the module docstring)."""
    digest = pa.binary(DIGEST_SIZE)
    fields = [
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
        pa.field("centres", pa.list_(pa.float16(), config.num_centres * config.centre_dim), nullable=False),
        pa.field("centre_xyz", pa.list_(pa.float32(), config.num_centres * 3), nullable=False),
        pa.field("points", pa.list_(pa.list_(pa.float16(), POINT_CHANNELS)), nullable=False),
        pa.field("ident_digest", digest, nullable=False),
        pa.field("descriptor_digest", digest, nullable=False),
        pa.field("centres_digest", digest, nullable=False),
        pa.field("record_digest", digest, nullable=False),
    ]
    if config.has_keypoints:
        fields += [
            pa.field("kp_xyz", pa.list_(pa.list_(pa.float32(), 3)), nullable=False),
            pa.field("kp_desc", pa.list_(pa.list_(pa.uint8(), config.keypoint_bytes)), nullable=False),
            pa.field("keypoints_digest", digest, nullable=False),
        ]
    return pa.schema(fields)


def _fixed(values: np.ndarray, width: int, type_: pa.DataType) -> pa.FixedSizeListArray:
    return pa.FixedSizeListArray.from_arrays(pa.array(values.reshape(-1), type=type_), width)


def _list_of_rows(rows: list[np.ndarray], width: int, dtype: type, type_: pa.DataType) -> pa.ListArray:
    """list<fixed_size_list<type_>[width]> of one [n_i x width] array per row."""
    offsets = np.zeros(len(rows) + 1, dtype=np.int32)
    np.cumsum([r.shape[0] for r in rows], out=offsets[1:])
    flat = np.concatenate(rows).reshape(-1) if offsets[-1] else np.zeros(0, dtype=dtype)
    inner = pa.FixedSizeListArray.from_arrays(pa.array(flat, type=type_), width)
    return pa.ListArray.from_arrays(pa.array(offsets), inner)


def records_to_table(records: list[FrameRecord], keys: np.ndarray, config: MapConfig) -> pa.Table:
    """Arrow table of validated records (see `records.normalize_record`) with their keys and digests.

    For a map with keypoints every record carries a `Keypoints` (normalize_record sees to it).
    """
    n = len(records)
    intr = [r.intrinsics for r in records]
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
        "points": _list_of_rows([r.points for r in records], POINT_CHANNELS, np.float16, pa.float16()),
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
    if config.has_keypoints:
        kps = [r.keypoints for r in records]
        columns["kp_xyz"] = _list_of_rows([k.xyz for k in kps], 3, np.float32, pa.float32())
        columns["kp_desc"] = _list_of_rows(
            [k.descriptors for k in kps], config.keypoint_bytes, np.uint8, pa.uint8()
        )
        columns["keypoints_digest"] = pa.array(
            [keypoints_digest(key, k.xyz, k.descriptors) for key, k in zip(keys, kps, strict=True)],
            pa.binary(DIGEST_SIZE),
        )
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


def rows_of(table: pa.Table, name: str, dtype: type, width: int) -> list[np.ndarray]:
    """A list<fixed_size_list[width]> column as one [n_i x width] array per row (views of one buffer).

    `offsets` of a (possibly sliced) list array index its whole, unsliced `values`, and `flatten` of
    those values honours their own offset, so the pair is consistent however the column was sliced.
    """
    col = _column(table, name)
    offsets = col.offsets.to_numpy(zero_copy_only=False)
    flat = np.asarray(col.values.flatten().to_numpy(zero_copy_only=False), dtype=dtype).reshape(-1, width)
    return [flat[offsets[i] : offsets[i + 1]] for i in range(len(col))]


def points_of(table: pa.Table) -> list[np.ndarray]:
    """The points column as one [P x 9] float16 array per row."""
    return rows_of(table, "points", np.float16, POINT_CHANNELS)


def keypoints_of(table: pa.Table, config: MapConfig) -> list[Keypoints]:
    """The keypoint columns as one `Keypoints` per row (arrays read-only); keypoint maps only."""
    xyz = rows_of(table, "kp_xyz", np.float32, 3)
    desc = rows_of(table, "kp_desc", np.uint8, config.keypoint_bytes)
    out = []
    for x, d in zip(xyz, desc, strict=True):
        x.setflags(write=False)
        d.setflags(write=False)
        out.append(Keypoints(x, d))
    return out


def bad_keypoint_rows(table: pa.Table, keypoints: list[Keypoints]) -> list[int]:
    """Keys of the rows of `table` (holding `KEYPOINT_COLUMNS`) whose keypoints digest does not verify,
    given those rows already decoded by `keypoints_of` (saves decoding them twice)."""
    keys = _column(table, "key").to_numpy(zero_copy_only=False)
    stored = digests_of(table, "keypoints_digest")
    return [
        int(k)
        for k, s, kp in zip(keys, stored, keypoints, strict=True)
        if s != keypoints_digest(k, kp.xyz, kp.descriptors)
    ]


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
    keypoints = keypoints_of(table, config) if config.has_keypoints else [None] * table.num_rows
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
            keypoints=keypoints[i],
        )
        for i in range(table.num_rows)
    ]


def bad_rows(table: pa.Table, group: str, config: MapConfig) -> list[int]:
    """Keys of the rows of `table` whose `group` digest (see `index.digests`) does not verify.

    `table` must hold the group's columns (`IDENT_COLUMNS`, `DESCRIPTOR_COLUMNS`, `CENTRES_COLUMNS`,
    `GEOMETRY_COLUMNS`, `KEYPOINT_COLUMNS`).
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
    elif group == "keypoints":
        if not config.has_keypoints:
            raise ValueError("this map stores no keypoints: it has no keypoints digest")
        return bad_keypoint_rows(table, keypoints_of(table, config))
    else:
        raise ValueError(f"unknown digest group {group!r}")
    return [int(k) for k, s, c in zip(keys, stored, computed, strict=True) if s != c]
