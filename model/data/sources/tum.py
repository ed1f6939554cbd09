"""TUM RGB-D benchmark sequences: ``rgb.txt``, ``depth.txt``, ``groundtruth.txt`` and the image folders.

Association rule (documented, and tested to give 720 frames on fr1/rpy as the data README states):

1. Every depth image is a candidate frame (its timestamp is the frame's timestamp).
2. Its colour image is the rgb.txt entry nearest in time, accepted when ``|t_rgb - t_depth| <= max_color_dt``
   (20 ms, TUM's ``associate.py`` window). Entries are not consumed, so two depth images may share a colour
   image (fr1 drops colour frames now and then). Depth frames without a colour image are dropped.
3. It has ground truth when the ground-truth sample nearest to the *colour* timestamp is at most
   ``max_gt_dt`` (20 ms) away. Trajectories on TUM are conventionally stamped with the colour timestamp
   (the first column of ``associate.py rgb.txt depth.txt``), and this is the rule that reproduces the
   README's count: fr1/rpy has 723 rgb, 722 depth, and 720 frames that pass (0-based depth entries 460 and
   463 are dropped: their colour images are 49 ms and 25 ms from the nearest motion-capture sample).
   ``gt_reference="depth"`` gates on the depth timestamp instead (719 frames on fr1/rpy).
4. The pose is the ground truth interpolated at the *depth* timestamp (the geometry comes from the depth
   image): SLERP/linear between the bracketing samples, which must be at most ``max_gt_gap`` apart (0.2 s,
   which bridges fr1/rpy's one 130 ms mocap dropout but no real hole). A ground-truth sample within 1 us of
   the depth timestamp is used as it is, so keyframe extracts whose ground truth sits exactly at the frame
   stamps (fr3/cabinet keyframes, 0.67 s apart) work. Frames with no pose are dropped.

Observed on the shared fr1 sequences: during fast motion, depth agrees better with the ground truth taken
20-30 ms earlier than the depth stamp (fr1/xyz frames 0 and 9: 80 % of pixels within 5 cm as published,
97 % with ``time_offset=-0.03``). The default keeps the benchmark's stamps as published.

Depth is uint16, metres = value / 5000, 0 = invalid, registered to the colour camera, so the intrinsics
are the colour camera's: they are not in the files and are chosen from the folder name (freiburg1/2/3).
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np

from model.data.errors import DatasetFormatError
from model.data.sources.images import decode_color, decode_depth
from model.data.sources.source import FrameSource
from model.data.sources.textfiles import checked_pose, parse_floats, read_text, require_dir
from model.geometry.errors import InvalidPoseError
from model.geometry.frame import Intrinsics, RGBDFrame
from model.geometry.pose import interpolate_pose, nearest_sample_dt, pose_from_tum

# The TUM benchmark's published calibrations of the three Kinects (colour camera, depth registered to it).
TUM_INTRINSICS: dict[str, Intrinsics] = {
    "freiburg1": Intrinsics(fx=517.3, fy=516.5, cx=318.6, cy=255.3),
    "freiburg2": Intrinsics(fx=520.9, fy=521.0, cx=325.1, cy=249.7),
    "freiburg3": Intrinsics(fx=535.4, fy=539.2, cx=320.1, cy=247.6),
}


@dataclass(frozen=True)
class TUMOptions:
    """How a TUM sequence is read.

    intrinsics: overrides the calibration chosen from the folder name (needed for folders whose name
        does not contain freiburg1/2/3).
    depth_scale: depth units per metre (TUM: 5000).
    max_color_dt: seconds between a depth image and its colour image.
    max_gt_dt: seconds between the reference timestamp (see gt_reference) and the nearest ground truth.
    max_gt_gap: seconds between the two ground-truth samples a pose is interpolated between.
    gt_reference: which timestamp is gated by max_gt_dt ("color", TUM's convention, or "depth").
    time_offset: seconds added to the depth timestamp before the pose is interpolated (as the ``--offset``
        of TUM's tools; 0 keeps the benchmark's ground truth as published).
    load_color: decode the colour images (False yields color=None, which is faster).
    """

    intrinsics: Intrinsics | None = None
    depth_scale: float = 5000.0
    max_color_dt: float = 0.02
    max_gt_dt: float = 0.02
    max_gt_gap: float = 0.2
    gt_reference: Literal["color", "depth"] = "color"
    time_offset: float = 0.0
    load_color: bool = True


@dataclass(frozen=True)
class _Entry:
    depth_path: str
    color_path: str
    timestamp: float
    pose: np.ndarray


def _read_list(path: Path, columns: int) -> list[tuple[int, list[str]]]:
    """Non-comment lines of a TUM list file as (line number, tokens); wrong token counts raise."""
    rows = []
    for number, line in enumerate(read_text(path, "TUM list file").splitlines(), 1):
        stripped = line.strip()
        if not stripped or stripped.startswith("#"):
            continue
        tokens = stripped.split()
        if len(tokens) != columns:
            raise DatasetFormatError(path, f"line {number}: expected {columns} columns, got {stripped!r}")
        rows.append((number, tokens))
    if not rows:
        raise DatasetFormatError(path, "no entries")
    return rows


def _read_stamped_files(path: Path) -> tuple[np.ndarray, list[str]]:
    """rgb.txt / depth.txt -> (timestamps [N] sorted, relative file paths)."""
    rows = _read_list(path, 2)
    stamps = np.array([parse_floats([tokens[0]], path, n)[0] for n, tokens in rows])
    files = [tokens[1] for _, tokens in rows]
    order = np.argsort(stamps, kind="stable")
    return stamps[order], [files[i] for i in order]


def _read_groundtruth(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """groundtruth.txt (t tx ty tz qx qy qz qw) -> (timestamps [M] sorted, poses [M x 4 x 4])."""
    rows = _read_list(path, 8)
    stamps = np.empty(len(rows))
    poses = np.empty((len(rows), 4, 4))
    for k, (number, tokens) in enumerate(rows):
        values = parse_floats(tokens, path, number)
        stamps[k] = values[0]
        try:
            poses[k] = pose_from_tum(np.array(values[1:4]), np.array(values[4:8]))
        except InvalidPoseError as error:
            raise DatasetFormatError(path, f"line {number}: {error}") from error
        poses[k] = checked_pose(poses[k], path, f"on line {number}")
    order = np.argsort(stamps, kind="stable")
    stamps, poses = stamps[order], poses[order]
    if np.any(np.diff(stamps) <= 0):
        raise DatasetFormatError(path, "timestamps are not unique")
    return stamps, poses


def tum_intrinsics(folder: Path) -> Intrinsics:
    """The calibration of the Kinect named in a TUM folder name (``rgbd_dataset_freiburg1_rpy`` -> fr1)."""
    match = re.search(r"freiburg([123])", folder.name)
    if match is None:
        raise DatasetFormatError(
            folder,
            "cannot tell the TUM camera from the folder name (expected freiburg1, freiburg2 or freiburg3); "
            "pass TUMOptions(intrinsics=Intrinsics(fx, fy, cx, cy))",
        )
    return TUM_INTRINSICS[f"freiburg{match.group(1)}"]


def _nearest(stamps: np.ndarray, t: float) -> int:
    """Index of the timestamp nearest to t in sorted stamps [N]."""
    index = int(np.searchsorted(stamps, t))
    if index == 0:
        return 0
    if index == len(stamps):
        return len(stamps) - 1
    return index if stamps[index] - t < t - stamps[index - 1] else index - 1


class TUMSource(FrameSource):
    """A TUM RGB-D sequence folder (``rgbd_dataset_freiburg1_rpy/``), associated as the module explains.

    Attributes besides the FrameSource interface: ``intrinsics``, ``dropped_without_color`` and
    ``dropped_without_pose`` (depth timestamps that did not become frames).
    """

    def __init__(self, path: Path | str, options: TUMOptions | None = None) -> None:
        self.root = require_dir(Path(path), "TUM sequence folder")
        self.options = options or TUMOptions()
        self.name = self.root.name
        self.intrinsics = self.options.intrinsics or tum_intrinsics(self.root)
        if self.options.gt_reference not in ("color", "depth"):
            raise ValueError(f"gt_reference must be 'color' or 'depth', got {self.options.gt_reference!r}")
        rgb_stamps, rgb_files = _read_stamped_files(self.root / "rgb.txt")
        depth_stamps, depth_files = _read_stamped_files(self.root / "depth.txt")
        gt_stamps, gt_poses = _read_groundtruth(self.root / "groundtruth.txt")
        self.dropped_without_color: list[float] = []
        self.dropped_without_pose: list[float] = []
        self._entries: list[_Entry] = []
        for t_depth, depth_file in zip(depth_stamps, depth_files, strict=True):
            k = _nearest(rgb_stamps, t_depth)
            if abs(rgb_stamps[k] - t_depth) > self.options.max_color_dt:
                self.dropped_without_color.append(float(t_depth))
                continue
            reference = rgb_stamps[k] if self.options.gt_reference == "color" else t_depth
            pose = None
            if nearest_sample_dt(gt_stamps, reference) <= self.options.max_gt_dt:
                pose = interpolate_pose(
                    gt_stamps,
                    gt_poses,
                    float(t_depth) + self.options.time_offset,
                    max_gap=self.options.max_gt_gap,
                )
            if pose is None:
                self.dropped_without_pose.append(float(t_depth))
                continue
            self._entries.append(_Entry(depth_file, rgb_files[k], float(t_depth), pose))
        self._ids = [entry.depth_path for entry in self._entries]

    @property
    def frame_ids(self) -> list[str]:
        return list(self._ids)

    def _read(self, index: int) -> RGBDFrame:
        entry = self._entries[index]
        depth = decode_depth(self.root / entry.depth_path)
        color = decode_color(self.root / entry.color_path) if self.options.load_color else None
        return RGBDFrame(
            frame_id=entry.depth_path,
            depth=depth,
            depth_scale=self.options.depth_scale,
            intrinsics=self.intrinsics,
            color=color,
            pose=entry.pose.copy(),
            timestamp=entry.timestamp,
        )
