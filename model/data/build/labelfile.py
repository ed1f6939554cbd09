"""labels.json: a scene's frames, their positives and negatives, keyframes and database, readable by anyone.

Exactly this schema (nothing more, nothing less, so other tools can rely on it)::

    {"scene": str, "source": str, "similar_scenes": [str],
     "frames": [{"id": str, "source_frame": str, "pose": [16 floats, row-major camera->world],
                 "positives": [id], "negatives": [id]}],
     "keyframes": [id], "database": [id]}

"frames" holds the keyframes of Algorithm 1 only, in trajectory order, as the authors' datasets do
(the frames between them are near-duplicates that the paper drops to spare training); every listed
frame has a record in frames/ (same row order) and a row and column in coverage.npy. "keyframes" is
therefore the list of all frame ids; it is kept so that a later format may list more frames.
"database" is the dominating set of the keyframe graph (database.py), computed for every scene so that
validation recall works and a change of split needs no rebuild; evaluation uses it for test scenes.
Positives and negatives name frames of the same scene.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from model.data.build.errors import BuildError

LABELS_FILE = "labels.json"
_TOP_KEYS = ("scene", "source", "similar_scenes", "frames", "keyframes", "database")
_FRAME_KEYS = ("id", "source_frame", "pose", "positives", "negatives")


@dataclass(frozen=True)
class FrameLabels:
    """One frame of labels.json; pose is 16 floats, row-major camera->world."""

    id: str
    source_frame: str
    pose: tuple[float, ...]
    positives: tuple[str, ...]
    negatives: tuple[str, ...]


@dataclass(frozen=True)
class SceneLabels:
    """The content of a scene's labels.json."""

    scene: str
    source: str
    similar_scenes: tuple[str, ...]
    frames: tuple[FrameLabels, ...]
    keyframes: tuple[str, ...]
    database: tuple[str, ...]

    def to_json(self) -> dict[str, Any]:
        """The JSON object, keys in schema order."""
        return {
            "scene": self.scene,
            "source": self.source,
            "similar_scenes": list(self.similar_scenes),
            "frames": [
                {
                    "id": f.id,
                    "source_frame": f.source_frame,
                    "pose": [float(v) for v in f.pose],
                    "positives": list(f.positives),
                    "negatives": list(f.negatives),
                }
                for f in self.frames
            ],
            "keyframes": list(self.keyframes),
            "database": list(self.database),
        }

    @staticmethod
    def from_json(data: Any, where: str = LABELS_FILE) -> SceneLabels:
        """Parse and check a labels.json object; BuildError says what deviates from the schema."""
        _check_keys(data, _TOP_KEYS, where)
        frames = []
        for k, item in enumerate(_list(data, "frames", where)):
            at = f"{where}: frames[{k}]"
            _check_keys(item, _FRAME_KEYS, at)
            pose = item["pose"]
            if not (
                isinstance(pose, list)
                and len(pose) == 16
                and all(isinstance(v, (int, float)) and math.isfinite(v) for v in pose)
            ):
                raise BuildError(f"{at}: pose must be 16 finite numbers (row-major 4x4 camera->world)")
            frames.append(
                FrameLabels(
                    id=_str(item, "id", at),
                    source_frame=_str(item, "source_frame", at),
                    pose=tuple(float(v) for v in pose),
                    positives=tuple(_strings(item, "positives", at)),
                    negatives=tuple(_strings(item, "negatives", at)),
                )
            )
        ids = [f.id for f in frames]
        if len(set(ids)) != len(ids):
            raise BuildError(f"{where}: frame ids are not unique")
        known = set(ids)
        labels = SceneLabels(
            scene=_str(data, "scene", where),
            source=_str(data, "source", where),
            similar_scenes=tuple(_strings(data, "similar_scenes", where)),
            frames=tuple(frames),
            keyframes=tuple(_strings(data, "keyframes", where)),
            database=tuple(_strings(data, "database", where)),
        )
        for name, refs in (
            [("keyframes", labels.keyframes), ("database", labels.database)]
            + [(f"positives of {f.id}", f.positives) for f in frames]
            + [(f"negatives of {f.id}", f.negatives) for f in frames]
        ):
            unknown = sorted(set(refs) - known)
            if unknown:
                raise BuildError(f"{where}: {name} name unknown frames {unknown[:5]}")
        return labels


def _check_keys(data: Any, keys: tuple[str, ...], where: str) -> None:
    if not isinstance(data, dict):
        raise BuildError(f"{where}: expected a JSON object")
    if set(data) != set(keys):
        missing, extra = sorted(set(keys) - set(data)), sorted(set(data) - set(keys))
        raise BuildError(f"{where}: keys differ from the schema (missing {missing}, unexpected {extra})")


def _str(data: dict, key: str, where: str) -> str:
    if not isinstance(data[key], str):
        raise BuildError(f"{where}: {key} must be a string")
    return data[key]


def _list(data: dict, key: str, where: str) -> list:
    if not isinstance(data[key], list):
        raise BuildError(f"{where}: {key} must be a list")
    return data[key]


def _strings(data: dict, key: str, where: str) -> list[str]:
    values = _list(data, key, where)
    if not all(isinstance(v, str) for v in values):
        raise BuildError(f"{where}: {key} must be a list of strings")
    return values


def write_json_atomic(path: Path, data: Any) -> Path:
    """Write JSON to path through a temporary file beside it and a rename (never a half-written file)."""
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    tmp.write_text(json.dumps(data, indent=1) + "\n", encoding="utf-8")
    os.replace(tmp, path)
    return path


def write_labels(scene_dir: Path, labels: SceneLabels) -> Path:
    """Write scene_dir/labels.json atomically; returns its path."""
    return write_json_atomic(scene_dir / LABELS_FILE, labels.to_json())


def read_labels(scene_dir: Path) -> SceneLabels:
    """Read and check scene_dir/labels.json."""
    path = Path(scene_dir) / LABELS_FILE
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as error:
        raise BuildError(f"{path}: cannot read labels ({error})") from error
    return SceneLabels.from_json(data, str(path))
