"""Writers of tiny datasets in each reader's exact on-disk format, with known poses, depth and colour.

Each ``write_*`` function builds a dataset under a folder and returns what it wrote (``Written``), so a test
can compare the reader's output with the truth. Fixtures hand the functions to tests (conftest modules are
not importable by name).
"""

from __future__ import annotations

import io
import math
import struct
import zlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from model.geometry.frame import Intrinsics
from model.geometry.pose import axis_angle_to_matrix, make_pose, matrix_to_quaternion, rigid_inverse

DEPTH_SHAPE = (6, 8)  # H, W


@dataclass
class Written:
    """What a writer put on disk: per frame id, the pose [4 x 4], depth [H x W] uint16, colour [H x W x 3]."""

    root: Path
    ids: list[str] = field(default_factory=list)
    poses: dict[str, np.ndarray] = field(default_factory=dict)
    depths: dict[str, np.ndarray] = field(default_factory=dict)
    colors: dict[str, np.ndarray] = field(default_factory=dict)
    intrinsics: Intrinsics | None = None


def pose_of(k: int) -> np.ndarray:
    """A distinct rigid camera->world pose for frame k (rotation about a tilted axis, a translation)."""
    rotation = axis_angle_to_matrix(np.array([0.1, 0.2 + 0.05 * k, 0.3]) * (1 + 0.2 * k))
    return make_pose(rotation, np.array([0.5 * k, -0.25 * k, 1.0 + 0.1 * k]))


def depth_of(k: int, shape: tuple[int, int] = DEPTH_SHAPE) -> np.ndarray:
    """A distinct uint16 depth image for frame k, with one invalid (0) pixel."""
    h, w = shape
    depth = (1000 + 37 * k + np.arange(h * w, dtype=np.uint16).reshape(h, w) * 11).astype(np.uint16)
    depth[0, 0] = 0
    return depth


def color_of(k: int, shape: tuple[int, int] = DEPTH_SHAPE) -> np.ndarray:
    """A distinct uint8 RGB image for frame k (written losslessly as PNG, or raw in .sens)."""
    h, w = shape
    base = np.arange(h * w * 3, dtype=np.int64).reshape(h, w, 3)
    return ((base * 7 + 40 * k) % 256).astype(np.uint8)


def write_png16(path: Path, depth: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(depth.astype(np.uint16)).save(path)


def write_rgb(path: Path, color: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(color).save(path)


def write_matrix(path: Path, matrix: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(" ".join(f"{v:.12g}" for v in row) for row in matrix) + "\n")


def write_tum(root: Path, name: str = "rgbd_dataset_freiburg2_tiny") -> Written:
    """A TUM folder: 5 depth frames at 0.1 s spacing, colour 5 ms later except frame 3 (none within 20 ms),
    100 Hz ground truth of a camera translating along x at 1 m/s with a 0.5 s hole covering frame 4."""
    folder = root / name
    out = Written(folder)
    t0 = 1000.0
    depth_lines, rgb_lines, gt_lines = ["# depth maps", "# timestamp filename"], ["# color images"], ["# gt"]
    for k in range(5):
        t = t0 + 0.1 * k
        depth_name = f"depth/{t:.6f}.png"
        write_png16(folder / depth_name, depth_of(k))
        depth_lines.append(f"{t:.6f} {depth_name}")
        if k != 3:
            rgb_name = f"rgb/{t + 0.005:.6f}.png"
            write_rgb(folder / rgb_name, color_of(k))
            rgb_lines.append(f"{t + 0.005:.6f} {rgb_name}")
        if k in (0, 1, 2):
            out.ids.append(depth_name)
            out.depths[depth_name] = depth_of(k)
            out.colors[depth_name] = color_of(k)
            out.poses[depth_name] = make_pose(
                axis_angle_to_matrix(np.array([0.0, 0.0, 0.3])), [t - t0, 0.0, 1.0]
            )
    q = matrix_to_quaternion(axis_angle_to_matrix(np.array([0.0, 0.0, 0.3])))
    for j in range(-20, 60):  # 100 Hz, but nothing between t0+0.35 and t0+0.55 (frame 4 at t0+0.4)
        t = t0 + 0.01 * j + 0.003
        if 0.35 < t - t0 < 0.55:
            continue
        gt_lines.append(f"{t:.4f} {t - t0:.6f} 0 1 {q[0]:.9f} {q[1]:.9f} {q[2]:.9f} {q[3]:.9f}")
    (folder / "depth.txt").write_text("\n".join(depth_lines) + "\n")
    (folder / "rgb.txt").write_text("\n".join(rgb_lines) + "\n")
    (folder / "groundtruth.txt").write_text("\n".join(gt_lines) + "\n")
    out.intrinsics = Intrinsics(520.9, 521.0, 325.1, 249.7)
    return out


def write_sevenscenes(root: Path, sequences: tuple[str, ...] = ("seq-01",), frames: int = 3) -> Written:
    """A 7-Scenes root with camera-intrinsics.txt and ``frames`` frames per sequence (png colour)."""
    out = Written(root, intrinsics=Intrinsics(570.5, 571.0, 3.5, 2.5))
    k_matrix = np.array([[570.5, 0, 3.5], [0, 571.0, 2.5], [0, 0, 1]])
    root.mkdir(parents=True, exist_ok=True)
    write_matrix(root / "camera-intrinsics.txt", k_matrix)
    k = 0
    for seq in sequences:
        for n in range(frames):
            stem = f"frame-{n:06d}"
            write_png16(root / seq / f"{stem}.depth.png", depth_of(k))
            write_rgb(root / seq / f"{stem}.color.png", color_of(k))
            write_matrix(root / seq / f"{stem}.pose.txt", pose_of(k))
            frame_id = f"{seq}/{stem}" if len(sequences) > 1 else stem
            out.ids.append(frame_id)
            out.poses[frame_id], out.depths[frame_id], out.colors[frame_id] = (
                pose_of(k),
                depth_of(k),
                color_of(k),
            )
            k += 1
    return out


def write_redwood(root: Path, frames: int = 4) -> Written:
    """An Open3D-layout folder: image/NNNNN.png, depth/NNNNN.png, trajectory.log (``i i i+1`` metadata)."""
    out = Written(root, intrinsics=Intrinsics(525.0, 525.0, 319.5, 239.5))
    entries = []
    for k in range(frames):
        stem = f"{k:05d}"
        write_png16(root / "depth" / f"{stem}.png", depth_of(k))
        write_rgb(root / "image" / f"{stem}.png", color_of(k))
        entries.append(
            f"{k} {k} {k + 1}\n" + "\n".join(" ".join(f"{v:.12f}" for v in row) for row in pose_of(k))
        )
        out.ids.append(stem)
        out.poses[stem], out.depths[stem], out.colors[stem] = pose_of(k), depth_of(k), color_of(k)
    (root / "trajectory.log").write_text("\n".join(entries) + "\n")
    return out


SCANNET_K_DEPTH = np.array([[577.6, 0, 3.7, 0], [0, 578.7, 2.6, 0], [0, 0, 1, 0], [0, 0, 0, 1]])
SCANNET_K_COLOR = np.array([[1170.2, 0, 647.8, 0], [0, 1170.2, 483.7, 0], [0, 0, 1, 0], [0, 0, 0, 1]])


def write_sens(
    path: Path,
    frames: int = 4,
    invalid: tuple[int, ...] = (2,),
    depth_shift: float = 1000.0,
    color_compression: int = 0,
    rotation_scale: float = 1.0,
) -> Written:
    """A version-4 ``.sens`` file: raw (0) or jpeg (2) colour, zlib depth; frames in ``invalid`` get -inf poses.
    ``rotation_scale`` scales the stored rotations (near-rigid poses, as real ground truth has them)."""
    out = Written(path, intrinsics=Intrinsics(577.6, 578.7, 3.7, 2.6))
    h, w = DEPTH_SHAPE
    name = b"StructureSensor"
    header = struct.pack("<I", 4) + struct.pack("<Q", len(name)) + name
    for matrix in (SCANNET_K_COLOR, np.eye(4), SCANNET_K_DEPTH, np.eye(4)):
        header += np.asarray(matrix, dtype="<f4").tobytes()
    header += struct.pack("<2i4IfQ", color_compression, 1, w, h, w, h, depth_shift, frames)
    body = b""
    for k in range(frames):
        pose = np.full((4, 4), -np.inf) if k in invalid else pose_of(k)
        pose[:3, :3] *= rotation_scale
        depth = zlib.compress(depth_of(k).astype("<u2").tobytes())
        if color_compression == 0:
            color = color_of(k).tobytes()
        else:
            buffer = io.BytesIO()
            Image.fromarray(color_of(k)).save(buffer, format="JPEG", quality=95)
            color = buffer.getvalue()
        body += np.asarray(pose, dtype="<f4").tobytes()
        body += struct.pack("<4Q", 1000 + k, 2000 + k, len(color), len(depth)) + color + depth
        if k not in invalid:
            out.ids.append(str(k))
            out.poses[str(k)] = pose_of(k).astype(np.float32).astype(np.float64)
            out.depths[str(k)], out.colors[str(k)] = depth_of(k), color_of(k)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(header + body)
    return out


def write_scannet_export(root: Path, frames: int = 4, invalid: tuple[int, ...] = (1,)) -> Written:
    """An exported ScanNet scene: color/N.png, depth/N.png, pose/N.txt (-inf for invalid), intrinsic/."""
    out = Written(root, intrinsics=Intrinsics(577.6, 578.7, 3.7, 2.6))
    write_matrix(root / "intrinsic" / "intrinsic_depth.txt", SCANNET_K_DEPTH)
    write_matrix(root / "intrinsic" / "intrinsic_color.txt", SCANNET_K_COLOR)
    for k in range(frames):
        write_png16(root / "depth" / f"{k}.png", depth_of(k))
        write_rgb(root / "color" / f"{k}.png", color_of(k))
        write_matrix(root / "pose" / f"{k}.txt", np.full((4, 4), -np.inf) if k in invalid else pose_of(k))
        if k not in invalid:
            out.ids.append(str(k))
            out.poses[str(k)], out.depths[str(k)], out.colors[str(k)] = pose_of(k), depth_of(k), color_of(k)
    return out


def write_arkit(root: Path, video: str = "41069021") -> Written:
    """An ARKitScenes 3DOD scene ``<root>/<video>/<video>_frames/`` with 4 frames:
    frame 0 matches the trajectory exactly, frame 1 is 3 ms off it, frame 2 has no trajectory sample
    within 5 ms (dropped), frame 3's .pincam is named 1 ms later than its images."""
    frames_dir = root / video / f"{video}_frames"
    out = Written(root / video, intrinsics=Intrinsics(211.9, 212.1, 3.6, 2.4))
    stamps = [6845.234, 6845.317, 6845.401, 6845.484]
    traj_stamps = [6845.23412, 6845.32, 6845.39, 6845.484]
    lines = []
    for k, (stamp, traj_stamp) in enumerate(zip(stamps, traj_stamps, strict=True)):
        stem = f"{video}_{stamp:.3f}"
        write_png16(frames_dir / "lowres_depth" / f"{stem}.png", depth_of(k))
        write_rgb(frames_dir / "lowres_wide" / f"{stem}.png", color_of(k))
        pincam_stamp = stamp + 0.001 if k == 3 else stamp
        pincam = frames_dir / "lowres_wide_intrinsics" / f"{video}_{pincam_stamp:.3f}.pincam"
        pincam.parent.mkdir(parents=True, exist_ok=True)
        pincam.write_text(f"{DEPTH_SHAPE[1]} {DEPTH_SHAPE[0]} 211.9 212.1 3.6 2.4\n")
        world_to_camera = rigid_inverse(pose_of(k))
        angle_axis = _matrix_to_axis_angle(world_to_camera[:3, :3])
        values = [traj_stamp, *angle_axis, *world_to_camera[:3, 3]]
        lines.append(" ".join(f"{v:.12f}" for v in values))
        if k != 2:
            out.ids.append(stem)
            out.poses[stem], out.depths[stem], out.colors[stem] = pose_of(k), depth_of(k), color_of(k)
    (frames_dir / "lowres_wide.traj").write_text("\n".join(lines) + "\n")
    return out


def _matrix_to_axis_angle(rotation: np.ndarray) -> np.ndarray:
    """Rotation [3 x 3] -> axis-angle vector [3] (through the quaternion; fine away from 180 degrees)."""
    x, y, z, w = matrix_to_quaternion(rotation)
    angle = 2.0 * math.atan2(math.sqrt(x * x + y * y + z * z), w)
    s = math.sqrt(max(1.0 - w * w, 1e-300))
    return np.array([x, y, z]) / s * angle


@pytest.fixture
def writers():
    """The dataset writers of this module, as attributes (``writers.tum(tmp_path)``...)."""

    class _Writers:
        tum = staticmethod(write_tum)
        sevenscenes = staticmethod(write_sevenscenes)
        redwood = staticmethod(write_redwood)
        sens = staticmethod(write_sens)
        scannet_export = staticmethod(write_scannet_export)
        arkit = staticmethod(write_arkit)
        png16 = staticmethod(write_png16)
        rgb = staticmethod(write_rgb)
        matrix = staticmethod(write_matrix)
        pose_of = staticmethod(pose_of)

    return _Writers
