"""Synthetic registration problems with a known answer, for tests and benchmarks.

A room corner seen by the candidate camera (floor, back and side walls, a box on the floor; about
8.5 m^2, so 3000 points lie ~5 cm apart, like a preprocessed frame), sampled uniformly by area with exact normals facing the camera; the query camera sees the same surfaces from
another pose. The candidate's SCC centres are some of its points, the query's centres the same physical
points in the query frame; a share of the query centres carries the feature of another candidate centre,
so matching by feature gives that share of outlier correspondences.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from model.geometry.pose import axis_angle_to_matrix, make_pose, rigid_inverse
from model.geometry.registration.estimate import FrameGeometry

# Rectangles (origin corner, edge u, edge v) in the candidate camera frame (OpenCV: y down, z forward).
_RECTS = (
    ((-1.0, 0.5, 0.25), (2.0, 0.0, 0.0), (0.0, 0.0, 1.75)),  # floor, 0.5 m below the camera
    ((-1.0, -0.75, 2.0), (2.0, 0.0, 0.0), (0.0, 1.25, 0.0)),  # back wall
    ((-1.0, -0.75, 0.25), (0.0, 0.0, 1.75), (0.0, 1.25, 0.0)),  # left wall
    ((0.15, 0.1, 1.0), (0.3, 0.0, 0.0), (0.0, 0.4, 0.0)),  # box: front face
    ((0.15, 0.1, 1.0), (0.3, 0.0, 0.0), (0.0, 0.0, 0.3)),  # box: top face
    ((0.15, 0.1, 1.0), (0.0, 0.0, 0.3), (0.0, 0.4, 0.0)),  # box: left face
)


@dataclass(frozen=True, eq=False)
class SyntheticPair:
    """query, candidate (FrameGeometry, candidate.pose set); query_to_candidate [4 x 4] the true motion;
    inlier [M] bool: which query centres carry their own feature (a right correspondence)."""

    query: FrameGeometry
    candidate: FrameGeometry
    query_to_candidate: np.ndarray
    inlier: np.ndarray


def sample_room(num_points: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """num_points points [N x 3] float64 on the room's surfaces (uniform by area) and their unit normals
    [N x 3] facing the origin (the candidate camera)."""
    origins = np.array([r[0] for r in _RECTS])
    us = np.array([r[1] for r in _RECTS])
    vs = np.array([r[2] for r in _RECTS])
    normals = np.cross(us, vs)
    areas = np.linalg.norm(normals, axis=1)
    normals /= areas[:, None]
    # Face each plane toward the camera: n . (0 - p) >= 0.
    normals *= np.where(np.einsum("ri,ri->r", normals, origins) > 0, -1.0, 1.0)[:, None]
    which = rng.choice(len(_RECTS), size=num_points, p=areas / areas.sum())
    st = rng.random((num_points, 2))
    points = origins[which] + st[:, :1] * us[which] + st[:, 1:] * vs[which]
    return points, normals[which]


def random_motion(rotation_deg: float, translation: float, rng: np.random.Generator) -> np.ndarray:
    """A rigid [4 x 4] rotating rotation_deg about a random axis and translating by `translation` metres."""
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    direction = rng.normal(size=3)
    direction /= np.linalg.norm(direction)
    return make_pose(axis_angle_to_matrix(np.radians(rotation_deg) * axis), translation * direction)


def make_pair(
    *,
    num_points: int = 3000,
    num_centres: int = 100,
    outlier_ratio: float = 0.5,
    point_noise: float = 0.0,
    centre_noise: float = 0.0,
    rotation_deg: float = 20.0,
    translation: float = 0.2,
    feature_dim: int = 256,
    seed: int = 0,
) -> SyntheticPair:
    """A query / candidate pair with a known query -> candidate motion (see the module docstring).

    point_noise, centre_noise: std of Gaussian noise (metres) on every query point / query centre.
    Points and features are float32, like stored frames; the candidate's map pose is a random motion.
    """
    rng = np.random.default_rng(seed)
    truth = random_motion(rotation_deg, translation, rng)
    to_query = rigid_inverse(truth)
    cand_points, cand_normals = sample_room(num_points, rng)
    query_cand_frame, query_normals = sample_room(num_points, rng)
    query_points = query_cand_frame @ to_query[:3, :3].T + to_query[:3, 3]
    query_normals = query_normals @ to_query[:3, :3].T
    query_points += rng.normal(scale=point_noise, size=query_points.shape) if point_noise else 0.0
    centre_idx = rng.choice(num_points, size=num_centres, replace=False)
    cand_centres = cand_points[centre_idx]
    query_centres = cand_centres @ to_query[:3, :3].T + to_query[:3, 3]
    query_centres += rng.normal(scale=centre_noise, size=query_centres.shape) if centre_noise else 0.0
    cand_feat = rng.normal(size=(num_centres, feature_dim))
    order = np.arange(num_centres)
    outliers = rng.choice(num_centres, size=round(outlier_ratio * num_centres), replace=False)
    # A derangement of the outliers' features (a cyclic shift) so none keeps its own.
    order[outliers] = np.roll(outliers, 1) if len(outliers) > 1 else order[outliers]
    query_feat = cand_feat[order] + 0.05 * rng.normal(size=cand_feat.shape)
    candidate = FrameGeometry(
        centre_xyz=cand_centres.astype(np.float32),
        centre_features=cand_feat.astype(np.float16),
        points=cand_points.astype(np.float32),
        normals=cand_normals.astype(np.float32),
        pose=random_motion(30.0, 1.0, rng),
    )
    query = FrameGeometry(
        centre_xyz=query_centres.astype(np.float32),
        centre_features=query_feat.astype(np.float16),
        points=query_points.astype(np.float32),
        normals=query_normals.astype(np.float32),
    )
    return SyntheticPair(
        query=query, candidate=candidate, query_to_candidate=truth, inlier=order == np.arange(num_centres)
    )
