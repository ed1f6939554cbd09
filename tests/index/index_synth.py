"""Deterministic synthetic frame records for the index tests (content is a pure function of the id).

Importable both by the tests (conftest puts this folder on sys.path) and by the child processes of
the crash and concurrency tests, which regenerate the same records to check what they read.
"""

from __future__ import annotations

import hashlib

import numpy as np

from index import FrameRecord, Intrinsics, MapConfig

FINGERPRINT = "test-model-0001"
TINY = MapConfig(
    model_fingerprint=FINGERPRINT, descriptor_dim=16, num_centres=8, centre_dim=16, max_points=64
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
    frame_id: str, config: MapConfig = TINY, generation: int = 0, n_points: int | None = None
) -> FrameRecord:
    """The record of `frame_id` (different `generation`s give different content for the same id)."""
    rng = _rng(frame_id, generation)
    desc = rng.standard_normal(config.descriptor_dim).astype(np.float32)
    desc /= np.linalg.norm(desc)
    n = int(rng.integers(0, config.max_points + 1)) if n_points is None else n_points
    return FrameRecord(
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
    )
