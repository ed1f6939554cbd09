"""All frames of one or more built datasets in one table: global indices, labels, records, pyramids.

    table = FrameTable.load([DatasetSelection(Path("ds_synth"), ("train",)),
                             DatasetSelection(Path("ds_tum"), SPLITS)])
    batch = table.batch([0, 5, 9])            # numpy arrays named as model.batch.BATCH_KEYS

A frame's global index is its position in the concatenation of the selected scenes' records (datasets
in the given order, scenes sorted by name, rows in records order). Positives and negatives of
labels.json become global indices of the same scene. Scenes are named ``<dataset folder>/<scene>`` so
that two datasets may hold scenes of the same name; similar scenes are resolved within a dataset.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from model.data.build.config import SPLITS
from model.data.build.labelfile import read_labels
from model.data.build.records import FrameRecords, load_records
from model.data.build.splits import SPLITS_FILE
from model.geometry.pyramid import PyramidConfig
from model.training.pyramid_cache import PyramidTables, scene_pyramids


class DatasetError(ValueError):
    """A dataset folder that cannot be used for training or evaluation."""


@dataclass(frozen=True)
class DatasetSelection:
    """Which scenes of a dataset folder to take: those of the named splits (train/val/test)."""

    root: Path
    splits: tuple[str, ...] = ("train",)
    role: str = "data"  # free text carried into reports: "train", "test", "distractor", ...

    def __post_init__(self) -> None:
        unknown = [s for s in self.splits if s not in SPLITS]
        if unknown:
            raise DatasetError(f"unknown split(s) {unknown}; known: {SPLITS}")


@dataclass(frozen=True, eq=False)
class SceneEntry:
    """One scene in a table: its name, dataset, split, similar scenes, rows and stored data."""

    name: str
    dataset: str
    split: str
    role: str
    similar: tuple[str, ...]
    start: int
    records: FrameRecords
    pyramids: PyramidTables
    frame_ids: tuple[str, ...]

    @property
    def stop(self) -> int:
        return self.start + len(self.frame_ids)


@dataclass(frozen=True, eq=False)
class FrameTable:
    """The frames of the selected scenes (see the module docstring).

    scene_of [F] int32: scene index of each frame.
    positives[f], negatives[f]: int64 arrays of global indices (same scene).
    in_database [F] bool: the frame is in its scene's database (dominating set).
    """

    scenes: tuple[SceneEntry, ...]
    scene_of: np.ndarray
    positives: tuple[np.ndarray, ...]
    negatives: tuple[np.ndarray, ...]
    in_database: np.ndarray
    similar_of: tuple[frozenset[int], ...] = field(default=())

    def __len__(self) -> int:
        return int(self.scene_of.shape[0])

    @staticmethod
    def load(
        selections: Sequence[DatasetSelection],
        pyramid: PyramidConfig,
        cache_root: Path | None = None,
        log: bool = True,
    ) -> FrameTable:
        """Read the selected scenes; pyramids come from (or go to) cache_root, default <dataset>/cache."""
        entries: list[SceneEntry] = []
        positives: list[np.ndarray] = []
        negatives: list[np.ndarray] = []
        database: list[np.ndarray] = []
        seen: set[Path] = set()
        for sel in selections:
            root = Path(sel.root).resolve()
            if root in seen:
                raise DatasetError(f"dataset {root} selected twice")
            seen.add(root)
            splits_path = root / SPLITS_FILE
            if not splits_path.is_file():
                raise DatasetError(f"{root} is not a built dataset (no {SPLITS_FILE})")
            splits = json.loads(splits_path.read_text())
            chosen = sorted((scene, split) for split in sel.splits for scene in splits.get(split, []))
            for scene, split in chosen:
                scene_dir = root / "scenes" / scene
                labels = read_labels(scene_dir)
                records = load_records(scene_dir)
                ids = tuple(str(i) for i in records.ids)
                if ids != tuple(f.id for f in labels.frames):
                    raise DatasetError(f"{scene_dir}: records and labels.json list different frames")
                if not ids:
                    continue
                start = sum(len(e.frame_ids) for e in entries)
                row = {fid: start + k for k, fid in enumerate(ids)}
                for f in labels.frames:
                    positives.append(np.array([row[p] for p in f.positives], dtype=np.int64))
                    negatives.append(np.array([row[n] for n in f.negatives], dtype=np.int64))
                db = set(labels.database)
                database.append(np.array([fid in db for fid in ids], dtype=bool))
                tables = scene_pyramids(scene_dir, records, pyramid, cache_root or root / "cache", log=log)
                entries.append(
                    SceneEntry(
                        name=f"{root.name}/{scene}",
                        dataset=root.name,
                        split=split,
                        role=sel.role,
                        similar=tuple(f"{root.name}/{s}" for s in labels.similar_scenes),
                        start=start,
                        records=records,
                        pyramids=tables,
                        frame_ids=ids,
                    )
                )
        if not entries:
            raise DatasetError("the selected datasets and splits hold no frames")
        index = {e.name: k for k, e in enumerate(entries)}
        similar = tuple(frozenset(index[s] for s in e.similar if s in index) for e in entries)
        scene_of = np.concatenate(
            [np.full(len(e.frame_ids), k, dtype=np.int32) for k, e in enumerate(entries)]
        )
        return FrameTable(
            scenes=tuple(entries),
            scene_of=scene_of,
            positives=tuple(positives),
            negatives=tuple(negatives),
            in_database=np.concatenate(database),
            similar_of=similar,
        )

    def locate(self, frame: int) -> tuple[SceneEntry, int]:
        """(scene, row in its records) of a global frame index."""
        scene = self.scenes[int(self.scene_of[frame])]
        return scene, frame - scene.start

    def frame_name(self, frame: int) -> str:
        """``<dataset>/<scene>/<frame id>``."""
        scene, row = self.locate(frame)
        return f"{scene.name}/{scene.frame_ids[row]}"

    def network_points(self, frame: int) -> np.ndarray:
        """[N x 9] float32 network points (xyz, normal, rgb in [0, 1]) of a frame."""
        scene, row = self.locate(frame)
        return scene.records.network_points(row)

    def pose(self, frame: int) -> np.ndarray:
        """[4 x 4] float64 camera -> world of a frame."""
        scene, row = self.locate(frame)
        return np.asarray(scene.records.poses[row], dtype=np.float64)

    def admissible_negatives(self, frame: int, pool: np.ndarray) -> np.ndarray:
        """The frames of pool (global indices) that may serve as negatives of `frame` (spec 5.1): its
        same-scene GT negatives and every frame of another scene that is not one of its similar scenes."""
        scene = int(self.scene_of[frame])
        other = self.scene_of[pool]
        blocked = np.isin(other, np.array(sorted(self.similar_of[scene] | {scene}), dtype=np.int32))
        same_negative = np.isin(pool, self.negatives[frame])
        return pool[~blocked | same_negative]

    def batch(
        self, frames: Sequence[int], points: Sequence[np.ndarray] | None = None
    ) -> dict[str, np.ndarray]:
        """Network batch of frames (numpy, keys and shapes of model.batch.collate).

        points: optional replacement [N x 9] arrays (augmented copies), one per frame.
        """
        if not len(frames):
            raise ValueError("cannot batch zero frames")
        pts = [self.network_points(f) for f in frames] if points is None else list(points)
        out: dict[str, list[np.ndarray]] = {"points": pts}
        for f in frames:
            scene, row = self.locate(int(f))
            for key, value in scene.pyramids.frame(row).items():
                out.setdefault(key, []).append(value)
        return {key: np.stack(values) for key, values in out.items()}

    def scene_frames(self, scene: int) -> np.ndarray:
        """Global indices of one scene's frames."""
        entry = self.scenes[scene]
        return np.arange(entry.start, entry.stop, dtype=np.int64)
