"""On-disk frame records of a scene: one .npy array per field under ``frames/``, memory-mappable.

Layout (F frames, N = PreprocessConfig.num_points points each; row f of every array is frame f, the
order of labels.json's "frames"):

    frames/ids.npy            [F] unicode   the frame ids of labels.json
    frames/source_frames.npy  [F] unicode   the frame's name in its source (RGBDFrame.frame_id)
    frames/points.npy         [F x N x 3] float32   xyz, camera coordinates, metres (OpenCV axes)
    frames/normals.npy        [F x N x 3] float16   unit normals facing the camera
    frames/colors.npy         [F x N x 3] uint8     rgb * 255 (the network takes rgb / 255 in [0, 1])
    frames/poses.npy          [F x 4 x 4] float64   camera -> world
    frames/intrinsics.npy     [F x 4] float64       fx, fy, cx, cy of the depth image
    frames/image_sizes.npy    [F x 2] int32         height, width of the depth image
    frames/voxel_sizes.npy    [F] float32           the preprocessing voxel size chosen for the frame
    frames/num_distinct.npy   [F] int32             distinct points before fixing the count to N

Why this format: plain .npy loads with ``np.load(path, mmap_mode="r")`` (no pickle, no copy), so a
training loader touches only the rows it needs. Normals as float16 (error < 1e-3) and colours as uint8
(the sources are 8-bit; the voxel means lose at most 1/510) halve the size; xyz keeps float32.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np

from model.data.build.errors import BuildError

FRAMES_DIR = "frames"


@dataclass(frozen=True, eq=False)
class FrameRecords:
    """The arrays of a scene's frame records (shapes in the module docstring); may be memory-mapped."""

    ids: np.ndarray
    source_frames: np.ndarray
    points: np.ndarray
    normals: np.ndarray
    colors: np.ndarray
    poses: np.ndarray
    intrinsics: np.ndarray
    image_sizes: np.ndarray
    voxel_sizes: np.ndarray
    num_distinct: np.ndarray

    def __len__(self) -> int:
        return int(self.ids.shape[0])

    def network_points(self, index: int) -> np.ndarray:
        """[N x 9] float32 (x, y, z, nx, ny, nz, r, g, b) of frame ``index``, as preprocess_frame gave it
        (up to the float16 / uint8 storage rounding)."""
        return np.concatenate(
            [
                np.asarray(self.points[index], dtype=np.float32),
                np.asarray(self.normals[index], dtype=np.float32),
                np.asarray(self.colors[index], dtype=np.float32) / np.float32(255.0),
            ],
            axis=1,
        )


_DTYPES = {
    "points": np.float32,
    "normals": np.float16,
    "colors": np.uint8,
    "poses": np.float64,
    "intrinsics": np.float64,
    "image_sizes": np.int32,
    "voxel_sizes": np.float32,
    "num_distinct": np.int32,
}


def make_records(
    ids: list[str],
    source_frames: list[str],
    network_points: list[np.ndarray],
    poses: list[np.ndarray],
    intrinsics: list[tuple[float, float, float, float]],
    image_sizes: list[tuple[int, int]],
    voxel_sizes: list[float],
    num_distinct: list[int],
    num_points: int,
) -> FrameRecords:
    """Stack per-frame values into FrameRecords; network_points[f] is [N x 9] float32 (preprocess output)."""
    count = len(ids)
    points = np.stack(network_points) if count else np.zeros((0, num_points, 9), np.float32)
    colors = np.clip(np.rint(points[..., 6:9] * 255.0), 0, 255)
    return FrameRecords(
        ids=np.array(ids, dtype=str) if count else np.zeros(0, dtype="<U1"),
        source_frames=np.array(source_frames, dtype=str) if count else np.zeros(0, dtype="<U1"),
        points=points[..., 0:3].astype(np.float32),
        normals=points[..., 3:6].astype(np.float16),
        colors=colors.astype(np.uint8),
        poses=np.array(poses, dtype=np.float64).reshape(count, 4, 4),
        intrinsics=np.array(intrinsics, dtype=np.float64).reshape(count, 4),
        image_sizes=np.array(image_sizes, dtype=np.int32).reshape(count, 2),
        voxel_sizes=np.array(voxel_sizes, dtype=np.float32).reshape(count),
        num_distinct=np.array(num_distinct, dtype=np.int32).reshape(count),
    )


def write_records(scene_dir: Path, records: FrameRecords) -> Path:
    """Write records under scene_dir/frames/ (one .npy per field); returns that folder."""
    folder = scene_dir / FRAMES_DIR
    folder.mkdir(parents=True, exist_ok=True)
    for item in fields(FrameRecords):
        array = getattr(records, item.name)
        if item.name in _DTYPES:
            array = np.ascontiguousarray(array, dtype=_DTYPES[item.name])
        np.save(folder / f"{item.name}.npy", array, allow_pickle=False)
    return folder


def load_records(scene_dir: Path, mmap: bool = True) -> FrameRecords:
    """Read a scene's records (memory-mapped read-only by default); BuildError names a missing or bad file."""
    folder = Path(scene_dir) / FRAMES_DIR
    arrays = {}
    for item in fields(FrameRecords):
        path = folder / f"{item.name}.npy"
        try:
            arrays[item.name] = np.load(path, mmap_mode="r" if mmap else None, allow_pickle=False)
        except (OSError, ValueError) as error:
            raise BuildError(f"{path}: cannot read frame records ({error})") from error
    count = arrays["ids"].shape[0]
    wrong = [name for name, array in arrays.items() if array.shape[0] != count]
    if wrong:
        raise BuildError(f"{folder}: arrays {wrong} do not have {count} rows like ids.npy")
    return FrameRecords(**arrays)
