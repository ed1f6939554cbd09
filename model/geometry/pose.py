"""Rigid camera poses: quaternions, axis-angle, validation, inversion and trajectory interpolation.

Conventions used throughout placerec: a pose is a [4 x 4] float64 matrix mapping camera coordinates to
world (map) coordinates, in metres, with OpenCV camera axes (x right, y down, z forward). Quaternions are
in TUM order ``(qx, qy, qz, qw)`` (scalar last) and need not be normalised on input.
"""

from __future__ import annotations

import math

import numpy as np

from model.geometry.errors import GeometryError, InvalidPoseError

# Default tolerance of the rigidity check: max |R^T R - I|, |det R - 1| and |bottom row - (0 0 0 1)|.
# Poses printed with 6 decimals or stored as float32 are off by ~1e-6; a 0.1 % scale or shear is 1e-3.
RIGID_TOLERANCE = 1e-4
# Tolerance of poses as real data has them, before they are projected onto SO(3) (`project_rigid`):
# 7-Scenes' ground truth has det R 0.9995-0.9999 (max |R^T R - I| ~4e-4), and a rotation built from
# TUM's 4-decimal quaternions without re-normalising is off by ~2e-4. 1e-2 keeps a 1 % scale or shear,
# which is a wrong pose rather than a rounded one, out.
NEAR_RIGID_TOLERANCE = 1e-2


def quaternion_to_matrix(q: np.ndarray) -> np.ndarray:
    """Unit quaternion q [4] (qx, qy, qz, qw) -> rotation matrix R [3 x 3] float64.

    q is normalised first; a zero-length or non-finite quaternion raises InvalidPoseError.
    """
    q = np.asarray(q, dtype=np.float64)
    if q.shape != (4,):
        raise InvalidPoseError(f"quaternion must have 4 components (qx qy qz qw), got shape {q.shape}")
    norm = float(np.linalg.norm(q))
    if not math.isfinite(norm) or norm < 1e-12:
        raise InvalidPoseError(f"quaternion {q.tolist()} is not finite or has zero length")
    x, y, z, w = q / norm
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def matrix_to_quaternion(rotation: np.ndarray) -> np.ndarray:
    """Rotation matrix [3 x 3] -> unit quaternion [4] (qx, qy, qz, qw) with qw >= 0.

    Uses the numerically stable branch on the largest diagonal term (Shepperd's method).
    """
    r = np.asarray(rotation, dtype=np.float64)
    if r.shape != (3, 3):
        raise InvalidPoseError(f"rotation must be 3 x 3, got shape {r.shape}")
    trace = r[0, 0] + r[1, 1] + r[2, 2]
    if trace > 0:
        s = 2.0 * math.sqrt(1.0 + trace)
        q = [(r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s, 0.25 * s]
    elif r[0, 0] > r[1, 1] and r[0, 0] > r[2, 2]:
        s = 2.0 * math.sqrt(max(1.0 + r[0, 0] - r[1, 1] - r[2, 2], 1e-300))
        q = [0.25 * s, (r[0, 1] + r[1, 0]) / s, (r[0, 2] + r[2, 0]) / s, (r[2, 1] - r[1, 2]) / s]
    elif r[1, 1] > r[2, 2]:
        s = 2.0 * math.sqrt(max(1.0 + r[1, 1] - r[0, 0] - r[2, 2], 1e-300))
        q = [(r[0, 1] + r[1, 0]) / s, 0.25 * s, (r[1, 2] + r[2, 1]) / s, (r[0, 2] - r[2, 0]) / s]
    else:
        s = 2.0 * math.sqrt(max(1.0 + r[2, 2] - r[0, 0] - r[1, 1], 1e-300))
        q = [(r[0, 2] + r[2, 0]) / s, (r[1, 2] + r[2, 1]) / s, 0.25 * s, (r[1, 0] - r[0, 1]) / s]
    quat = np.asarray(q)
    quat /= np.linalg.norm(quat)
    return -quat if quat[3] < 0 else quat


def axis_angle_to_matrix(rotvec: np.ndarray) -> np.ndarray:
    """Axis-angle (rotation) vector [3] (unit axis * angle in radians) -> rotation matrix [3 x 3] float64.

    Rodrigues' formula; angles below 1e-12 give the identity. ARKitScenes trajectories use this form.
    """
    v = np.asarray(rotvec, dtype=np.float64)
    if v.shape != (3,) or not np.all(np.isfinite(v)):
        raise InvalidPoseError(f"axis-angle vector must be 3 finite numbers, got {v.tolist()}")
    angle = float(np.linalg.norm(v))
    if angle < 1e-12:
        return np.eye(3)
    k = v / angle
    kx = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + math.sin(angle) * kx + (1.0 - math.cos(angle)) * (kx @ kx)


def make_pose(rotation: np.ndarray, translation: np.ndarray) -> np.ndarray:
    """rotation [3 x 3] and translation [3] -> pose [4 x 4] float64."""
    pose = np.eye(4)
    pose[:3, :3] = rotation
    pose[:3, 3] = np.asarray(translation, dtype=np.float64).reshape(3)
    return pose


def pose_from_tum(translation: np.ndarray, quaternion: np.ndarray) -> np.ndarray:
    """TUM ground-truth values t [3] (tx ty tz) and q [4] (qx qy qz qw) -> camera->world pose [4 x 4]."""
    t = np.asarray(translation, dtype=np.float64)
    if t.shape != (3,) or not np.all(np.isfinite(t)):
        raise InvalidPoseError(f"translation must be 3 finite numbers, got {t.tolist()}")
    return make_pose(quaternion_to_matrix(quaternion), t)


def pose_to_tum(pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pose [4 x 4] -> (t [3], q [4] as qx qy qz qw with qw >= 0)."""
    pose = np.asarray(pose, dtype=np.float64)
    return pose[:3, 3].copy(), matrix_to_quaternion(pose[:3, :3])


def rigid_inverse(pose: np.ndarray) -> np.ndarray:
    """Inverse of rigid transform(s) pose [... x 4 x 4] using R^T (exact for rigid input, no matrix inverse)."""
    pose = np.asarray(pose, dtype=np.float64)
    rotation_t = np.swapaxes(pose[..., :3, :3], -1, -2)
    inverse = np.zeros_like(pose)
    inverse[..., :3, :3] = rotation_t
    inverse[..., :3, 3] = -np.einsum("...ij,...j->...i", rotation_t, pose[..., :3, 3])
    inverse[..., 3, 3] = 1.0
    return inverse


def rigidity_problem(pose: np.ndarray, tol: float = RIGID_TOLERANCE) -> str | None:
    """Why pose [4 x 4] is not a finite rigid transform (a short sentence), or None when it is one."""
    pose = np.asarray(pose)
    if pose.shape != (4, 4):
        return f"expected a 4 x 4 matrix, got shape {pose.shape}"
    if not np.issubdtype(pose.dtype, np.number):
        return f"expected numbers, got dtype {pose.dtype}"
    pose = pose.astype(np.float64)
    if not np.all(np.isfinite(pose)):
        return "contains NaN or infinite values"
    bottom = np.abs(pose[3] - np.array([0.0, 0.0, 0.0, 1.0])).max()
    if bottom > tol:
        return f"bottom row is {pose[3].tolist()}, not [0, 0, 0, 1]"
    rotation = pose[:3, :3]
    det = float(np.linalg.det(rotation))
    if abs(det - 1.0) > tol:
        return f"rotation determinant is {det:.6g}, not 1 (scaled or reflected)"
    error = float(np.abs(rotation.T @ rotation - np.eye(3)).max())
    if error > tol:
        return f"rotation is not orthonormal (max |R^T R - I| = {error:.3g}; sheared or scaled)"
    return None


def is_rigid(pose: np.ndarray, tol: float = RIGID_TOLERANCE) -> bool:
    """True when pose [4 x 4] is finite, has an orthonormal rotation with det 1 and bottom row 0 0 0 1."""
    return rigidity_problem(pose, tol) is None


def check_rigid(pose: np.ndarray, name: str = "pose", tol: float = RIGID_TOLERANCE) -> np.ndarray:
    """Return pose [4 x 4] as float64, or raise InvalidPoseError naming ``name`` and what is wrong."""
    problem = rigidity_problem(pose, tol)
    if problem is not None:
        raise InvalidPoseError(f"{name} is not a rigid transform: {problem}")
    return np.asarray(pose, dtype=np.float64)


def project_rigid(
    pose: np.ndarray, name: str = "pose", tol: float = NEAR_RIGID_TOLERANCE
) -> tuple[np.ndarray, float]:
    """A near-rigid pose [4 x 4] -> (the nearest rigid pose [4 x 4] float64, the correction).

    The rotation is projected onto SO(3) by SVD (the orthonormal matrix nearest in the Frobenius norm)
    and the bottom row set to 0 0 0 1; the correction is the largest change of any of the 16 entries.
    A pose further than `tol` from rigid (see `rigidity_problem`) raises InvalidPoseError naming `name`
    and the measured error.
    """
    checked = check_rigid(pose, name, tol)
    u, _, vt = np.linalg.svd(checked[:3, :3])
    rotation = u @ vt
    if np.linalg.det(rotation) < 0:  # unreachable within tol of det 1; kept so the result is a rotation
        rotation = u @ np.diag([1.0, 1.0, -1.0]) @ vt
    projected = make_pose(rotation, checked[:3, 3])
    return projected, float(np.abs(projected - checked).max())


def slerp(q0: np.ndarray, q1: np.ndarray, weight: float) -> np.ndarray:
    """Spherical linear interpolation of unit quaternions [4] (qx qy qz qw); weight 0 -> q0, 1 -> q1.

    Takes the shorter arc (q and -q are the same rotation); falls back to normalised lerp for tiny angles.
    """
    a = np.asarray(q0, dtype=np.float64)
    b = np.asarray(q1, dtype=np.float64)
    a = a / np.linalg.norm(a)
    b = b / np.linalg.norm(b)
    dot = float(np.dot(a, b))
    if dot < 0.0:
        b = -b
        dot = -dot
    if dot > 0.9995:
        out = a + weight * (b - a)
        return out / np.linalg.norm(out)
    theta = math.acos(min(dot, 1.0))
    sin_theta = math.sin(theta)
    return (math.sin((1.0 - weight) * theta) * a + math.sin(weight * theta) * b) / sin_theta


def interpolate_pose(
    timestamps: np.ndarray,
    poses: np.ndarray,
    t: float,
    *,
    max_gap: float = math.inf,
    max_dt: float = math.inf,
    exact_tol: float = 1e-6,
    strict: bool = False,
) -> np.ndarray | None:
    """Pose of a trajectory at time t: SLERP of the rotations and linear interpolation of the translations.

    timestamps [N] strictly increasing seconds; poses [N x 4 x 4] camera->world; t seconds.
    A sample within ``exact_tol`` of t is returned as it is (no bracketing needed, so sparse keyframe
    trajectories work). Otherwise t must lie between two samples t0 < t < t1 with ``t1 - t0 <= max_gap``
    and ``min(t - t0, t1 - t) <= max_dt``. When it does not, returns None, or raises GeometryError when
    ``strict`` (the message says which limit failed).
    Returns [4 x 4] float64.
    """
    times = np.asarray(timestamps, dtype=np.float64)
    if times.ndim != 1 or len(times) == 0 or np.asarray(poses).shape != (len(times), 4, 4):
        raise GeometryError(
            f"need timestamps [N] and poses [N x 4 x 4], got {times.shape}, {np.shape(poses)}"
        )
    index = int(np.searchsorted(times, t))
    for j in (index - 1, index):
        if 0 <= j < len(times) and abs(times[j] - t) <= exact_tol:
            return np.asarray(poses[j], dtype=np.float64).copy()

    def fail(reason: str) -> None:
        if strict:
            raise GeometryError(f"no pose at t={t:.6f}: {reason}")

    if index == 0 or index == len(times):
        fail(f"outside the trajectory [{times[0]:.6f}, {times[-1]:.6f}]")
        return None
    t0, t1 = times[index - 1], times[index]
    if t1 - t0 > max_gap:
        fail(f"the bracketing samples are {t1 - t0:.4f} s apart (max_gap {max_gap} s)")
        return None
    if min(t - t0, t1 - t) > max_dt:
        fail(f"the nearest sample is {min(t - t0, t1 - t):.4f} s away (max_dt {max_dt} s)")
        return None
    weight = float((t - t0) / (t1 - t0))
    p0 = np.asarray(poses[index - 1], dtype=np.float64)
    p1 = np.asarray(poses[index], dtype=np.float64)
    rotation = quaternion_to_matrix(
        slerp(matrix_to_quaternion(p0[:3, :3]), matrix_to_quaternion(p1[:3, :3]), weight)
    )
    return make_pose(rotation, (1.0 - weight) * p0[:3, 3] + weight * p1[:3, 3])


def nearest_sample_dt(timestamps: np.ndarray, t: float) -> float:
    """|t - nearest timestamp| in seconds; timestamps [N] sorted ascending (inf when N = 0)."""
    times = np.asarray(timestamps, dtype=np.float64)
    if len(times) == 0:
        return math.inf
    index = int(np.searchsorted(times, t))
    candidates = [abs(times[j] - t) for j in (index - 1, index) if 0 <= j < len(times)]
    return float(min(candidates))
