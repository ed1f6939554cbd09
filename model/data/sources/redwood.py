"""Redwood / Augmented ICL-NUIM sequences in Open3D's layout.

``<root>/image/NNNNN.{jpg,png}`` (``color/`` or ``rgb/`` also accepted), ``<root>/depth/NNNNN.png`` (uint16
millimetres, scale 1000) and ``<root>/trajectory.log``: per frame one metadata line of three integers
(Open3D writes ``i i i+1``) followed by the 4 rows of the camera->world pose. The k-th log entry belongs to
the k-th image in sorted order (Open3D's convention; the metadata is not an index we rely on), so the
numbers of colour images, depth images and log entries must match, and colour/depth stems must pair up.
Frame ids are the file stems (``"00012"``). Intrinsics default to the ICL-NUIM/Redwood 525, 525, 319.5,
239.5 and can be overridden.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from model.data.errors import DatasetFormatError
from model.data.sources.images import decode_color, decode_depth
from model.data.sources.source import FrameSource
from model.data.sources.textfiles import checked_pose, parse_floats, read_text, require_dir
from model.geometry.frame import Intrinsics, RGBDFrame

REDWOOD_INTRINSICS = Intrinsics(fx=525.0, fy=525.0, cx=319.5, cy=239.5)
_COLOR_FOLDERS = ("image", "color", "rgb")
_COLOR_SUFFIXES = (".jpg", ".jpeg", ".png")


@dataclass(frozen=True)
class RedwoodOptions:
    """How a Redwood/ICL-NUIM folder is read.

    intrinsics: the depth camera (default 525, 525, 319.5, 239.5).
    depth_scale: depth units per metre (millimetres: 1000).
    trajectory: name of the log file inside the folder.
    load_color: decode colour images (False yields color=None and does not require a colour folder).
    """

    intrinsics: Intrinsics = REDWOOD_INTRINSICS
    depth_scale: float = 1000.0
    trajectory: str = "trajectory.log"
    load_color: bool = True


def read_trajectory_log(path: Path) -> np.ndarray:
    """An Open3D ``.log`` trajectory -> poses [N x 4 x 4] float64 (each checked to be rigid)."""
    lines = [(n, line.split()) for n, line in enumerate(read_text(path, "trajectory log").splitlines(), 1)]
    lines = [(n, tokens) for n, tokens in lines if tokens]
    if len(lines) % 5:
        raise DatasetFormatError(
            path, f"{len(lines)} non-empty lines: not a multiple of 5 (metadata + 4 rows)"
        )
    poses = np.empty((len(lines) // 5, 4, 4))
    for k in range(len(poses)):
        meta_line, meta = lines[5 * k]
        if len(meta) != 3 or not all(token.lstrip("-").isdigit() for token in meta):
            raise DatasetFormatError(
                path, f"line {meta_line}: expected a metadata line of 3 integers, got {meta}"
            )
        for r in range(4):
            number, tokens = lines[5 * k + 1 + r]
            if len(tokens) != 4:
                raise DatasetFormatError(path, f"line {number}: expected 4 numbers, got {' '.join(tokens)!r}")
            poses[k, r] = parse_floats(tokens, path, number)
        poses[k] = checked_pose(poses[k], path, f"of entry {k} (line {meta_line})")
    return poses


def _listing(folder: Path, suffixes: tuple[str, ...]) -> list[Path]:
    return sorted(p for p in folder.iterdir() if p.suffix.lower() in suffixes)


class RedwoodSource(FrameSource):
    """A Redwood / ICL-NUIM folder in Open3D's layout (see the module docstring)."""

    def __init__(self, path: Path | str, options: RedwoodOptions | None = None) -> None:
        self.root = require_dir(Path(path), "Redwood/ICL-NUIM folder")
        self.options = options or RedwoodOptions()
        self.name = self.root.name
        self.intrinsics = self.options.intrinsics
        depth_files = _listing(require_dir(self.root / "depth", "depth folder"), (".png",))
        log = self.root / self.options.trajectory
        self._poses = read_trajectory_log(log)
        self._color: list[Path] | None = None
        if self.options.load_color:
            folders = [self.root / name for name in _COLOR_FOLDERS if (self.root / name).is_dir()]
            if not folders:
                raise DatasetFormatError(
                    self.root / "image", "missing colour folder (image/, color/ or rgb/)"
                )
            self._color = _listing(folders[0], _COLOR_SUFFIXES)
            if len(self._color) != len(depth_files):
                raise DatasetFormatError(
                    folders[0], f"{len(self._color)} colour images but {len(depth_files)} depth images"
                )
            for color, depth in zip(self._color, depth_files, strict=True):
                if color.stem != depth.stem:
                    raise DatasetFormatError(
                        color, f"colour image has no depth partner (next depth is {depth.name})"
                    )
        if len(self._poses) != len(depth_files):
            raise DatasetFormatError(
                log, f"{len(self._poses)} trajectory entries but {len(depth_files)} depth images"
            )
        if not depth_files:
            raise DatasetFormatError(self.root / "depth", "no depth images")
        self._depth = depth_files

    @property
    def frame_ids(self) -> list[str]:
        return [path.stem for path in self._depth]

    def _read(self, index: int) -> RGBDFrame:
        depth_path = self._depth[index]
        return RGBDFrame(
            frame_id=depth_path.stem,
            depth=decode_depth(depth_path),
            depth_scale=self.options.depth_scale,
            intrinsics=self.intrinsics,
            color=decode_color(self._color[index]) if self._color is not None else None,
            pose=self._poses[index].copy(),
        )
