"""Deterministic synthetic frame records for the index tests (content is a pure function of the id).

Importable both by the tests (conftest puts this folder on sys.path) and by the child processes of
the crash and concurrency tests, which regenerate the same records to check what they read.
"""

from __future__ import annotations

import dataclasses
import hashlib

import numpy as np

from index import FrameRecord, Intrinsics, Keypoints, MapConfig

FINGERPRINT = "test-model-0001"
TINY = MapConfig(
    model_fingerprint=FINGERPRINT, descriptor_dim=16, num_centres=8, centre_dim=16, max_points=64
)
# TINY with keypoints: ORB-sized (32-byte) descriptors, <= 40 per frame.
TINY_KP = MapConfig(
    model_fingerprint=FINGERPRINT,
    descriptor_dim=16,
    num_centres=8,
    centre_dim=16,
    max_points=64,
    keypoint_bytes=32,
    max_keypoints=40,
)


def _rng(frame_id: str, generation: int) -> np.random.Generator:
    seed = int.from_bytes(
        hashlib.blake2b(f"{frame_id}/{generation}".encode(), digest_size=8).digest(), "little"
    )
    return np.random.default_rng(seed)


def random_pose(rng: np.random.Generator) -> np.ndarray:
    """A random rigid camera->map transform."""
    q, _ = np.linalg.qr(rng.standard_normal((3, 3)))
    if np.linalg.det(q) < 0:
        q[:, 0] = -q[:, 0]
    pose = np.eye(4)
    pose[:3, :3] = q
    pose[:3, 3] = rng.uniform(-5, 5, 3)
    return pose


def make_record(
    frame_id: str,
    config: MapConfig = TINY,
    generation: int = 0,
    n_points: int | None = None,
    n_keypoints: int | None = None,
) -> FrameRecord:
    """The record of `frame_id` (different `generation`s give different content for the same id).

    For a config with keypoints it carries `Keypoints` too (drawn after everything else, so the other
    fields are those of the same id in a map without keypoints); for one without, None.
    """
    rng = _rng(frame_id, generation)
    desc = rng.standard_normal(config.descriptor_dim).astype(np.float32)
    desc /= np.linalg.norm(desc)
    n = int(rng.integers(0, config.max_points + 1)) if n_points is None else n_points
    record = FrameRecord(
        frame_id=frame_id,
        pose=random_pose(rng),
        intrinsics=Intrinsics(fx=525.0, fy=525.0, cx=319.5, cy=239.5, width=640, height=480),
        model_fingerprint=config.model_fingerprint,
        descriptor=desc,
        centres=rng.standard_normal((config.num_centres, config.centre_dim)).astype(np.float16),
        centre_xyz=rng.uniform(-3, 3, (config.num_centres, 3)).astype(np.float32),
        points=rng.uniform(-1, 1, (n, 9)).astype(np.float16),
        timestamp=float(rng.uniform(0, 1e9)),
    )
    if not config.keypoint_bytes:
        return record
    k = int(rng.integers(0, config.max_keypoints + 1)) if n_keypoints is None else n_keypoints
    keypoints = Keypoints(
        xyz=rng.uniform(-4, 4, (k, 3)).astype(np.float32),
        descriptors=rng.integers(0, 256, (k, config.keypoint_bytes), dtype=np.uint8),
    )
    return dataclasses.replace(record, keypoints=keypoints)


def same_keypoints(a: Keypoints | None, b: Keypoints | None) -> bool:
    """Both None, or both with exactly equal arrays (dtypes included)."""
    if a is None or b is None:
        return a is None and b is None
    return all(
        x.dtype == y.dtype and np.array_equal(x, y)
        for x, y in ((a.xyz, b.xyz), (a.descriptors, b.descriptors))
    )


def same_record(a: FrameRecord, b: FrameRecord) -> bool:
    """Field-by-field equality of two records (arrays exactly)."""
    return (
        a.frame_id == b.frame_id
        and a.intrinsics == b.intrinsics
        and a.model_fingerprint == b.model_fingerprint
        and a.timestamp == b.timestamp
        and all(
            np.array_equal(np.asarray(getattr(a, f)), np.asarray(getattr(b, f)))
            for f in ("pose", "descriptor", "centres", "centre_xyz", "points")
        )
        and same_keypoints(a.keypoints, b.keypoints)
    )
