"""`placerec dataset build` as pipeline steps, each ``main(cfg) -> Path``, idempotent (hloc style).

    scenes_main(cfg)    -> out/scenes/            every scene folder (scene.py); finished scenes skipped
    splits_main(cfg)    -> out/splits.json        train / val / test by scene (splits.py)
    manifest_main(cfg)  -> out/dataset.json       config, thresholds, counts, layout
    main(cfg)           -> out/                   the three in order

Dataset folder::

    dataset.json  splits.json  scenes/<scene>/{labels.json, coverage.npy, scene.json, frames/*.npy}

``run(cfg)`` does what main does and also returns a BuildReport (seconds per step and stage, counts),
which the CLI prints as the summary.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field, replace
from functools import partial
from multiprocessing import get_context
from pathlib import Path
from typing import Any

from model.data.build.config import BuildConfig
from model.data.build.errors import BuildError
from model.data.build.inputs import SceneInput, resolve_inputs, similar_groups
from model.data.build.labelfile import write_json_atomic
from model.data.build.progress import progress
from model.data.build.scene import (
    FORMAT_VERSION,
    SCENE_FILE,
    SCENES_DIR,
    STAGES,
    SceneResult,
    build_scene,
    clean_leftovers,
    finished_scene,
)
from model.data.build.splits import SPLITS_FILE, Splits, assign_splits
from model.data.errors import DatasetFormatError
from model.geometry.errors import GeometryError

DATASET_FILE = "dataset.json"


@dataclass
class BuildReport:
    """What a build did: per scene results, seconds per pipeline step, the splits and output paths."""

    out: Path
    scenes: list[SceneResult] = field(default_factory=list)
    step_seconds: dict[str, float] = field(default_factory=dict)
    splits: Splits | None = None

    def stage_seconds(self) -> dict[str, float]:
        """Seconds per scene stage (read, voxels, preprocess, ...), summed over the scenes built now."""
        return {stage: sum(r.seconds.get(stage, 0.0) for r in self.scenes) for stage in STAGES}


def _inputs(cfg: BuildConfig, cache: dict[str, Any] | None) -> list[SceneInput]:
    if cache is not None and "inputs" in cache:
        return cache["inputs"]
    inputs = resolve_inputs(cfg)
    if cache is not None:
        cache["inputs"] = inputs
    return inputs


def scenes_main(cfg: BuildConfig, report: BuildReport | None = None, _cache: dict | None = None) -> Path:
    """Build every scene folder of cfg under out/scenes (skipping finished ones); returns that folder.

    With several workers (cfg.workers), scenes are built in parallel processes, one scene per process
    at a time; each writes its folder atomically, so an error in one leaves the others intact.
    """
    inputs = _inputs(cfg, _cache)
    scenes_dir = cfg.out / SCENES_DIR
    scenes_dir.mkdir(parents=True, exist_ok=True)
    clean_leftovers(scenes_dir)
    by_name: dict[str, SceneResult] = {}
    for scene in inputs:
        done = finished_scene(scene, cfg, scenes_dir)
        if done is not None:
            by_name[scene.name] = done
    pending = [scene for scene in inputs if scene.name not in by_name]
    workers = min(cfg.workers or os.cpu_count() or 1, len(pending))
    if workers <= 1:
        results = (build_scene(scene, cfg, scenes_dir) for scene in pending)
        for result in progress(results, cfg.progress, total=len(pending), desc="scenes", unit="scene"):
            by_name[result.name] = result
        if report is not None:
            report.scenes.extend(by_name[scene.name] for scene in inputs)
        return scenes_dir
    quiet = replace(cfg, progress=False)
    # Longest scenes first, so that one long scene does not start last and run alone.
    biggest_first = [scene.name for scene in sorted(pending, key=lambda scene: -scene.frames)]
    # spawn, with one BLAS thread per process: forked OpenBLAS pools oversubscribe the cores.
    with _single_threaded_blas():
        pool = get_context("spawn").Pool(workers)
    try:
        outcomes = pool.imap_unordered(partial(_scene_job, quiet), biggest_first)
        for outcome in progress(outcomes, cfg.progress, total=len(pending), desc="scenes", unit="scene"):
            if isinstance(outcome, SceneResult):
                by_name[outcome.name] = outcome
                continue
            kind, *args = outcome
            raise DatasetFormatError(*args) if kind == "format" else BuildError(args[0])
        pool.close()
    except BaseException:
        # Stop the other scenes now; their temporary folders are removed here (finished scenes stay).
        pool.terminate()
        pool.join()
        clean_leftovers(scenes_dir)
        raise
    pool.join()
    if report is not None:
        report.scenes.extend(by_name[scene.name] for scene in inputs)
    return scenes_dir


def _scene_job(cfg: BuildConfig, name: str) -> SceneResult | tuple[str, ...]:
    """Worker: build one scene; errors the CLI reports come back as ("format", path, problem) or
    ("build", message), since DatasetFormatError does not survive pickling."""
    try:
        scene = next(s for s in resolve_inputs(cfg) if s.name == name)
        return build_scene(scene, cfg, cfg.out / SCENES_DIR)
    except DatasetFormatError as error:
        return ("format", str(error.path), error.problem)
    except (BuildError, GeometryError) as error:
        return ("build", str(error))


@contextmanager
def _single_threaded_blas() -> Iterator[None]:
    """Set the BLAS thread counts for processes started inside the block, restore them after."""
    names = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")
    saved = {name: os.environ.get(name) for name in names}
    os.environ.update(dict.fromkeys(names, "1"))
    try:
        yield
    finally:
        for name, value in saved.items():
            if value is None:
                os.environ.pop(name, None)
            else:
                os.environ[name] = value


def _scene_infos(cfg: BuildConfig, inputs: list[SceneInput]) -> dict[str, dict[str, Any]]:
    infos = {}
    for scene in inputs:
        path = cfg.out / SCENES_DIR / scene.name / SCENE_FILE
        try:
            infos[scene.name] = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, json.JSONDecodeError) as error:
            raise BuildError(f"{path}: scene not built; run the scenes step first ({error})") from error
    return infos


def splits_main(cfg: BuildConfig, report: BuildReport | None = None, _cache: dict | None = None) -> Path:
    """Write out/splits.json for the scenes of cfg (they must be built); returns its path."""
    inputs = _inputs(cfg, _cache)
    infos = _scene_infos(cfg, inputs)
    keyframes = {name: info["counts"]["keyframes"] for name, info in infos.items()}
    splits = assign_splits(keyframes, similar_groups(inputs), cfg.splits)
    if report is not None:
        report.splits = splits
    return write_json_atomic(cfg.out / SPLITS_FILE, splits.to_json(cfg.splits))


def manifest_main(cfg: BuildConfig, report: BuildReport | None = None, _cache: dict | None = None) -> Path:
    """Write out/dataset.json (config, thresholds, counts per scene and in total); returns its path."""
    inputs = _inputs(cfg, _cache)
    infos = _scene_infos(cfg, inputs)
    splits = json.loads((cfg.out / SPLITS_FILE).read_text(encoding="utf-8"))
    split_of = {scene: name for name in ("train", "val", "test") for scene in splits[name]}
    per_scene = {
        name: {**info["counts"], "split": split_of.get(name), "similar_scenes": list(scene.similar)}
        for scene in inputs
        for name, info in [(scene.name, infos[scene.name])]
    }
    keyframes = sum(s["keyframes"] for s in per_scene.values())
    positives = sum(s["positives"] for s in per_scene.values())
    manifest = {
        "format_version": FORMAT_VERSION,
        "source": cfg.source,
        "thresholds": {
            "T_c": cfg.keyframes.threshold,
            "keyframe_metric": cfg.keyframes.metric,
            "T_p": cfg.labels.positive,
            "T_n": cfg.labels.negative,
            "overlap_voxel": cfg.overlap.voxel,
            "min_voxels": cfg.keyframes.min_voxels,
            "same_side": cfg.overlap.same_side,
            "database_graph": cfg.labels.database_graph,
        },
        "counts": {
            "scenes": len(per_scene),
            "frames_in_sources": sum(s["frames_in_source"] for s in per_scene.values()),
            "frames": keyframes,
            "keyframes": keyframes,
            "database": sum(s["database"] for s in per_scene.values()),
            "positives": positives,
            "mean_positives_per_frame": positives / keyframes if keyframes else 0.0,
            "frames_without_positive": sum(s["without_positive"] for s in per_scene.values()),
            "splits": {name: len(splits[name]) for name in ("train", "val", "test")},
        },
        "scenes": per_scene,
        "config": cfg.to_json(),
        "layout": {
            "splits.json": "train / val / test scene lists (see model/data/build/splits.py)",
            "scenes/<scene>/labels.json": "frames (keyframes), positives, negatives, database",
            "scenes/<scene>/coverage.npy": "[K x K] float32 coverage(i -> j) between the K frames",
            "scenes/<scene>/frames/*.npy": "frame records (see model/data/build/records.py)",
            "scenes/<scene>/scene.json": "fingerprint, counts, skipped frames, seconds per stage",
        },
    }
    return write_json_atomic(cfg.out / DATASET_FILE, manifest)


STEPS = (("scenes", scenes_main), ("splits", splits_main), ("manifest", manifest_main))


def run(cfg: BuildConfig) -> BuildReport:
    """All steps in order; returns the BuildReport."""
    report = BuildReport(out=cfg.out)
    cache: dict[str, Any] = {}
    start = time.perf_counter()
    cfg.out.mkdir(parents=True, exist_ok=True)
    _inputs(cfg, cache)
    report.step_seconds["inputs"] = time.perf_counter() - start
    for name, step in STEPS:
        start = time.perf_counter()
        step(cfg, report, cache)
        report.step_seconds[name] = time.perf_counter() - start
    return report


def main(cfg: BuildConfig) -> Path:
    """The whole build; returns the dataset folder."""
    run(cfg)
    return cfg.out
