"""Cached FPS pyramids of a scene's frame records, so training builds batches without running FPS + kNN.

FPS + kNN cost ~25-90 ms per frame on this machine, more than a training step spends per frame, while a
frame's pyramid depends only on its stored xyz and the PyramidConfig: the pyramid is computed once per
scene and pyramid config and memory-mapped afterwards. Rigid motions of the xyz (the training
augmentation) leave the pyramid unchanged up to float ties, so augmented frames reuse it too.

Layout: ``<cache_root>/pyramid-<key>/<scene>/`` with one .npy per table, every row a frame of the
scene's records:

    idx_s.npy         [F x n_s] int16             s = 1..L: level s as indices into level 0
    edges_s.npy       [F x n_{s+1} x K_s] int16   s = 0..L-1
    self_edges_s.npy  [F x n_{s+1} x K_s] int16   s = 0..L-1
    meta.json         the PyramidConfig, and the size and mtime of the points.npy it was built from

key = the first 12 hex digits of sha256 of the PyramidConfig's canonical JSON. int16 holds any index
below 32768 (level 0 has 3000 points) and quarters the size of int64 tables (~0.4 MB per frame).
A cache whose meta.json disagrees with the records (rebuilt dataset, other config) is rebuilt.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from model.config_json import canonical_json, config_to_dict
from model.data.build.records import FRAMES_DIR, FrameRecords
from model.geometry.pyramid import PyramidConfig, build_pyramid


def cache_key(cfg: PyramidConfig) -> str:
    """12 hex digits identifying a pyramid config."""
    return hashlib.sha256(canonical_json(cfg).encode()).hexdigest()[:12]


def table_names(num_levels: int) -> tuple[str, ...]:
    """The tables a pyramid of num_levels levels below the input needs, in batch-key order."""
    return (
        *(f"idx_{s}" for s in range(1, num_levels + 1)),
        *(f"edges_{s}" for s in range(num_levels)),
        *(f"self_edges_{s}" for s in range(num_levels)),
    )


@dataclass(frozen=True, eq=False)
class PyramidTables:
    """A scene's cached pyramid tables (memory-mapped int16), by batch key; rows follow the records."""

    tables: dict[str, np.ndarray]

    def frame(self, row: int) -> dict[str, np.ndarray]:
        """The tables of one frame as int64 arrays, keyed like model.batch (idx_s, edges_s, self_edges_s)."""
        return {key: np.asarray(table[row], dtype=np.int64) for key, table in self.tables.items()}


def _source_stamp(scene_dir: Path) -> dict[str, int]:
    stat = (scene_dir / FRAMES_DIR / "points.npy").stat()
    return {"points_size": int(stat.st_size), "points_mtime_ns": int(stat.st_mtime_ns)}


def _meta(cfg: PyramidConfig, scene_dir: Path, frames: int) -> dict[str, object]:
    return {"pyramid": config_to_dict(cfg), "frames": frames, **_source_stamp(scene_dir)}


def scene_pyramids(
    scene_dir: Path,
    records: FrameRecords,
    cfg: PyramidConfig,
    cache_root: Path,
    log: bool = True,
) -> PyramidTables:
    """The pyramid tables of every frame of a scene, from the cache or computed now and cached.

    scene_dir: the scene folder (holds frames/); records: its FrameRecords; cache_root: the folder that
    holds ``pyramid-<key>/``. Concurrent builders are safe: each writes a private folder and renames it.
    """
    folder = Path(cache_root) / f"pyramid-{cache_key(cfg)}" / scene_dir.name
    names = table_names(len(cfg.sizes))
    want = _meta(cfg, scene_dir, len(records))
    meta_path = folder / "meta.json"
    if meta_path.is_file() and json.loads(meta_path.read_text()) == want:
        return PyramidTables({n: np.load(folder / f"{n}.npy", mmap_mode="r") for n in names})
    started = time.perf_counter()
    frames = len(records)
    out: dict[str, np.ndarray] = {}
    for row in range(frames):
        xyz = np.asarray(records.points[row], dtype=np.float32)
        pyr = build_pyramid(xyz, cfg)
        levels = len(cfg.sizes)
        values = [*(pyr.absolute[s] for s in range(1, levels + 1)), *pyr.edges, *pyr.self_edges]
        for name, value in zip(names, values, strict=True):
            if name not in out:
                out[name] = np.zeros((frames, *value.shape), dtype=np.int16)
            out[name][row] = value
    tmp = folder.with_name(f".{folder.name}.tmp-{os.getpid()}")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    for name, value in out.items():
        np.save(tmp / f"{name}.npy", value, allow_pickle=False)
    (tmp / "meta.json").write_text(json.dumps(want, sort_keys=True))
    shutil.rmtree(folder, ignore_errors=True)
    os.replace(tmp, folder)
    if log:
        print(
            f"pyramid cache: {scene_dir.name}: {frames} frames in {time.perf_counter() - started:.1f} s",
            file=sys.stderr,
        )
    return PyramidTables({n: np.load(folder / f"{n}.npy", mmap_mode="r") for n in names})
