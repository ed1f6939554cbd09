"""Microsoft 7-Scenes layout (also used by 3DMatch/SUN3D extracts).

``<root>/camera-intrinsics.txt`` (optional 3 x 3 K; default 585, 585, 320, 240) and one folder per
sequence, ``<root>/seq-XX/frame-NNNNNN.{color.png|color.jpg, depth.png, pose.txt}``. Depth is uint16
millimetres (scale 1000) with 0 and 65535 invalid; the 4 x 4 pose is the depth camera's camera->world.
Colour and depth are not registered to each other in 7-Scenes (the colour camera sits a few centimetres
to the side); the colour image is passed along as it is.

Order: sequences sorted by name, frames by number. Frame ids are the ``frame-NNNNNN`` stems; when the
same stem occurs in two sequences, every id becomes ``seq-XX/frame-NNNNNN`` so ids stay unique.
``<root>`` may also be a single ``seq-XX`` folder.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass
from pathlib import Path

from model.data.errors import DatasetFormatError
from model.data.sources.images import decode_color, decode_depth
from model.data.sources.source import FrameSource
from model.data.sources.textfiles import read_matrix, read_pose, require_dir
from model.geometry.errors import InvalidIntrinsicsError
from model.geometry.frame import Intrinsics, RGBDFrame

# 7-Scenes' published Kinect calibration, used when the root has no camera-intrinsics.txt.
SEVEN_SCENES_INTRINSICS = Intrinsics(fx=585.0, fy=585.0, cx=320.0, cy=240.0)
_FRAME = re.compile(r"^(frame-\d+)\.depth\.png$")


@dataclass(frozen=True)
class SevenScenesOptions:
    """How a 7-Scenes-layout folder is read.

    intrinsics: overrides camera-intrinsics.txt and the 7-Scenes default.
    depth_scale: depth units per metre (millimetres: 1000).
    load_color: decode colour images (False yields color=None and does not require colour files).
    """

    intrinsics: Intrinsics | None = None
    depth_scale: float = 1000.0
    load_color: bool = True


@dataclass(frozen=True)
class _Entry:
    frame_id: str
    depth: Path
    color: Path | None
    pose: Path


def _read_intrinsics(path: Path) -> Intrinsics:
    k = read_matrix(path, 3, 3, "intrinsics file")
    try:
        return Intrinsics(fx=float(k[0, 0]), fy=float(k[1, 1]), cx=float(k[0, 2]), cy=float(k[1, 2]))
    except InvalidIntrinsicsError as error:
        raise DatasetFormatError(path, str(error)) from error


def _sequence_entries(folder: Path, load_color: bool) -> list[tuple[str, _Entry]]:
    """(stem, entry) for every frame-NNNNNN.depth.png of one sequence folder, sorted by frame number."""
    names = set(os.listdir(folder))
    stems = sorted((m.group(1) for m in map(_FRAME.match, names) if m), key=lambda s: int(s.split("-")[1]))
    entries = []
    for stem in stems:
        pose = folder / f"{stem}.pose.txt"
        if pose.name not in names:
            raise DatasetFormatError(pose, "missing pose file (every depth image needs one)")
        color = None
        if load_color:
            found = [f"{stem}.color.{ext}" for ext in ("png", "jpg") if f"{stem}.color.{ext}" in names]
            if not found:
                raise DatasetFormatError(
                    folder / f"{stem}.color.png", "missing colour image (.color.png or .jpg)"
                )
            color = folder / found[0]
        entries.append((stem, _Entry(stem, folder / f"{stem}.depth.png", color, pose)))
    poses = sum(1 for name in names if name.endswith(".pose.txt"))
    if poses != len(stems):
        raise DatasetFormatError(folder, f"{poses} pose files but {len(stems)} depth images")
    return entries


class SevenScenesSource(FrameSource):
    """A 7-Scenes-layout root (or one ``seq-XX`` folder); see the module docstring for order and ids."""

    def __init__(self, path: Path | str, options: SevenScenesOptions | None = None) -> None:
        self.root = require_dir(Path(path), "7-Scenes folder")
        self.options = options or SevenScenesOptions()
        self.name = self.root.name
        direct = any(_FRAME.match(name) for name in os.listdir(self.root))
        sequences = [self.root] if direct else sorted(p for p in self.root.glob("seq-*") if p.is_dir())
        if not sequences:
            raise DatasetFormatError(self.root, "no seq-XX folders and no frame-NNNNNN.depth.png files")
        intrinsics_file = self.root / "camera-intrinsics.txt"
        if not intrinsics_file.exists() and direct:
            intrinsics_file = self.root.parent / "camera-intrinsics.txt"
        if self.options.intrinsics is not None:
            self.intrinsics = self.options.intrinsics
        elif intrinsics_file.exists():
            self.intrinsics = _read_intrinsics(intrinsics_file)
        else:
            self.intrinsics = SEVEN_SCENES_INTRINSICS
        per_sequence = [(seq, _sequence_entries(seq, self.options.load_color)) for seq in sequences]
        stems = [stem for _, entries in per_sequence for stem, _ in entries]
        if not stems:
            raise DatasetFormatError(self.root, "no frame-NNNNNN.depth.png files in the sequence folders")
        prefix = len(set(stems)) != len(stems)
        self._entries = [
            _Entry(f"{seq.name}/{stem}" if prefix else stem, e.depth, e.color, e.pose)
            for seq, entries in per_sequence
            for stem, e in entries
        ]

    @property
    def frame_ids(self) -> list[str]:
        return [entry.frame_id for entry in self._entries]

    def _read(self, index: int) -> RGBDFrame:
        entry = self._entries[index]
        pose = read_pose(entry.pose)
        depth = decode_depth(entry.depth)
        color = decode_color(entry.color) if entry.color is not None else None
        return RGBDFrame(
            frame_id=entry.frame_id,
            depth=depth,
            depth_scale=self.options.depth_scale,
            intrinsics=self.intrinsics,
            color=color,
            pose=pose,
        )
