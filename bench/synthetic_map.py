"""Synthetic frame records that give a map its size for the localize benchmarks (REST and gRPC)."""

from __future__ import annotations

import numpy as np

from index import FrameRecord, Intrinsics, Keypoints, Map


def append_synthetic_frames(m: Map, frames: int, points: int, seed: int = 0, batch: int = 1000) -> None:
    """Add `frames` records with random unit descriptors and centres (shapes from the map's config), in
    commits of `batch`; ids synthetic-000000, ...; in a keypoint map each gets `max_keypoints` random
    keypoints (what the store reads per verified candidate)."""
    cfg = m.config
    rng = np.random.default_rng(seed)
    k = Intrinsics(517.3, 516.5, 318.6, 255.3, 640, 480)
    for start in range(0, frames, batch):
        n = min(batch, frames - start)
        desc = rng.standard_normal((n, cfg.descriptor_dim), dtype=np.float32)
        desc /= np.linalg.norm(desc, axis=1, keepdims=True)
        centres = rng.standard_normal((n, cfg.num_centres, cfg.centre_dim), dtype=np.float32)
        centres /= np.linalg.norm(centres, axis=2, keepdims=True)
        xyz = rng.uniform(-3, 3, (n, cfg.num_centres, 3)).astype(np.float32)
        pts = rng.uniform(-1, 1, (n, min(points, cfg.max_points), 9)).astype(np.float16)
        kps = [None] * n
        if cfg.keypoint_bytes:
            kps = [
                Keypoints(
                    rng.uniform(-2, 2, (cfg.max_keypoints, 3)).astype(np.float32),
                    rng.integers(0, 256, (cfg.max_keypoints, cfg.keypoint_bytes), dtype=np.uint8),
                )
                for _ in range(n)
            ]
        m.add_frames(
            [
                FrameRecord(
                    frame_id=f"synthetic-{start + i:06d}",
                    pose=np.eye(4),
                    intrinsics=k,
                    model_fingerprint=cfg.model_fingerprint,
                    descriptor=desc[i],
                    centres=centres[i].astype(np.float16),
                    centre_xyz=xyz[i],
                    points=pts[i],
                    keypoints=kps[i],
                )
                for i in range(n)
            ]
        )
