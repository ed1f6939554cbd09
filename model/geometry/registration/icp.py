"""Point-to-plane ICP of query points against a candidate's points with normals (robust Gauss-Newton).

Each iteration pairs every (subsampled) query point with its nearest target point within a gate
distance (scipy cKDTree, built once per target), weights the point-to-plane residuals
r = n . (T p - q) with a robust kernel, and takes one Gauss-Newton step on the small motion
(rotation vector, translation). The gate starts wide (the RANSAC pose of SCC centres is off by
centimetres to a decimetre) and shrinks geometrically to the final distance, which is also the
distance of the fitness measure.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
from scipy.spatial import cKDTree

from model.geometry.normals import estimate_normals
from model.geometry.registration.errors import DegenerateRegistrationError, InvalidRegistrationInputError
from model.geometry.registration.inputs import as_points, as_rigid
from model.geometry.registration.rigid import se3_exp


@dataclass(frozen=True)
class ICPConfig:
    """ICP settings (distances in metres).

    max_correspondence_distance: final gate: a query point farther than this from every target point is
        unpaired. Also the fitness distance. 0.05 m is about 1.5 voxels of the ~3.5 cm preprocessing grid:
        on overlapping surfaces every point has a neighbour that close, off them hardly any.
    initial_correspondence_distance: gate of the first iteration; each iteration divides it by
        ``gate_shrink`` until it reaches the final gate (where convergence is tested).
    gate_shrink: > 1.
    max_iterations: Gauss-Newton steps at most.
    max_points: query points used (a seeded random subset when there are more): the ICP cost is
        proportional, the pose hardly changes beyond a few hundred well-spread points.
    kernel: robust weight of the point-to-plane residual: "tukey" (biweight: zero weight beyond the
        scale; rejects outliers outright), "huber" (linear beyond it; more forgiving far from the
        solution) or "none" (least squares).
    kernel_scale: kernel scale at the final gate; while the gate is wider, the scale grows with it.
    translation_tolerance, rotation_tolerance: converged when a step at the final gate moves less than
        these (metres, radians): 1 mm and 0.06 degrees. Real frames register to ~1 cm / 0.5 degrees
        (sensor noise, sampling), and on them tighter tolerances only add iterations (TUM fr1/xyz and
        ICL-NUIM pairs from 5 cm / 3 degree starts: 5.9 iterations on average at 1e-3, 10.8 at 1e-4, the
        same errors); on noise-free synthetic pairs the steps shrink fast enough that the error left is
        far below the last step.
    min_correspondences: fewer pairs than this in an iteration is a failure (too little overlap).
    max_normal_angle_deg: with query normals, pairs whose normals differ by more are dropped (both face
        their own camera, so a surface seen by both cameras has agreeing normals).
    seed: seeds the query subset.
    """

    max_correspondence_distance: float = 0.05
    initial_correspondence_distance: float = 0.2
    gate_shrink: float = 2.0
    max_iterations: int = 20
    max_points: int = 800
    kernel: Literal["tukey", "huber", "none"] = "tukey"
    kernel_scale: float = 0.03
    translation_tolerance: float = 1e-3
    rotation_tolerance: float = 1e-3
    min_correspondences: int = 30
    max_normal_angle_deg: float = 60.0
    seed: int = 0

    def __post_init__(self) -> None:
        if not 0 < self.max_correspondence_distance <= self.initial_correspondence_distance:
            raise ValueError("need 0 < max_correspondence_distance <= initial_correspondence_distance")
        if not self.gate_shrink > 1.0 or self.max_iterations < 1 or self.max_points < 6:
            raise ValueError("need gate_shrink > 1, max_iterations >= 1, max_points >= 6")
        if self.kernel not in ("tukey", "huber", "none") or not self.kernel_scale > 0:
            raise ValueError(
                f"kernel must be tukey, huber or none with kernel_scale > 0, got {self.kernel!r}"
            )
        if self.min_correspondences < 6:
            raise ValueError("min_correspondences must be >= 6 (six unknowns)")


class ICPTarget:
    """A candidate's points [M x 3] and unit normals [M x 3] with their k-d tree, built once and reusable.

    normals None: PCA normals (20 neighbours) facing the candidate camera at the origin are estimated.
    """

    def __init__(self, points: np.ndarray, normals: np.ndarray | None = None) -> None:
        self.points = as_points(points, "candidate points")
        if self.points.shape[0] < 3:
            raise DegenerateRegistrationError(
                f"the candidate holds {self.points.shape[0]} points; ICP needs 3+"
            )
        if normals is None:
            normals = estimate_normals(self.points, k=20)
        self.normals = as_points(normals, "candidate normals")
        if self.normals.shape != self.points.shape:
            raise InvalidRegistrationInputError(
                f"candidate normals {self.normals.shape} do not match points {self.points.shape}"
            )
        length = np.linalg.norm(self.normals, axis=1)
        if (np.abs(length - 1.0) > 1e-2).any():
            raise InvalidRegistrationInputError("candidate normals must be unit vectors")
        # An unbalanced, non-compact tree builds in half the time and answers 1-NN queries as fast.
        self.tree = cKDTree(self.points, balanced_tree=False, compact_nodes=False)

    def __len__(self) -> int:
        return int(self.points.shape[0])


@dataclass(frozen=True, eq=False)
class ICPResult:
    """transform [4 x 4] float64 (query -> candidate); fitness: share of the used query points with a
    target point within max_correspondence_distance after alignment; rmse: RMS point-to-plane residual
    of those pairs (metres); point_rmse: their RMS point-to-point distance; correspondences: their count;
    iterations; converged (the last step was below the tolerances)."""

    transform: np.ndarray
    fitness: float
    rmse: float
    point_rmse: float
    correspondences: int
    iterations: int
    converged: bool


def robust_weights(residuals: np.ndarray, kernel: str, scale: float) -> np.ndarray:
    """IRLS weights [N] of residuals [N] for the kernel ("tukey", "huber", "none") with the given scale."""
    if kernel == "none":
        return np.ones_like(residuals)
    a = np.abs(residuals) / scale
    if kernel == "huber":
        return 1.0 / np.maximum(a, 1.0)
    return np.square(np.clip(1.0 - a * a, 0.0, None))


def subsample(count: int, max_points: int, seed: int) -> np.ndarray:
    """Indices [min(count, max_points)] int64 of a seeded random subset of count rows, in order."""
    if count <= max_points:
        return np.arange(count)
    rng = np.random.default_rng(seed)
    return np.sort(rng.choice(count, max_points, replace=False))


def _jacobian(points: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """[n x 6] derivatives of n . (p + omega x p + v) in (omega, v): rows (p x n, n).

    Written out by component: np.cross costs several times more on these small arrays.
    """
    jac = np.empty((points.shape[0], 6))
    px, py, pz = points[:, 0], points[:, 1], points[:, 2]
    nx, ny, nz = normals[:, 0], normals[:, 1], normals[:, 2]
    jac[:, 0] = py * nz - pz * ny
    jac[:, 1] = pz * nx - px * nz
    jac[:, 2] = px * ny - py * nx
    jac[:, 3:] = normals
    return jac


def icp(
    query_points: np.ndarray,
    target: ICPTarget,
    initial: np.ndarray | None = None,
    cfg: ICPConfig | None = None,
    query_normals: np.ndarray | None = None,
) -> ICPResult:
    """Refine T (query camera -> candidate camera) so that T query_points [N x 3] lies on the target surface.

    initial [4 x 4] rigid (None: identity). query_normals [N x 3] (optional, unit, facing the query
    camera): pairs whose normals differ by more than cfg.max_normal_angle_deg are not used, which keeps
    points near an edge from pulling toward the other face. Raises InvalidRegistrationInputError for malformed input and
    DegenerateRegistrationError when an iteration finds fewer than cfg.min_correspondences pairs.
    """
    cfg = ICPConfig() if cfg is None else cfg
    src = as_points(query_points, "query points")
    src_normals = None if query_normals is None else as_points(query_normals, "query normals")
    if src_normals is not None and src_normals.shape != src.shape:
        raise InvalidRegistrationInputError(
            f"query normals {src_normals.shape} do not match query points {src.shape}"
        )
    keep = subsample(src.shape[0], cfg.max_points, cfg.seed)
    src = src[keep]
    src_normals = None if src_normals is None else src_normals[keep]
    cos_normal = np.cos(np.radians(cfg.max_normal_angle_deg))
    transform = np.eye(4) if initial is None else as_rigid(initial, "initial transform").copy()
    final = cfg.max_correspondence_distance
    gate = max(cfg.initial_correspondence_distance, final)
    converged = False
    iterations = 0
    for iterations in range(1, cfg.max_iterations + 1):  # noqa: B007 (the count is reported)
        moved = src @ transform[:3, :3].T + transform[:3, 3]
        dist, nearest, paired = _pairs(target, moved, src_normals, transform, gate, cos_normal)
        count = int(paired.sum())
        if count < cfg.min_correspondences:
            raise DegenerateRegistrationError(
                f"ICP paired only {count} of {src.shape[0]} query points within {gate:.3f} m "
                f"(need {cfg.min_correspondences}): too little overlap or a bad initial pose"
            )
        p = moved[paired]
        normals = target.normals[nearest]
        residuals = np.einsum("ni,ni->n", normals, p - target.points[nearest])
        weights = robust_weights(residuals, cfg.kernel, cfg.kernel_scale * gate / final)
        jac = _jacobian(p, normals)
        wj = jac * weights[:, None]
        hessian = wj.T @ jac
        gradient = wj.T @ residuals
        # A whisker of damping keeps the step finite when the surface leaves a motion unconstrained
        # (a single plane, a corridor); the unconstrained part then simply does not move.
        damping = 1e-9 * max(float(np.trace(hessian)), 1e-12)
        step = -np.linalg.solve(hessian + damping * np.eye(6), gradient)
        transform = se3_exp(step) @ transform
        at_final = gate <= final * (1.0 + 1e-9)
        if (
            at_final
            and np.linalg.norm(step[3:]) < cfg.translation_tolerance
            and np.linalg.norm(step[:3]) < cfg.rotation_tolerance
        ):
            # The step was below the tolerances, so this iteration's pairs at the final gate are the
            # converged pose's pairs: score them instead of searching once more.
            return _result(transform, src.shape[0], dist[paired], residuals, iterations, True)
        gate = max(final, gate / cfg.gate_shrink)
    moved = src @ transform[:3, :3].T + transform[:3, 3]
    dist, nearest, paired = _pairs(target, moved, src_normals, transform, final, cos_normal)
    residuals = np.einsum("ni,ni->n", target.normals[nearest], moved[paired] - target.points[nearest])
    return _result(transform, src.shape[0], dist[paired], residuals, iterations, converged)


def _pairs(
    target: ICPTarget,
    moved: np.ndarray,
    src_normals: np.ndarray | None,
    transform: np.ndarray,
    gate: float,
    cos_normal: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Nearest target points of the moved query points [N x 3] within gate (and with compatible normals
    when src_normals [N x 3] is given): (dist [N], target rows [P] of the paired ones, paired [N] bool)."""
    dist, idx = target.tree.query(moved, k=1, distance_upper_bound=gate)
    paired = np.isfinite(dist)
    if src_normals is not None:
        # Unpaired rows carry idx == len(target); clip them to a valid row, they are masked anyway.
        facing = target.normals[np.minimum(idx, len(target) - 1)]
        paired &= np.einsum("ni,ni->n", src_normals @ transform[:3, :3].T, facing) >= cos_normal
    return dist, idx[paired], paired


def _result(
    transform: np.ndarray,
    used: int,
    distances: np.ndarray,
    plane_residuals: np.ndarray,
    iterations: int,
    converged: bool,
) -> ICPResult:
    """ICPResult from the pairs at the final gate: their point distances [P] and plane residuals [P]."""
    count = int(distances.shape[0])
    if count:
        rmse = float(np.sqrt(np.mean(plane_residuals * plane_residuals)))
        point_rmse = float(np.sqrt(np.mean(distances * distances)))
    else:
        rmse = point_rmse = float("inf")
    return ICPResult(
        transform=transform,
        fitness=count / used,
        rmse=rmse,
        point_rmse=point_rmse,
        correspondences=count,
        iterations=iterations,
        converged=converged,
    )
