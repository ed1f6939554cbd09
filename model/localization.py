"""The localization operating point of a trained model: keypoints, verification, decision, confidence.

It belongs to the model folder (``localization.json`` beside the ONNX graphs), not to the service: the
thresholds that make a LOCALIZED answer trustworthy were calibrated on the candidates that model
retrieves, and another model folder carries its own (or none: then `LocalizationConfig()`'s
conservative defaults apply and the service warns).

    cfg = read_localization(model_dir)        # LocalizationConfig (defaults when the file is absent)
    cfg.keypoints, cfg.verification            # extraction at ingest and query, verification settings
    cfg.keypoint_decision.accepts(inliers, ratio, fitness) -> (bool, reasons)
    cfg.confidence.probability(inliers, ratio, fitness)    # calibrated P(pose within 10 cm / 10 deg)

`fit_confidence_model` and `choose_operating_point` are what `placerec eval --pose --calibrate` uses to
write the file from real held-out sequences (numpy only).
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from model.geometry.registration.icp import ICPConfig
from model.geometry.registration.keypoint_pose import VerificationConfig
from model.geometry.registration.keypoints import KeypointConfig, KeypointMatchConfig
from model.geometry.registration.ransac import RansacConfig

LOCALIZATION_FILE = "localization.json"
MIN_INLIERS_FLOOR = 12
MIN_FITNESS_FLOOR = 0.2
# An operating point no evidence reaches (calibration found no safe one).
NOTHING_INLIERS = 1_000_000


class LocalizationFormatError(ValueError):
    """A localization.json that cannot be read as a LocalizationConfig."""


@dataclass(frozen=True)
class KeypointDecision:
    """LOCALIZED with a keypoint-verified pose when every set criterion holds (None: criterion off)."""

    min_inliers: int = 30
    min_inlier_ratio: float | None = None
    min_fitness: float | None = 0.5

    def __post_init__(self) -> None:
        if (
            isinstance(self.min_inliers, bool)
            or not isinstance(self.min_inliers, int)
            or self.min_inliers < 3
        ):
            raise ValueError(f"keypoint_decision.min_inliers must be an int >= 3, got {self.min_inliers!r}")
        for name in ("min_inlier_ratio", "min_fitness"):
            value = getattr(self, name)
            if value is not None and (
                isinstance(value, bool) or not isinstance(value, (int, float)) or not 0 <= value <= 1
            ):
                raise ValueError(
                    f"keypoint_decision.{name} must be None or a number in [0, 1], got {value!r}"
                )

    def accepts(self, inliers: int, inlier_ratio: float, fitness: float) -> tuple[bool, tuple[str, ...]]:
        """(accepted, the failed criteria as text)."""
        reasons = []
        if inliers < self.min_inliers:
            reasons.append(f"keypoint inliers {inliers} < {self.min_inliers}")
        if self.min_inlier_ratio is not None and not inlier_ratio >= self.min_inlier_ratio:
            reasons.append(f"inlier ratio {inlier_ratio:.2f} < {self.min_inlier_ratio:.2f}")
        if self.min_fitness is not None and not fitness >= self.min_fitness:
            shown = "n/a" if math.isnan(fitness) else f"{fitness:.2f}"
            reasons.append(f"ICP fitness {shown} < {self.min_fitness:.2f}")
        return not reasons, tuple(reasons)


@dataclass(frozen=True)
class CentreDecision:
    """The geometry-only (SCC centre) pose's criteria, for maps without keypoints and queries without
    colour (the operating point calibrated for the cpu model before keypoints existed)."""

    min_inliers: float | None = 6.5
    min_fitness: float | None = 0.54375
    max_rmse: float | None = None


@dataclass(frozen=True)
class ConfidenceModel:
    """Logistic model of P(pose within 10 cm / 10 degrees) from the verification evidence.

    features: [1, log(1 + inliers), inlier_ratio, fitness (0 when NaN)]; coefficients: one per feature.
    The default (no calibration) is a cautious ramp: 0.5 at 40 inliers with fitness 0.5.
    """

    coefficients: tuple[float, float, float, float] = (-9.0, 2.0, 0.0, 3.0)

    def __post_init__(self) -> None:
        c = self.coefficients
        if len(c) != 4 or not all(isinstance(v, (int, float)) and math.isfinite(v) for v in c):
            raise ValueError(f"confidence.coefficients must be 4 finite numbers, got {c!r}")

    @staticmethod
    def features(inliers: np.ndarray, ratio: np.ndarray, fitness: np.ndarray) -> np.ndarray:
        inl = np.asarray(inliers, dtype=np.float64)
        fit = np.nan_to_num(np.asarray(fitness, dtype=np.float64), nan=0.0)
        return np.stack([np.ones_like(inl), np.log1p(inl), np.asarray(ratio, np.float64), fit], axis=-1)

    def probability(self, inliers: float, inlier_ratio: float, fitness: float) -> float:
        x = self.features(np.array([inliers]), np.array([inlier_ratio]), np.array([fitness]))[0]
        z = float(x @ np.asarray(self.coefficients))
        return float(1.0 / (1.0 + math.exp(-max(min(z, 50.0), -50.0))))


@dataclass(frozen=True)
class LocalizationConfig:
    """Everything of the localization step that travels with the model folder (module docstring).

    calibration: provenance of the operating point (data, protocol, command, date, figures); empty
    when uncalibrated.
    """

    keypoints: KeypointConfig = field(default_factory=KeypointConfig)
    verification: VerificationConfig = field(default_factory=VerificationConfig)
    keypoint_decision: KeypointDecision = field(default_factory=KeypointDecision)
    centre_decision: CentreDecision = field(default_factory=CentreDecision)
    confidence: ConfidenceModel = field(default_factory=ConfidenceModel)
    calibration: dict[str, Any] = field(default_factory=dict)

    @property
    def calibrated(self) -> bool:
        return bool(self.calibration)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> LocalizationConfig:
        """Inverse of to_dict; raises LocalizationFormatError naming what is wrong."""
        try:
            ver = dict(data.get("verification", {}))
            if "match" in ver:
                ver["match"] = KeypointMatchConfig(**ver["match"])
            if "ransac" in ver:
                ver["ransac"] = RansacConfig(**ver["ransac"])
            if "icp" in ver:
                ver["icp"] = ICPConfig(**ver["icp"])
            conf = data.get("confidence", {})
            return cls(
                keypoints=KeypointConfig(**data.get("keypoints", {})),
                verification=VerificationConfig(**ver),
                keypoint_decision=KeypointDecision(**data.get("keypoint_decision", {})),
                centre_decision=CentreDecision(**data.get("centre_decision", {})),
                confidence=ConfidenceModel(tuple(conf.get("coefficients", ConfidenceModel.coefficients))),  # type: ignore[arg-type]
                calibration=dict(data.get("calibration", {})),
            )
        except (TypeError, ValueError, AttributeError) as exc:
            raise LocalizationFormatError(f"{LOCALIZATION_FILE}: {exc}") from exc


def read_localization(model_dir: Path | str) -> LocalizationConfig:
    """The model folder's localization config; the uncalibrated defaults when it has no file."""
    path = Path(model_dir) / LOCALIZATION_FILE
    if not path.is_file():
        return LocalizationConfig()
    try:
        data = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise LocalizationFormatError(f"{path}: {exc}") from exc
    if not isinstance(data, dict):
        raise LocalizationFormatError(f"{path}: must hold a JSON object")
    return LocalizationConfig.from_dict(data)


def write_localization(model_dir: Path | str, cfg: LocalizationConfig) -> Path:
    """Write cfg as the folder's localization.json (sorted keys, so diffs stay readable)."""
    path = Path(model_dir) / LOCALIZATION_FILE
    path.write_text(json.dumps(cfg.to_dict(), indent=2, sort_keys=True) + "\n")
    return path


def fit_confidence_model(
    inliers: np.ndarray, ratio: np.ndarray, fitness: np.ndarray, correct: np.ndarray, l2: float = 1e-2
) -> ConfidenceModel:
    """Logistic regression (Newton / IRLS with a small ridge) of `correct` on the evidence features."""
    x = ConfidenceModel.features(inliers, ratio, fitness)
    y = np.asarray(correct, dtype=np.float64)
    w = np.zeros(x.shape[1])
    ridge = l2 * np.eye(x.shape[1])
    ridge[0, 0] = 0.0
    for _ in range(50):
        p = 1.0 / (1.0 + np.exp(-np.clip(x @ w, -50, 50)))
        grad = x.T @ (p - y) + ridge @ w
        hess = (x * (p * (1 - p))[:, None]).T @ x + ridge + 1e-9 * np.eye(x.shape[1])
        step = np.linalg.solve(hess, grad)
        w -= step
        if np.abs(step).max() < 1e-8:
            break
    return ConfidenceModel(tuple(float(v) for v in w))  # type: ignore[arg-type]


def choose_operating_point(
    inliers: np.ndarray,
    fitness: np.ndarray,
    correct: np.ndarray,
    wrong: np.ndarray,
    out_of_map: np.ndarray,
    max_wrong_rate: float = 0.01,
    inlier_grid: tuple[int, ...] = tuple(range(MIN_INLIERS_FLOOR, 81, 2)),
    fitness_grid: tuple[float, ...] = tuple(np.round(np.arange(MIN_FITNESS_FLOOR, 0.91, 0.05), 2)),
) -> tuple[KeypointDecision, dict[str, float]]:
    """The (min_inliers, min_fitness) that LOCALIZE the most correct in-map queries while at most
    `max_wrong_rate` of in-map queries get a wrong pose and no out-of-map query is accepted.

    The grids start at floors the calibration never goes below (MIN_INLIERS_FLOOR, MIN_FITNESS_FLOOR):
    a few dozen calibration queries cannot show a 1 % rate, and in repetitive rooms a dozen mutually
    consistent 3D matches do occur by chance (measured on an unseen kitchen: ORB + RANSAC accepting
    >= 12 inliers without a geometric check put 8 % of queries at a wrong pose), so an accepted pose
    needs both the keypoint consensus and the ICP agreement of the whole clouds.

    inliers, fitness [N]: evidence of every calibration query (NaN fitness: no pose); correct, wrong
    [N] bool: in-map queries whose pose is right (within 10 cm / 10 deg) / wrong (> 25 cm or > 10 deg);
    out_of_map [N] bool. Ties keep the least strict point.
    """
    inl = np.asarray(inliers, dtype=np.float64)
    fit = np.nan_to_num(np.asarray(fitness, dtype=np.float64), nan=-1.0)
    in_map = ~np.asarray(out_of_map, dtype=bool)
    n_in = max(int(in_map.sum()), 1)
    best: tuple[float, float, float] | None = None
    stats: dict[str, float] = {}
    for mi in inlier_grid:
        for mf in fitness_grid:
            acc = (inl >= mi) & (fit >= mf)
            n_wrong = int((acc & wrong).sum())
            n_out = int((acc & ~in_map).sum())
            if n_out > 0 or n_wrong > max_wrong_rate * n_in:
                continue
            key = (float((acc & correct).sum()), float(mi), float(mf))
            if best is None or key[0] > best[0]:
                best = key
                stats = {
                    "localized_correct": key[0] / n_in,
                    "localized_wrong": n_wrong / n_in,
                    "out_of_map_localized": 0.0,
                    "in_map_queries": float(n_in),
                    "out_of_map_queries": float((~in_map).sum()),
                }
    if best is None:
        # No point of the grid keeps the out-of-map and wrong answers out: LOCALIZE nothing.
        return KeypointDecision(min_inliers=NOTHING_INLIERS, min_fitness=1.0), {"feasible": 0.0}
    return KeypointDecision(min_inliers=int(best[1]), min_fitness=best[2]), stats
