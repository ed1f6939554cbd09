"""Pose confidence in [0, 1]: a logistic model of how likely an estimated pose is right.

    confidence = sigmoid(bias + w_inliers * log(inliers) + w_inlier_ratio * inliers / correspondences
                         + w_fitness * fitness + w_rmse * min(rmse / rmse_scale, 1))

inliers: RANSAC inliers among the centre correspondences (evidence that the features agree on a motion;
log, because the tenth inlier adds less than the fourth). inlier_ratio: their share (a clean match set
versus a lucky few among many). fitness: ICP's share of query points with a candidate point within the
final gate (the geometric overlap the pose explains). rmse: ICP's point-to-plane RMS residual, relative
to rmse_scale (how tightly the surfaces lock).

The defaults are a hand-set prior, not fitted: about 0.5 at 12 inliers of 48, fitness 0.5 and rmse 1.5 cm,
about 0.98 at 30 of 60 with fitness 0.8 and rmse 1 cm, about 0.01 at 6 of 60 with fitness 0.2. Fit them on
labelled estimates (pose within tolerance or not) with ``fit_confidence`` and store the returned frozen
config; the service then loads it, so a recalibration changes no code.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

#: Order of the columns of ``confidence_features``, and of the weights.
FEATURE_NAMES = ("log_inliers", "inlier_ratio", "fitness", "rmse")


@dataclass(frozen=True)
class ConfidenceConfig:
    """Coefficients of the logistic confidence model (see the module docstring); rmse_scale in metres."""

    bias: float = -6.0
    w_inliers: float = 1.5
    w_inlier_ratio: float = 2.0
    w_fitness: float = 6.0
    w_rmse: float = -4.0
    rmse_scale: float = 0.05

    def __post_init__(self) -> None:
        values = (self.bias, self.w_inliers, self.w_inlier_ratio, self.w_fitness, self.w_rmse)
        if not all(math.isfinite(v) for v in values) or not self.rmse_scale > 0:
            raise ValueError("confidence coefficients must be finite and rmse_scale > 0")

    @property
    def weights(self) -> np.ndarray:
        """[4] float64 in FEATURE_NAMES order."""
        return np.array([self.w_inliers, self.w_inlier_ratio, self.w_fitness, self.w_rmse])


def confidence_features(
    inliers: np.ndarray | float,
    correspondences: np.ndarray | float,
    fitness: np.ndarray | float,
    rmse: np.ndarray | float,
    rmse_scale: float,
) -> np.ndarray:
    """[N x 4] float64 model inputs (FEATURE_NAMES) from N estimates' inlier counts, correspondence counts,
    ICP fitness and ICP rmse (metres; inf or NaN count as the worst, 1). Scalars give N = 1."""
    inl = np.atleast_1d(np.asarray(inliers, dtype=np.float64))
    corr = np.atleast_1d(np.asarray(correspondences, dtype=np.float64))
    fit = np.atleast_1d(np.asarray(fitness, dtype=np.float64))
    err = np.atleast_1d(np.asarray(rmse, dtype=np.float64)) / rmse_scale
    err = np.where(np.isfinite(err), np.clip(err, 0.0, 1.0), 1.0)
    ratio = np.where(corr > 0, inl / np.maximum(corr, 1.0), 0.0)
    return np.stack([np.log(np.maximum(inl, 1.0)), ratio, np.clip(fit, 0.0, 1.0), err], axis=1)


def confidence_from_features(features: np.ndarray, cfg: ConfidenceConfig) -> np.ndarray:
    """[N] confidences in [0, 1] from features [N x 4] (confidence_features)."""
    z = cfg.bias + features @ cfg.weights
    return 0.5 * (1.0 + np.tanh(0.5 * z))  # the logistic function, without overflow warnings


def pose_confidence(
    inliers: int, correspondences: int, fitness: float, rmse: float, cfg: ConfidenceConfig | None = None
) -> float:
    """Confidence in [0, 1] of one estimate (see the module docstring)."""
    cfg = ConfidenceConfig() if cfg is None else cfg
    feats = confidence_features(inliers, correspondences, fitness, rmse, cfg.rmse_scale)
    return float(confidence_from_features(feats, cfg)[0])


def fit_confidence(
    features: np.ndarray,
    correct: np.ndarray,
    *,
    l2: float = 1e-3,
    iterations: int = 50,
    base: ConfidenceConfig | None = None,
) -> ConfidenceConfig:
    """Calibrate the model: L2-regularised logistic regression (Newton / IRLS) of correct [N] bool on
    features [N x 4] (confidence_features with base.rmse_scale). Returns base with the fitted bias and
    weights. The bias is not regularised. Needs both outcomes among the labels."""
    base = ConfidenceConfig() if base is None else base
    x = np.asarray(features, dtype=np.float64)
    y = np.asarray(correct, dtype=bool).astype(np.float64)
    if x.ndim != 2 or x.shape[1] != len(FEATURE_NAMES) or y.shape != (x.shape[0],):
        raise ValueError(
            f"need features [N x {len(FEATURE_NAMES)}] and correct [N], got {x.shape}, {y.shape}"
        )
    if not np.isfinite(x).all():
        raise ValueError("features hold NaN or inf")
    if y.min() == y.max():
        raise ValueError("fit_confidence needs both correct and wrong estimates")
    design = np.concatenate([np.ones((x.shape[0], 1)), x], axis=1)
    penalty = np.full(design.shape[1], l2 * x.shape[0])
    penalty[0] = 0.0
    theta = np.zeros(design.shape[1])
    for _ in range(iterations):
        p = 0.5 * (1.0 + np.tanh(0.5 * (design @ theta)))
        gradient = design.T @ (p - y) + penalty * theta
        hessian = (
            (design * (p * (1.0 - p))[:, None]).T @ design + np.diag(penalty) + 1e-9 * np.eye(len(theta))
        )
        step = np.linalg.solve(hessian, gradient)
        theta -= step
        if np.abs(step).max() < 1e-8:
            break
    return replace(
        base,
        bias=float(theta[0]),
        w_inliers=float(theta[1]),
        w_inlier_ratio=float(theta[2]),
        w_fitness=float(theta[3]),
        w_rmse=float(theta[4]),
    )
