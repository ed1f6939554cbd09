"""`placerec dataset stats`: counts of a built dataset and a histogram of its coverage values.

Counts come from the scenes' labels.json (the truth a trainer reads), the coverage values from their
coverage.npy (off-diagonal entries: coverage of a frame with itself is 1 by definition).
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from model.data.build.errors import BuildError
from model.data.build.labelfile import read_labels
from model.data.build.scene import COVERAGE_FILE, SCENE_FILE, SCENES_DIR

HISTOGRAM_FILE = "coverage_hist.png"


@dataclass(frozen=True)
class DatasetStats:
    """Figures of a dataset folder (per split where it says so).

    frames: frames listed in labels.json (the keyframes); frames_in_sources: frames the readers yielded.
    mean_positives: mean positives per frame; no_positive_share: share of frames with no positive.
    coverage_pairs: off-diagonal coverage values; coverage_zero_share: share of them that are 0.
    """

    scenes: int
    frames_in_sources: int
    frames: int
    keyframes: int
    database: int
    mean_positives: float
    mean_negatives: float
    no_positive_share: float
    coverage_pairs: int
    coverage_zero_share: float
    coverage_positive_share: float
    coverage_negative_share: float
    splits: dict[str, dict[str, int]]
    thresholds: dict[str, Any]

    def to_json(self) -> dict[str, Any]:
        return asdict(self)


def _manifest(root: Path) -> dict[str, Any]:
    path = root / "dataset.json"
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as error:
        raise BuildError(
            f"{path}: not a built dataset ({error}); run `placerec dataset build` first"
        ) from error


def coverage_values(root: Path) -> np.ndarray:
    """All off-diagonal coverage values [P] float32 of the dataset's scenes."""
    values = []
    for scene in _manifest(root)["scenes"]:
        cov = np.load(root / SCENES_DIR / scene / COVERAGE_FILE, allow_pickle=False)
        values.append(cov[~np.eye(cov.shape[0], dtype=bool)])
    return np.concatenate(values) if values else np.zeros(0, np.float32)


def dataset_stats(root: Path) -> DatasetStats:
    """Counts of the dataset folder root (BuildError when it is not a built dataset)."""
    root = Path(root)
    manifest = _manifest(root)
    thresholds = manifest["thresholds"]
    split_of = {}
    splits_path = root / "splits.json"
    if splits_path.is_file():
        splits = json.loads(splits_path.read_text(encoding="utf-8"))
        split_of = {s: name for name in ("train", "val", "test") for s in splits[name]}
    per_split: dict[str, dict[str, int]] = {}
    frames = keyframes = database = positives = negatives = without = in_sources = 0
    for scene in manifest["scenes"]:
        folder = root / SCENES_DIR / scene
        labels = read_labels(folder)
        info = json.loads((folder / SCENE_FILE).read_text(encoding="utf-8"))
        in_sources += info["counts"]["frames_in_source"]
        frames += len(labels.frames)
        keyframes += len(labels.keyframes)
        database += len(labels.database)
        positives += sum(len(f.positives) for f in labels.frames)
        negatives += sum(len(f.negatives) for f in labels.frames)
        without += sum(1 for f in labels.frames if not f.positives)
        split = split_of.get(scene, "excluded")
        entry = per_split.setdefault(split, {"scenes": 0, "frames": 0, "database": 0})
        entry["scenes"] += 1
        entry["frames"] += len(labels.frames)
        entry["database"] += len(labels.database)
    values = coverage_values(root)
    pairs = int(values.size)
    return DatasetStats(
        scenes=len(manifest["scenes"]),
        frames_in_sources=in_sources,
        frames=frames,
        keyframes=keyframes,
        database=database,
        mean_positives=positives / frames if frames else 0.0,
        mean_negatives=negatives / frames if frames else 0.0,
        no_positive_share=without / frames if frames else 0.0,
        coverage_pairs=pairs,
        coverage_zero_share=float(np.mean(values == 0)) if pairs else 0.0,
        coverage_positive_share=float(np.mean(values > thresholds["T_p"])) if pairs else 0.0,
        coverage_negative_share=float(np.mean(values <= thresholds["T_n"])) if pairs else 0.0,
        splits=dict(sorted(per_split.items())),
        thresholds=thresholds,
    )


def coverage_histogram(root: Path, path: Path | None = None) -> Path:
    """Write a PNG histogram of the off-diagonal coverage values (log count axis, T_n and T_p marked)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    root = Path(root)
    path = root / HISTOGRAM_FILE if path is None else Path(path)
    thresholds = _manifest(root)["thresholds"]
    values = coverage_values(root)
    fig, ax = plt.subplots(figsize=(7, 4), dpi=100)
    ax.hist(values, bins=np.linspace(0.0, 1.0, 51), color="#4878a8", log=True)
    ax.axvline(thresholds["T_n"], color="#c44e52", linestyle="--", label=f"T_n = {thresholds['T_n']}")
    ax.axvline(thresholds["T_p"], color="#55a868", linestyle="--", label=f"T_p = {thresholds['T_p']}")
    ax.set_xlabel("coverage(i -> j) = |V_i & V_j| / |V_i| (pairs of frames of a scene, i != j)")
    ax.set_ylabel("pairs")
    zero = float(np.mean(values == 0)) if values.size else 0.0
    ax.set_title(f"{root.name}: {values.size} pairs, {zero:.0%} with coverage 0")
    ax.legend()
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path


def main(root: Path) -> Path:
    """Write the histogram of dataset folder root and return its path (the figures: dataset_stats)."""
    return coverage_histogram(root)
