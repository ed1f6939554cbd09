"""Build one scene folder: Algorithm 1 keyframes, their records, coverage, labels and database.

Steps for a scene (spec 6, 11.7), in one walk over its frames:
  1. every frame: depth -> oriented world voxel set (voxelsets.py);
  2. Algorithm 1 (keyframes.py); a candidate keyframe is read with colour and preprocessed with the
     shared preprocessing (model.geometry.preprocess: 3000 points + normals, camera coordinates); a
     frame the preprocessing rejects as too little geometry is skipped;
  3. the keyframes' coverage matrix, positives / negatives (labels.py) and database (database.py);
  4. write frames/ (records.py), coverage.npy, labels.json (labelfile.py) and scene.json.

Folder ``scenes/<name>/``::

    labels.json    the labels (schema in labelfile.py)
    coverage.npy   [K x K] float32, row i = coverage(i -> j) over the K frames of labels.json
    frames/*.npy   the frame records (records.py)
    scene.json     how the scene was built: fingerprint, counts, skipped frames, seconds per stage

Atomic: the scene is built in ``scenes/.<name>.tmp-<pid>`` and renamed into place at the end, so a
crash or a bad input never leaves a partial scene folder. A finished scene whose fingerprint (the
format, its input and every option that changes its content) matches is skipped; a stale one is rebuilt
and replaced; when only its similar scenes changed, labels.json alone is rewritten.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import time
from collections.abc import Iterable, Iterator
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

from model.data.build.config import BuildConfig
from model.data.build.database import database_frames
from model.data.build.frameoverlap import coverage_matrix
from model.data.build.inputs import SceneInput
from model.data.build.keyframes import KeyframeSelector
from model.data.build.labelfile import (
    FrameLabels,
    SceneLabels,
    read_labels,
    write_json_atomic,
    write_labels,
)
from model.data.build.labels import label_pairs
from model.data.build.progress import progress
from model.data.build.records import make_records, write_records
from model.data.build.voxelsets import FrameVoxels, frame_voxel_set
from model.geometry.errors import TooLittleGeometryError
from model.geometry.preprocess import preprocess_frame

FORMAT_VERSION = 1
SCENES_DIR = "scenes"
SCENE_FILE = "scene.json"
COVERAGE_FILE = "coverage.npy"
STAGES = ("read", "voxels", "preprocess", "coverage", "labels", "write")

T = TypeVar("T")


@dataclass(frozen=True)
class SceneResult:
    """What building (or skipping) a scene gave.

    status: "built", "rebuilt" (a stale folder was replaced), "relabelled" (only similar_scenes
        changed) or "skipped" (finished and up to date).
    seconds: per stage of STAGES, for the work done in this run (zeros when skipped).
    skipped_frames: frames that did not become keyframes, by reason ("few_voxels", "overlap",
        "too_little_geometry").
    """

    name: str
    status: str
    frames_in_source: int
    keyframes: int
    database: int
    positives: int
    without_positive: int
    skipped_frames: dict[str, int]
    seconds: dict[str, float] = field(default_factory=lambda: dict.fromkeys(STAGES, 0.0))


def scene_fingerprint(scene: SceneInput, cfg: BuildConfig) -> str:
    """sha256 over the format version, the scene's source and identity, and every content-changing option."""
    content = {
        "format": FORMAT_VERSION,
        "source": scene.source,
        "name": scene.name,
        "identity": scene.identity,
        "overlap": asdict(cfg.overlap),
        "keyframes": asdict(cfg.keyframes),
        "labels": asdict(cfg.labels),
        "preprocess": asdict(cfg.preprocess),
    }
    return hashlib.sha256(json.dumps(content, sort_keys=True, default=str).encode()).hexdigest()


def _timed(iterable: Iterable[T], seconds: dict[str, float], stage: str) -> Iterator[T]:
    """Yield from iterable, adding the time spent producing each item to seconds[stage]."""
    iterator = iter(iterable)
    while True:
        start = time.perf_counter()
        try:
            item = next(iterator)
        except StopIteration:
            seconds[stage] += time.perf_counter() - start
            return
        seconds[stage] += time.perf_counter() - start
        yield item


def _result_from_info(info: dict[str, Any], status: str) -> SceneResult:
    counts = info["counts"]
    return SceneResult(
        name=info["scene"],
        status=status,
        frames_in_source=counts["frames_in_source"],
        keyframes=counts["keyframes"],
        database=counts["database"],
        positives=counts["positives"],
        without_positive=counts["without_positive"],
        skipped_frames=info["skipped_frames"],
    )


def _read_info(folder: Path) -> dict[str, Any] | None:
    """scene.json of a finished scene folder, or None when it is missing or unreadable (-> rebuild)."""
    try:
        return json.loads((folder / SCENE_FILE).read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError):
        return None


def finished_scene(scene: SceneInput, cfg: BuildConfig, scenes_dir: Path) -> SceneResult | None:
    """The result of a finished, up-to-date scene folder ("skipped", or "relabelled" after rewriting its
    labels.json for changed similar scenes), or None when the scene must be (re)built."""
    final = scenes_dir / scene.name
    info = _read_info(final) if final.is_dir() else None
    if info is None or info.get("fingerprint") != scene_fingerprint(scene, cfg):
        return None
    labels = read_labels(final)
    if labels.similar_scenes == scene.similar:
        return _result_from_info(info, "skipped")
    write_labels(final, replace(labels, similar_scenes=scene.similar))
    return _result_from_info(info, "relabelled")


def build_scene(scene: SceneInput, cfg: BuildConfig, scenes_dir: Path) -> SceneResult:
    """Build scenes_dir/<scene.name> unless it is finished and up to date; returns what happened."""
    done = finished_scene(scene, cfg, scenes_dir)
    if done is not None:
        return done
    final = scenes_dir / scene.name
    fingerprint = scene_fingerprint(scene, cfg)
    stale = final.exists()
    tmp = scenes_dir / f".{scene.name}.tmp-{os.getpid()}"
    shutil.rmtree(tmp, ignore_errors=True)
    try:
        tmp.mkdir(parents=True)
        result = _build_into(tmp, scene, cfg, fingerprint)
        _publish(tmp, final)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    if stale:
        result = replace(result, status="rebuilt")
    return result


def _publish(tmp: Path, final: Path) -> None:
    """Move the finished tmp folder to final, replacing an old one (renames only, same filesystem)."""
    if final.exists():
        old = final.with_name(f".{final.name}.old-{os.getpid()}")
        shutil.rmtree(old, ignore_errors=True)
        os.rename(final, old)
        os.rename(tmp, final)
        shutil.rmtree(old, ignore_errors=True)
    else:
        os.rename(tmp, final)


def clean_leftovers(scenes_dir: Path) -> list[Path]:
    """Remove temporary folders of interrupted builds (``.<name>.tmp-*``, ``.<name>.old-*``); returns them.

    One build per dataset folder at a time: a concurrent build's temporary folder would be removed too.
    """
    removed = []
    if scenes_dir.is_dir():
        for path in scenes_dir.iterdir():
            if path.name.startswith(".") and (".tmp-" in path.name or ".old-" in path.name):
                shutil.rmtree(path, ignore_errors=True)
                removed.append(path)
    return removed


@dataclass(frozen=True, eq=False)
class _Keyframe:
    """A frame Algorithm 1 kept: its voxel set and what its record holds."""

    voxels: FrameVoxels
    id: str
    source_frame: str
    points: np.ndarray  # [N x 9] float32, preprocess_frame's output
    pose: np.ndarray
    intrinsics: tuple[float, float, float, float]
    size: tuple[int, int]
    voxel_size: float
    num_distinct: int


def _walk(
    scene: SceneInput, cfg: BuildConfig, seconds: dict[str, float]
) -> tuple[list[_Keyframe], dict[str, int], int]:
    """One pass over the scene's frames: voxel sets, Algorithm 1, preprocessing of the keyframes.

    Returns (keyframes, skipped frames by reason, frames seen). A keyframe's id is its index in the
    source's frame order, zero-padded ("000042"), so ids sort in trajectory order.
    """
    frame_pass = scene.open()
    selector = KeyframeSelector(cfg.keyframes, cfg.overlap)
    skipped = {"few_voxels": 0, "overlap": 0, "too_little_geometry": 0}
    kept: list[_Keyframe] = []
    total = 0
    frames = progress(
        _timed(enumerate(frame_pass.frames), seconds, "read"),
        cfg.progress,
        total=frame_pass.total,
        desc=f"{scene.name}: keyframes",
        unit="frame",
        leave=False,
    )
    for index, frame in frames:
        total += 1
        start = time.perf_counter()
        voxels = frame_voxel_set(frame, cfg.overlap)
        too_small = selector.too_small(voxels)
        candidate = not too_small and selector.candidate(voxels)
        seconds["voxels"] += time.perf_counter() - start
        if not candidate:
            skipped["few_voxels" if too_small else "overlap"] += 1
            continue
        start = time.perf_counter()
        coloured = frame_pass.with_color(index, frame)
        seconds["read"] += time.perf_counter() - start
        start = time.perf_counter()
        try:
            net = preprocess_frame(coloured, cfg.preprocess)
        except TooLittleGeometryError:
            # Enough voxels for the overlap test but not for the network input: skipped, and the chain
            # goes on from the last frame really kept.
            skipped["too_little_geometry"] += 1
            continue
        finally:
            seconds["preprocess"] += time.perf_counter() - start
        selector.keep(voxels)
        k = frame.intrinsics
        kept.append(
            _Keyframe(
                voxels=voxels,
                id=f"{index:06d}",
                source_frame=str(frame.frame_id),
                points=np.asarray(net.points, dtype=np.float32),
                pose=np.asarray(frame.pose, dtype=np.float64),
                intrinsics=(k.fx, k.fy, k.cx, k.cy),
                size=frame.shape,
                voxel_size=net.voxel_size,
                num_distinct=net.num_distinct,
            )
        )
    return kept, skipped, total


def _build_into(folder: Path, scene: SceneInput, cfg: BuildConfig, fingerprint: str) -> SceneResult:
    """Build the scene into folder (the temporary one); returns the result."""
    seconds = dict.fromkeys(STAGES, 0.0)
    kept, skipped, total = _walk(scene, cfg, seconds)

    start = time.perf_counter()
    rows = iter(progress(range(len(kept)), cfg.progress, desc=f"{scene.name}: coverage", leave=False))
    cov = coverage_matrix([k.voxels for k in kept], cfg.overlap, on_row=lambda _j: next(rows, None))
    seconds["coverage"] += time.perf_counter() - start

    start = time.perf_counter()
    positives, negatives = label_pairs(cov, cfg.labels)
    database = database_frames(positives, negatives, cfg.labels.database_graph)
    ids = [k.id for k in kept]
    labels = SceneLabels(
        scene=scene.name,
        source=scene.source,
        similar_scenes=scene.similar,
        frames=tuple(
            FrameLabels(
                id=k.id,
                source_frame=k.source_frame,
                pose=tuple(float(v) for v in k.pose.reshape(-1)),
                positives=tuple(ids[j] for j in positives[i]),
                negatives=tuple(ids[j] for j in negatives[i]),
            )
            for i, k in enumerate(kept)
        ),
        keyframes=tuple(ids),
        database=tuple(ids[i] for i in database),
    )
    seconds["labels"] += time.perf_counter() - start

    start = time.perf_counter()
    records = make_records(
        ids,
        [k.source_frame for k in kept],
        [k.points for k in kept],
        [k.pose for k in kept],
        [k.intrinsics for k in kept],
        [k.size for k in kept],
        [k.voxel_size for k in kept],
        [k.num_distinct for k in kept],
        cfg.preprocess.num_points,
    )
    write_records(folder, records)
    np.save(folder / COVERAGE_FILE, cov, allow_pickle=False)
    write_labels(folder, labels)
    seconds["write"] += time.perf_counter() - start
    result = SceneResult(
        name=scene.name,
        status="built",
        frames_in_source=total,
        keyframes=len(kept),
        database=len(database),
        positives=sum(len(p) for p in positives),
        without_positive=sum(1 for p in positives if not p),
        skipped_frames=skipped,
        seconds=seconds,
    )
    info = {
        "format_version": FORMAT_VERSION,
        "scene": scene.name,
        "source": scene.source,
        "input": scene.identity,
        "fingerprint": fingerprint,
        "counts": {
            "frames_in_source": total,
            "keyframes": len(kept),
            "database": len(database),
            "positives": result.positives,
            "negatives": sum(len(n) for n in negatives),
            "without_positive": result.without_positive,
        },
        "skipped_frames": skipped,
        "seconds": {stage: round(value, 3) for stage, value in seconds.items()},
    }
    # scene.json last: a folder with it is finished (the rename makes the whole folder appear at once).
    write_json_atomic(folder / SCENE_FILE, info)
    return result
