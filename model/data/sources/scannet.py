"""ScanNet v2 scenes: the raw ``<scene>.sens`` file or the folders its exporter writes.

Raw: ``<scene>/<scene>.sens`` (or the ``.sens`` path itself), parsed by ``sens.py``.
Exported: ``<scene>/color/N.jpg``, ``depth/N.png`` (uint16), ``pose/N.txt`` (4 x 4 camera->world) and
``intrinsic/intrinsic_depth.txt`` (4 x 4).

Conventions (spec section 6; differences documented):
- Intrinsics are ``intrinsic_depth[:3, :3]``; depth is 640 x 480 and colour (1296 x 968) is yielded at its
  own resolution (the preprocessing resizes colour to the depth image).
- Depth scale: the header's ``depth_shift`` (depth units per metre, 1000 in every released scene). The
  authors hard-code 1000 and ignore the field; we read it, which gives the same result for real data and
  the right one for files written with another shift. ``ScanNetOptions.depth_scale`` overrides it (and is
  the scale of the exported PNGs, default 1000).
- All frames are used (no temporal subsampling). Frames whose pose is not finite (ScanNet marks tracking
  failures with -inf) are skipped: they have no place in a map. Their ids are listed in
  ``skipped_invalid_pose``. A finite pose is projected onto SO(3); one further than
  `NEAR_RIGID_TOLERANCE` from rigid is a format error.
- Frame ids are the frame index in the file (``"0"``, ``"1"``, ...), so they match the exporter's names;
  skipped frames leave gaps. Timestamps are ``timestamp_depth`` as stored (ScanNet does not document the
  unit) and None when 0.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from model.data.errors import DatasetFormatError
from model.data.sources.images import decode_color, decode_depth
from model.data.sources.sens import (
    SensFrameRecord,
    decode_sens_color,
    decode_sens_depth,
    read_sens_bytes,
    read_sens_index,
)
from model.data.sources.source import FrameSource
from model.data.sources.textfiles import checked_pose, read_matrix, require_dir
from model.geometry.errors import InvalidIntrinsicsError
from model.geometry.frame import Intrinsics, RGBDFrame


@dataclass(frozen=True)
class ScanNetOptions:
    """How a ScanNet scene is read.

    depth_scale: depth units per metre; None = the .sens header's depth_shift (1000 for exported folders).
    intrinsics: overrides intrinsic_depth.
    load_color: decode colour images (False yields color=None and does not require colour files).
    """

    depth_scale: float | None = None
    intrinsics: Intrinsics | None = None
    load_color: bool = True


def intrinsics_from_matrix(matrix: np.ndarray, path: Path) -> Intrinsics:
    """K = matrix[:3, :3] of a 3 x 3 or 4 x 4 intrinsic matrix -> Intrinsics (errors name path)."""
    try:
        return Intrinsics(
            fx=float(matrix[0, 0]), fy=float(matrix[1, 1]), cx=float(matrix[0, 2]), cy=float(matrix[1, 2])
        )
    except InvalidIntrinsicsError as error:
        raise DatasetFormatError(path, f"invalid depth intrinsics: {error}") from error


def _find_sens(path: Path) -> Path | None:
    if path.is_file() and path.suffix == ".sens":
        return path
    if path.is_dir():
        preferred = path / f"{path.name}.sens"
        if preferred.is_file():
            return preferred
        found = sorted(path.glob("*.sens"))
        if len(found) > 1:
            raise DatasetFormatError(
                path, f"several .sens files ({', '.join(p.name for p in found)}); pass one"
            )
        return found[0] if found else None
    return None


class ScanNetSensSource(FrameSource):
    """Frames of one ScanNet ``.sens`` file (see the module docstring)."""

    def __init__(self, path: Path | str, options: ScanNetOptions | None = None) -> None:
        given = Path(path)
        sens = _find_sens(given)
        if sens is None:
            raise DatasetFormatError(given, "no .sens file")
        self.path = sens
        self.options = options or ScanNetOptions()
        self.name = sens.stem
        self.header, records = read_sens_index(sens)
        self.intrinsics = self.options.intrinsics or intrinsics_from_matrix(self.header.intrinsic_depth, sens)
        self.depth_scale = self.options.depth_scale or self.header.depth_shift
        if not np.isfinite(self.depth_scale) or self.depth_scale <= 0:
            raise DatasetFormatError(sens, f"depth_shift {self.depth_scale} is not a positive number")
        self.skipped_invalid_pose: list[str] = []
        self._records: list[SensFrameRecord] = []
        self._poses: list[np.ndarray] = []
        for record in records:
            if not np.all(np.isfinite(record.camera_to_world)):
                self.skipped_invalid_pose.append(str(record.index))
                continue
            self._poses.append(checked_pose(record.camera_to_world, sens, f"of frame {record.index}"))
            self._records.append(record)

    @property
    def frame_ids(self) -> list[str]:
        return [str(record.index) for record in self._records]

    def _read(self, index: int) -> RGBDFrame:
        record = self._records[index]
        depth_data = read_sens_bytes(self.path, record.depth_offset, record.depth_bytes)
        color = None
        if self.options.load_color:
            color_data = read_sens_bytes(self.path, record.color_offset, record.color_bytes)
            color = decode_sens_color(color_data, self.header, self.path, record.index)
        return RGBDFrame(
            frame_id=str(record.index),
            depth=decode_sens_depth(depth_data, self.header, self.path, record.index),
            depth_scale=float(self.depth_scale),
            intrinsics=self.intrinsics,
            color=color,
            pose=self._poses[index].copy(),
            timestamp=float(record.timestamp_depth) if record.timestamp_depth else None,
        )


class ScanNetExportSource(FrameSource):
    """An exported ScanNet scene: ``color/ depth/ pose/ intrinsic/`` (see the module docstring)."""

    def __init__(self, path: Path | str, options: ScanNetOptions | None = None) -> None:
        self.root = require_dir(Path(path), "exported ScanNet scene folder")
        self.options = options or ScanNetOptions()
        self.name = self.root.name
        depth_dir = require_dir(self.root / "depth", "depth folder")
        pose_dir = require_dir(self.root / "pose", "pose folder")
        if self.options.intrinsics is not None:
            self.intrinsics = self.options.intrinsics
        else:
            k_path = self.root / "intrinsic" / "intrinsic_depth.txt"
            self.intrinsics = intrinsics_from_matrix(read_matrix(k_path, 4, 4, "intrinsics file"), k_path)
        self.depth_scale = self.options.depth_scale or 1000.0
        stems = sorted((p.stem for p in depth_dir.glob("*.png") if p.stem.isdigit()), key=int)
        if not stems:
            raise DatasetFormatError(depth_dir, "no N.png depth images")
        pose_names = set(os.listdir(pose_dir))
        pose_count = sum(1 for name in pose_names if name.endswith(".txt"))
        if pose_count != len(stems):
            raise DatasetFormatError(pose_dir, f"{pose_count} pose files but {len(stems)} depth images")
        color_names: set[str] = set()
        if self.options.load_color:
            color_names = set(os.listdir(require_dir(self.root / "color", "colour folder")))
        self.skipped_invalid_pose: list[str] = []
        self._frames: list[tuple[str, np.ndarray, Path | None]] = []
        for stem in stems:
            pose_path = pose_dir / f"{stem}.txt"
            if pose_path.name not in pose_names:
                raise DatasetFormatError(pose_path, "missing pose file (every depth image needs one)")
            pose = read_matrix(pose_path, 4, 4, "pose file")
            if not np.all(np.isfinite(pose)):
                self.skipped_invalid_pose.append(stem)
                continue
            color = None
            if self.options.load_color:
                found = [f"{stem}{ext}" for ext in (".jpg", ".png") if f"{stem}{ext}" in color_names]
                if not found:
                    raise DatasetFormatError(self.root / "color" / f"{stem}.jpg", "missing colour image")
                color = self.root / "color" / found[0]
            self._frames.append((stem, checked_pose(pose, pose_path), color))

    @property
    def frame_ids(self) -> list[str]:
        return [stem for stem, _, _ in self._frames]

    def _read(self, index: int) -> RGBDFrame:
        stem, pose, color = self._frames[index]
        return RGBDFrame(
            frame_id=stem,
            depth=decode_depth(self.root / "depth" / f"{stem}.png"),
            depth_scale=float(self.depth_scale),
            intrinsics=self.intrinsics,
            color=decode_color(color) if color is not None else None,
            pose=pose.copy(),
        )


def open_scannet(path: Path | str, options: ScanNetOptions | None = None) -> FrameSource:
    """A ScanNet scene: the ``.sens`` file when there is one, else the exported folders."""
    path = Path(path)
    if not path.exists():
        raise DatasetFormatError(path, "missing ScanNet scene (no such file or folder)")
    if _find_sens(path) is not None:
        return ScanNetSensSource(path, options)
    if path.is_dir() and (path / "depth").is_dir() and (path / "pose").is_dir():
        return ScanNetExportSource(path, options)
    raise DatasetFormatError(
        path, "neither a .sens file nor an exported scene (color/ depth/ pose/ intrinsic/)"
    )
