"""Open-set rejection: LOCALIZED or NOT_LOCALIZED from retrieval scores and pose evidence, and its calibration.

A query from a place that is not in the map still gets a top candidate and often a pose; what gives it
away is weak evidence: low rerank / global scores, few RANSAC inliers, a refined pose that explains little
of the query (low fitness) or fits loosely (high rmse), and top candidates that do not agree on where the
camera is (``agreeing``: how many other candidates' poses agree with the best one, consensus.py).

``decide`` accepts a query when every enabled criterion of a RejectionConfig holds (a box of
thresholds: easy to read, to audit, and to reason about when one signal is unavailable).
``calibrate_rejection`` picks the box from labelled data: the thresholds that maximise recall (the share
of in-map queries localized, correctly when correctness is given) while precision (the share of
LOCALIZED answers that are right) stays at or above a target.

Search. The best box is always made of feature values seen in the data, but all combinations are too
many, so the search peels and then polishes: starting from "accept everything", it repeatedly tightens
the one threshold that removes the most wrong answers per right answer lost, until the precision target
holds; then it loosens each threshold in turn as far as the target allows, until nothing changes.
Finally each threshold moves to the midpoint between the last accepted and the next rejected value,
so the operating point does not sit on a calibration sample.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field, fields, replace

import numpy as np

#: The criteria, in order: (feature, config field, +1 when higher is better / -1 when lower is).
CRITERIA: tuple[tuple[str, str, int], ...] = (
    ("rerank_score", "min_rerank_score", 1),
    ("global_score", "min_global_score", 1),
    ("inliers", "min_inliers", 1),
    ("fitness", "min_fitness", 1),
    ("rmse", "max_rmse", -1),
    ("agreeing", "min_agreeing", 1),
    ("confidence", "min_confidence", 1),
)
POSE_FEATURES = ("inliers", "fitness", "rmse", "agreeing", "confidence")


class LocalizationStatus(str, enum.Enum):
    """The answer to a localize request (not an error either way)."""

    LOCALIZED = "LOCALIZED"
    NOT_LOCALIZED = "NOT_LOCALIZED"


@dataclass(frozen=True)
class RejectionConfig:
    """Thresholds of the decision; None disables a criterion. A query is LOCALIZED when all enabled hold:
    rerank_score >= min_rerank_score, global_score >= min_global_score, inliers >= min_inliers,
    fitness >= min_fitness, rmse <= max_rmse (metres), agreeing >= min_agreeing,
    confidence >= min_confidence. A feature that is missing (NaN) fails its criterion when enabled.

    The defaults are geometric only and uncalibrated: 8 RANSAC inliers, 30 % of the query explained
    within the ICP gate, 3 cm point-to-plane rmse. Score thresholds depend on the model (its score
    scale), so they are left to ``calibrate_rejection`` on that model's outputs.
    """

    min_rerank_score: float | None = None
    min_global_score: float | None = None
    min_inliers: float | None = 8.0
    min_fitness: float | None = 0.3
    max_rmse: float | None = 0.03
    min_agreeing: float | None = None
    min_confidence: float | None = None

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if value is not None and math.isnan(value):
                raise ValueError(f"{f.name} must be a number or None, not NaN")

    def scores_only(self) -> RejectionConfig:
        """The same config with the pose criteria disabled (for requests that skip pose estimation)."""
        names = {cfg_name for feat, cfg_name, _ in CRITERIA if feat in POSE_FEATURES}
        return replace(self, **{name: None for name in names})


@dataclass(frozen=True)
class RejectionFeatures:
    """The evidence about one query's best candidate (scalars) or N queries' (arrays [N]); NaN = missing."""

    rerank_score: float | np.ndarray = math.nan
    global_score: float | np.ndarray = math.nan
    inliers: float | np.ndarray = math.nan
    fitness: float | np.ndarray = math.nan
    rmse: float | np.ndarray = math.nan
    agreeing: float | np.ndarray = math.nan
    confidence: float | np.ndarray = math.nan

    def column(self, name: str, n: int) -> np.ndarray:
        """Feature ``name`` as a float64 [n] array (a scalar is broadcast; None is NaN)."""
        value = getattr(self, name)
        arr = np.asarray(math.nan if value is None else value, dtype=np.float64)
        if arr.ndim == 0:
            return np.full(n, float(arr))
        if arr.shape != (n,):
            raise ValueError(f"feature {name} has shape {arr.shape}, expected ({n},)")
        return arr

    def size(self) -> int:
        """N: the common length of the array features (1 when all are scalars)."""
        sizes = {
            np.asarray(getattr(self, f.name)).size for f in fields(self) if np.ndim(getattr(self, f.name))
        }
        if len(sizes) > 1:
            raise ValueError(f"features have different lengths: {sorted(sizes)}")
        return sizes.pop() if sizes else 1


@dataclass(frozen=True)
class Decision:
    """status, and for NOT_LOCALIZED the criteria that failed (e.g. "inliers 4 < 8")."""

    status: LocalizationStatus
    reasons: tuple[str, ...] = ()

    @property
    def localized(self) -> bool:
        return self.status is LocalizationStatus.LOCALIZED


def accept_mask(features: RejectionFeatures, cfg: RejectionConfig) -> np.ndarray:
    """[N] bool: which of N queries the config accepts (LOCALIZED)."""
    n = features.size()
    accepted = np.ones(n, dtype=bool)
    for name, cfg_name, sign in CRITERIA:
        threshold = getattr(cfg, cfg_name)
        if threshold is None:
            continue
        values = features.column(name, n)
        with np.errstate(invalid="ignore"):
            accepted &= values >= threshold if sign > 0 else values <= threshold
    return accepted


def decide(features: RejectionFeatures, cfg: RejectionConfig | None = None) -> Decision:
    """LOCALIZED when every enabled criterion of cfg holds for one query's (scalar) features."""
    cfg = RejectionConfig() if cfg is None else cfg
    reasons = []
    for name, cfg_name, sign in CRITERIA:
        threshold = getattr(cfg, cfg_name)
        if threshold is None:
            continue
        value = float(features.column(name, 1)[0])
        if math.isnan(value):
            reasons.append(f"{name} unavailable")
        elif (value < threshold) if sign > 0 else (value > threshold):
            reasons.append(f"{name} {value:.4g} {'<' if sign > 0 else '>'} {threshold:.4g}")
    if reasons:
        return Decision(LocalizationStatus.NOT_LOCALIZED, tuple(reasons))
    return Decision(LocalizationStatus.LOCALIZED)


@dataclass(frozen=True)
class Calibration:
    """The chosen operating point and how it does on the calibration data.

    config: the thresholds (criteria not calibrated keep None). precision: right LOCALIZED answers /
    all LOCALIZED answers (1 when nothing is accepted). recall: right LOCALIZED answers / in-map queries.
    in_map_localized: share of in-map queries accepted (right or wrong); out_of_map_rejected: share of
    out-of-map queries rejected. feasible: the precision target is met with recall > 0.
    """

    config: RejectionConfig
    precision: float
    recall: float
    in_map_localized: float
    out_of_map_rejected: float
    target_precision: float
    feasible: bool
    counts: dict[str, int] = field(default_factory=dict)


def _stack(features: RejectionFeatures, names: tuple[str, ...]) -> np.ndarray:
    """[F x N] values oriented so that higher is better, NaN -> -inf (fails every enabled threshold)."""
    n = features.size()
    signs = {name: sign for name, _, sign in CRITERIA}
    rows = [signs[name] * features.column(name, n) for name in names]
    values = np.stack(rows) if rows else np.zeros((0, n))
    return np.where(np.isnan(values), -np.inf, values)


def _precision_recall(accepted: np.ndarray, positive: np.ndarray, total_positive: int) -> tuple[float, float]:
    """(precision, recall) of an accept mask [N] against positive [N]."""
    n_acc = int(accepted.sum())
    tp = int((accepted & positive).sum())
    precision = tp / n_acc if n_acc else 1.0
    return precision, (tp / total_positive if total_positive else 0.0)


def _peel(values: np.ndarray, positive: np.ndarray, target: float) -> np.ndarray:
    """Greedy tightening from "accept all" until precision >= target; thresholds [F] (higher is better)."""
    num_f, n = values.shape
    thresholds = np.full(num_f, -np.inf)
    accepted = np.ones(n, dtype=bool)
    total_pos = int(positive.sum())
    while True:
        precision, _ = _precision_recall(accepted, positive, total_pos)
        if precision >= target or not accepted.any():
            return thresholds
        best: tuple[float, int, int] | None = None  # (ratio, negatives removed, -positives removed)
        best_move = (0, 0.0)
        for f in range(num_f):
            v = values[f, accepted]
            pos = positive[accepted]
            order = np.argsort(v, kind="stable")
            v, pos = v[order], pos[order]
            # Threshold at v[j] (for j where v changes) removes the first j samples.
            starts = np.flatnonzero(np.r_[True, v[1:] != v[:-1]])
            cut_pos = np.r_[0, np.cumsum(pos)][starts]
            cut_neg = starts - cut_pos
            levels = v[starts]
            useful = np.flatnonzero(cut_neg > 0)
            if not useful.size:
                continue
            ratio = cut_neg[useful] / (cut_pos[useful] + 1e-9)
            # Most negatives removed per positive lost, then most negatives, then fewest positives.
            j = useful[np.lexsort((cut_pos[useful], -cut_neg[useful], -ratio))[0]]
            key = (float(cut_neg[j] / (cut_pos[j] + 1e-9)), int(cut_neg[j]), -int(cut_pos[j]))
            if best is None or key > best:
                best, best_move = key, (f, float(levels[j]))
        if best is None:
            return thresholds
        f, level = best_move
        thresholds[f] = level
        accepted &= values[f] >= level


def _polish(values: np.ndarray, positive: np.ndarray, thresholds: np.ndarray, target: float) -> np.ndarray:
    """Loosen each threshold as far as the precision target allows, in turn, until nothing changes."""
    thresholds = thresholds.copy()
    total_pos = int(positive.sum())
    for _ in range(4 * max(1, values.shape[0])):
        changed = False
        for f in range(values.shape[0]):
            others = np.ones(values.shape[1], dtype=bool)
            for g in range(values.shape[0]):
                if g != f:
                    others &= values[g] >= thresholds[g]
            lower = np.unique(values[f][others & positive & (values[f] < thresholds[f])])
            for level in np.r_[-np.inf, lower]:  # loosest first
                precision, recall = _precision_recall(others & (values[f] >= level), positive, total_pos)
                if precision >= target:
                    _, current = _precision_recall(others & (values[f] >= thresholds[f]), positive, total_pos)
                    if recall > current:
                        thresholds[f] = level
                        changed = True
                    break
        if not changed:
            break
    return thresholds


def _midpoints(values: np.ndarray, thresholds: np.ndarray) -> np.ndarray:
    """Move each finite threshold halfway down to the next lower value among the samples that pass the
    other criteria (the only ones it decides). Done one feature at a time with the others' updated
    thresholds, which leaves every decision on the data unchanged: a sample rejected by two criteria
    that the first move lets through is then among the samples the second move must keep rejecting."""
    out = thresholds.copy()
    for f in range(values.shape[0]):
        if not np.isfinite(out[f]):
            continue
        others = np.ones(values.shape[1], dtype=bool)
        for g in range(values.shape[0]):
            if g != f:
                others &= values[g] >= out[g]
        v = values[f][others]
        below = v[np.isfinite(v) & (v < out[f])]
        if below.size:
            out[f] = 0.5 * (out[f] + below.max())
    return out


def calibrate_rejection(
    in_map: RejectionFeatures,
    out_of_map: RejectionFeatures,
    *,
    in_map_correct: np.ndarray | None = None,
    target_precision: float = 0.95,
    features: tuple[str, ...] = ("rerank_score", "global_score", "inliers", "fitness", "rmse", "agreeing"),
) -> Calibration:
    """The thresholds on ``features`` that maximise recall at precision >= target_precision.

    in_map: features of queries from mapped places [N_in]; out_of_map: of queries from other places
    [N_out]; in_map_correct [N_in] bool (optional): whether each in-map query's answer (its pose or top
    match) was right; wrong ones count as false positives when accepted. Criteria not in ``features``
    stay disabled (None). See the module docstring for the search.
    """
    names = {name for name, _, _ in CRITERIA}
    unknown = sorted(set(features) - names)
    if unknown or not 0 < target_precision <= 1:
        raise ValueError(f"unknown features {unknown} or target_precision not in (0, 1]")
    n_in, n_out = in_map.size(), out_of_map.size()
    correct = np.ones(n_in, dtype=bool) if in_map_correct is None else np.asarray(in_map_correct, dtype=bool)
    if correct.shape != (n_in,):
        raise ValueError(f"in_map_correct must have shape ({n_in},), got {correct.shape}")
    values = np.concatenate([_stack(in_map, features), _stack(out_of_map, features)], axis=1)
    positive = np.r_[correct, np.zeros(n_out, dtype=bool)]
    thresholds = _polish(values, positive, _peel(values, positive, target_precision), target_precision)
    before = (values >= thresholds[:, None]).all(axis=0)
    moved = _midpoints(values, thresholds)
    # The midpoints keep every decision (see _midpoints); the check guards that argument, not the data.
    if ((values >= moved[:, None]).all(axis=0) == before).all():
        thresholds = moved
    signs = {name: (cfg_name, sign) for name, cfg_name, sign in CRITERIA}
    settings: dict[str, float | None] = {cfg_name: None for _, cfg_name, _ in CRITERIA}
    for name, t in zip(features, thresholds, strict=True):
        cfg_name, sign = signs[name]
        settings[cfg_name] = None if t == -np.inf else float(sign * t)
    config = RejectionConfig(**settings)
    acc_in = accept_mask(in_map, config)
    acc_out = accept_mask(out_of_map, config)
    accepted = np.r_[acc_in, acc_out]
    precision, recall = _precision_recall(accepted, positive, n_in)
    return Calibration(
        config=config,
        precision=precision,
        recall=recall,
        in_map_localized=float(acc_in.mean()) if n_in else 0.0,
        out_of_map_rejected=float(1.0 - acc_out.mean()) if n_out else 1.0,
        target_precision=target_precision,
        feasible=precision >= target_precision and recall > 0,
        counts={
            "in_map": n_in,
            "in_map_correct": int(correct.sum()),
            "out_of_map": n_out,
            "true_positive": int((accepted & positive).sum()),
            "false_positive": int((accepted & ~positive).sum()),
        },
    )
