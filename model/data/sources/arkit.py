"""ARKitScenes (3DOD release): ``<root>/{Training,Validation}/<id>/<id>_frames/``.

The frames folder holds ``lowres_wide/<id>_<ts>.png`` (RGB 256 x 192), ``lowres_depth/<id>_<ts>.png``
(uint16 millimetres, scale 1000, same size), ``lowres_wide_intrinsics/<id>_<ts>.pincam`` (one line
``w h fx fy cx cy``) and ``lowres_wide.traj`` (one line per pose: ``ts ax ay az tx ty tz``, an axis-angle
rotation and a translation of the world->camera transform). The reader accepts either ``<id>/`` or
``<id>_frames/`` as its path.

Matching (spec section 6, as the authors do it):
- Pose: the trajectory line whose timestamp, rounded to 3 decimals, equals the frame's (``"6845.234"``);
  else the nearest trajectory timestamp within ``max_pose_dt`` (5 ms). No interpolation: the trajectory
  runs at the frame rate, so a frame either has its sample or lies in a tracking gap. The world->camera
  matrix is inverted to camera->world; its camera axes are already OpenCV's (x right, y down, z forward:
  the depth back-projects with the plain pinhole model). Frames without a pose are dropped
  (``dropped_without_pose``).
- Intrinsics: ``<id>_<ts>.pincam``, else the names for ts - 0.001 and ts + 0.001 (the two streams' stamps
  are rounded independently). Frames without intrinsics are dropped (``dropped_without_intrinsics``).
  When the depth image's size differs from the pincam's w x h, the intrinsics are rescaled to the depth.
Frames are ordered by timestamp; ids are the file stems ``<id>_<ts>``; timestamps are seconds.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from model.data.errors import DatasetFormatError
from model.data.sources.images import decode_color, decode_depth
from model.data.sources.source import FrameSource
from model.data.sources.textfiles import checked_pose, parse_floats, read_text, require_dir
from model.geometry.errors import InvalidIntrinsicsError, InvalidPoseError
from model.geometry.frame import Intrinsics, RGBDFrame
from model.geometry.pose import axis_angle_to_matrix, make_pose, rigid_inverse


@dataclass(frozen=True)
class ARKitOptions:
    """How an ARKitScenes scene is read.

    depth_scale: depth units per metre (millimetres: 1000).
    max_pose_dt: seconds between a frame and the nearest trajectory sample when no exact key matches.
    intrinsics_dt: the timestamp offsets tried for the .pincam file, in order.
    load_color: decode lowres_wide colour images (False yields color=None and does not require them).
    """

    depth_scale: float = 1000.0
    max_pose_dt: float = 0.005
    intrinsics_dt: tuple[float, ...] = (0.0, -0.001, 0.001)
    load_color: bool = True


@dataclass(frozen=True)
class _Entry:
    stem: str
    timestamp: float
    pose: np.ndarray
    intrinsics_file: Path


def timestamp_key(timestamp: float) -> str:
    """ARKitScenes' 3-decimal timestamp key (``6845.2341 -> "6845.234"``)."""
    return f"{round(timestamp, 3):.3f}"


def read_traj(path: Path) -> tuple[dict[str, np.ndarray], np.ndarray, np.ndarray]:
    """lowres_wide.traj -> (poses by 3-decimal key, sorted timestamps [M], camera->world poses [M x 4 x 4])."""
    stamps, poses = [], []
    for number, line in enumerate(read_text(path, "trajectory").splitlines(), 1):
        tokens = line.split()
        if not tokens:
            continue
        if len(tokens) != 7:
            raise DatasetFormatError(
                path, f"line {number}: expected 7 numbers (ts ax ay az tx ty tz), got {line!r}"
            )
        values = parse_floats(tokens, path, number)
        try:
            world_to_camera = make_pose(axis_angle_to_matrix(np.array(values[1:4])), np.array(values[4:7]))
        except InvalidPoseError as error:
            raise DatasetFormatError(path, f"line {number}: {error}") from error
        camera_to_world = rigid_inverse(world_to_camera)
        poses.append(checked_pose(camera_to_world, path, f"on line {number}"))
        stamps.append(values[0])
    if not stamps:
        raise DatasetFormatError(path, "no trajectory lines")
    order = np.argsort(stamps, kind="stable")
    times = np.asarray(stamps)[order]
    stacked = np.stack(poses)[order]
    by_key = {timestamp_key(float(t)): pose for t, pose in zip(times, stacked, strict=True)}
    return by_key, times, stacked


def read_pincam(path: Path) -> tuple[int, int, Intrinsics]:
    """A .pincam file (``w h fx fy cx cy``) -> (width, height, intrinsics)."""
    tokens = read_text(path, "pincam file").split()
    if len(tokens) != 6:
        raise DatasetFormatError(path, f"expected 6 numbers (w h fx fy cx cy), got {len(tokens)}")
    w, h, fx, fy, cx, cy = parse_floats(tokens, path, 1)
    try:
        return int(w), int(h), Intrinsics(fx=fx, fy=fy, cx=cx, cy=cy)
    except InvalidIntrinsicsError as error:
        raise DatasetFormatError(path, str(error)) from error


def _frames_folder(root: Path) -> Path:
    if (root / "lowres_depth").is_dir():
        return root
    candidate = root / f"{root.name}_frames"
    if candidate.is_dir():
        return candidate
    raise DatasetFormatError(root, "not an ARKitScenes scene: no lowres_depth/ and no <id>_frames/ folder")


def _parse_stem(stem: str, path: Path) -> tuple[str, float]:
    video, _, stamp = stem.rpartition("_")
    try:
        return video, float(stamp)
    except ValueError as error:
        raise DatasetFormatError(path, "file name is not <video id>_<timestamp>.png") from error


class ARKitScenesSource(FrameSource):
    """One ARKitScenes scene (``<id>/`` or ``<id>_frames/``); see the module docstring."""

    def __init__(self, path: Path | str, options: ARKitOptions | None = None) -> None:
        given = require_dir(Path(path), "ARKitScenes scene folder")
        self.options = options or ARKitOptions()
        self.root = _frames_folder(given)
        self.name = self.root.name.removesuffix("_frames")
        depth_dir = require_dir(self.root / "lowres_depth", "depth folder")
        intrinsics_dir = require_dir(self.root / "lowres_wide_intrinsics", "intrinsics folder")
        by_key, times, poses = read_traj(self.root / "lowres_wide.traj")
        intrinsics_names = set(os.listdir(intrinsics_dir))
        color_names = set()
        if self.options.load_color:
            color_names = set(os.listdir(require_dir(self.root / "lowres_wide", "colour folder")))
        frames = []
        for name in os.listdir(depth_dir):
            if name.endswith(".png"):
                video, stamp = _parse_stem(name[:-4], depth_dir / name)
                frames.append((stamp, video, name[:-4]))
        if not frames:
            raise DatasetFormatError(depth_dir, "no depth images")
        self.dropped_without_pose: list[str] = []
        self.dropped_without_intrinsics: list[str] = []
        self._entries: list[_Entry] = []
        for stamp, video, stem in sorted(frames):
            pose = by_key.get(timestamp_key(stamp))
            if pose is None:
                k = int(np.searchsorted(times, stamp))
                near = [
                    j
                    for j in (k - 1, k)
                    if 0 <= j < len(times) and abs(times[j] - stamp) < self.options.max_pose_dt
                ]
                if near:
                    pose = poses[min(near, key=lambda j: abs(times[j] - stamp))]
            if pose is None:
                self.dropped_without_pose.append(stem)
                continue
            candidates = [f"{video}_{timestamp_key(stamp + dt)}.pincam" for dt in self.options.intrinsics_dt]
            found = next((c for c in candidates if c in intrinsics_names), None)
            if found is None:
                self.dropped_without_intrinsics.append(stem)
                continue
            if self.options.load_color and f"{stem}.png" not in color_names:
                raise DatasetFormatError(self.root / "lowres_wide" / f"{stem}.png", "missing colour image")
            self._entries.append(_Entry(stem, stamp, pose, intrinsics_dir / found))

    @property
    def frame_ids(self) -> list[str]:
        return [entry.stem for entry in self._entries]

    def _read(self, index: int) -> RGBDFrame:
        entry = self._entries[index]
        depth = decode_depth(self.root / "lowres_depth" / f"{entry.stem}.png")
        width, height, intrinsics = read_pincam(entry.intrinsics_file)
        if (depth.shape[1], depth.shape[0]) != (width, height):
            intrinsics = intrinsics.scaled(depth.shape[1] / width, depth.shape[0] / height)
        color = None
        if self.options.load_color:
            color = decode_color(self.root / "lowres_wide" / f"{entry.stem}.png")
        return RGBDFrame(
            frame_id=entry.stem,
            depth=depth,
            depth_scale=self.options.depth_scale,
            intrinsics=intrinsics,
            color=color,
            pose=entry.pose.copy(),
            timestamp=entry.timestamp,
        )
