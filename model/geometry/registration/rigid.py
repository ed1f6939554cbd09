"""Rigid transforms: weighted least-squares fit (Kabsch/Umeyama without scale), batched fits, SE(3) helpers.

Every transform here is a [4 x 4] float64 matrix T mapping source coordinates to target coordinates,
``target ~ R source + t``, in metres.
"""

from __future__ import annotations

import math

import numpy as np

from model.geometry.pose import rigid_inverse
from model.geometry.registration.errors import DegenerateRegistrationError, InvalidRegistrationInputError
from model.geometry.registration.inputs import as_points, as_weights

# Relative size of the second singular value of the cross-covariance (a squared length) under which the
# points are taken to be collinear (or coincident): the rotation about that line is then not determined by
# the data. 1e-6 is a spread of ~1 mm off a 1 m line, far above float32 rounding of exactly collinear
# points (~1e-7 relative, 1e-14 squared).
COLLINEAR_TOLERANCE = 1e-6
# Smallest sine of a triangle's angle at its first corner for a RANSAC triple to define a motion: flatter
# triples (under ~0.06 degrees) tilt about their long side on rounding alone.
MIN_TRIANGLE_SINE = 1e-3


def kabsch(source: np.ndarray, target: np.ndarray, weights: np.ndarray | None = None) -> np.ndarray:
    """The rigid T [4 x 4] minimising sum_i w_i |R source_i + t - target_i|^2.

    source, target [N x 3] paired rows; weights [N] >= 0 (None: all 1). Umeyama's SVD solution with the
    reflection fixed (det R = +1). Raises InvalidRegistrationInputError for malformed input and
    DegenerateRegistrationError when fewer than 3 points carry weight or they are collinear/coincident.
    """
    src = as_points(source, "source")
    dst = as_points(target, "target")
    if src.shape != dst.shape:
        raise InvalidRegistrationInputError(f"source {src.shape} and target {dst.shape} must pair up")
    w = as_weights(weights, src.shape[0])
    used = int((w > 0).sum())
    if used < 3:
        raise DegenerateRegistrationError(
            f"a rigid fit needs at least 3 weighted correspondences, got {used}"
        )
    w = w / w.sum()
    mu_src = w @ src
    mu_dst = w @ dst
    cov = (dst - mu_dst).T @ ((src - mu_src) * w[:, None])  # [3 x 3] sum w (dst - mu)(src - mu)^T
    u, s, vt = np.linalg.svd(cov)
    if s[0] <= 0.0 or s[1] <= COLLINEAR_TOLERANCE * s[0]:
        raise DegenerateRegistrationError(
            "the correspondences are collinear or coincident: the rotation about their line is undetermined"
        )
    d = np.ones(3)
    d[2] = np.sign(np.linalg.det(u @ vt)) or 1.0
    rotation = (u * d) @ vt
    transform = np.eye(4)
    transform[:3, :3] = rotation
    transform[:3, 3] = mu_dst - rotation @ mu_src
    return transform


def triangle_transforms(source: np.ndarray, target: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rigid motions of H point triples at once (RANSAC hypotheses); no validation.

    source, target [H x 3 x 3] (triple h, point k, xyz) float64. Each triple spans an orthonormal frame
    (first edge, triangle normal, their cross product); R maps the source frame onto the target frame and
    t the source centroid onto the target centroid. Exact for noise-free triples and ~20x cheaper than a
    batched SVD; with noise it leans on the first edge, which is fine for a hypothesis that is scored
    and then refitted by least squares (kabsch) on its inliers.
    Returns rotations [H x 3 x 3], translations [H x 3] and well_posed [H] bool (False for collinear or
    coincident triples, whose motion is meaningless).
    """

    def frames(tri: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        a = tri[:, 1] - tri[:, 0]
        b = tri[:, 2] - tri[:, 0]
        n = np.cross(a, b)
        a_len = np.linalg.norm(a, axis=1)
        n_len = np.linalg.norm(n, axis=1)
        # |a x b| = |a||b| sin(angle): a relative test, independent of the triangle's size.
        ok = n_len > MIN_TRIANGLE_SINE * np.maximum(a_len * np.linalg.norm(b, axis=1), 1e-300)
        e1 = a / np.where(a_len > 0, a_len, 1.0)[:, None]
        e3 = n / np.where(n_len > 0, n_len, 1.0)[:, None]
        return np.stack([e1, np.cross(e3, e1), e3], axis=2), ok  # columns e1, e2, e3

    f_src, ok_src = frames(source)
    f_dst, ok_dst = frames(target)
    rotations = f_dst @ np.swapaxes(f_src, 1, 2)
    translations = target.mean(axis=1) - np.einsum("hij,hj->hi", rotations, source.mean(axis=1))
    return rotations, translations, ok_src & ok_dst


def transform_points(transform: np.ndarray, points: np.ndarray) -> np.ndarray:
    """points [N x 3] mapped by T [4 x 4] -> [N x 3] (dtype of the product)."""
    return points @ transform[:3, :3].T + transform[:3, 3]


def se3_exp(twist: np.ndarray) -> np.ndarray:
    """Small motion twist [6] (rotation vector omega [3] in rad, then translation [3]) -> T [4 x 4].

    The rotation is exact (Rodrigues); the translation is used as given, which is what a Gauss-Newton step
    on (omega, t) parameterised as R(omega) p + t needs.
    """
    omega = twist[:3]
    angle = float(np.linalg.norm(omega))
    transform = np.eye(4)
    if angle > 1e-12:
        k = omega / angle
        kx = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
        transform[:3, :3] = np.eye(3) + math.sin(angle) * kx + (1.0 - math.cos(angle)) * (kx @ kx)
    transform[:3, 3] = twist[3:]
    return transform


def rotation_angle_deg(rotation: np.ndarray) -> float:
    """Angle (degrees) of the rotation matrix [3 x 3], in [0, 180]; accurate for tiny angles too."""
    # arccos of the trace loses precision below ~1e-4 rad; the antisymmetric part keeps it.
    cos = (np.trace(rotation) - 1.0) / 2.0
    sin = (
        np.linalg.norm(
            [
                rotation[2, 1] - rotation[1, 2],
                rotation[0, 2] - rotation[2, 0],
                rotation[1, 0] - rotation[0, 1],
            ]
        )
        / 2.0
    )
    return math.degrees(math.atan2(sin, cos))


def pose_error(estimate: np.ndarray, reference: np.ndarray) -> tuple[float, float]:
    """(translation error in metres, rotation error in degrees) between two [4 x 4] rigid transforms."""
    delta = rigid_inverse(reference) @ estimate
    return float(np.linalg.norm(estimate[:3, 3] - reference[:3, 3])), rotation_angle_deg(delta[:3, :3])
