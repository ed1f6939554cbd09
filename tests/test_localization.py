"""The model folder's localization operating point (model/localization.py): localization.json round trip and
errors, the keypoint decision, the calibrated operating point and the confidence model (numpy only)."""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from model.geometry.registration.icp import ICPConfig
from model.geometry.registration.keypoint_pose import VerificationConfig
from model.geometry.registration.keypoints import KeypointConfig, KeypointMatchConfig
from model.geometry.registration.ransac import RansacConfig
from model.localization import (
    LOCALIZATION_FILE,
    MIN_FITNESS_FLOOR,
    MIN_INLIERS_FLOOR,
    CentreDecision,
    ConfidenceModel,
    KeypointDecision,
    LocalizationConfig,
    LocalizationFormatError,
    choose_operating_point,
    fit_confidence_model,
    read_localization,
    write_localization,
)


def _custom() -> LocalizationConfig:
    """Every section away from its defaults."""
    return LocalizationConfig(
        keypoints=KeypointConfig(max_keypoints=800, image_scale=1.0, depth_window=5, max_depth=4.5),
        verification=VerificationConfig(
            candidates=7,
            hypotheses=3,
            min_matches=10,
            match=KeypointMatchConfig(ratio=0.7, max_distance=64),
            ransac=RansacConfig(inlier_threshold=0.025, max_iterations=500, chunk=16, seed=3),
            refine=False,
            icp=ICPConfig(
                max_correspondence_distance=0.04, initial_correspondence_distance=0.04, max_points=200
            ),
            keep_refined_within=2.0,
        ),
        keypoint_decision=KeypointDecision(min_inliers=24, min_inlier_ratio=0.3, min_fitness=0.45),
        centre_decision=CentreDecision(min_inliers=8.0, min_fitness=None, max_rmse=0.02),
        confidence=ConfidenceModel((-7.5, 1.5, 0.25, 2.0)),
        calibration={
            "scenes": {"teddy": {"name": "teddy"}},
            "date": "2024-01-01",
            "operating_point": {"x": 0.5},
        },
    )


# --- localization.json ---------------------------------------------------------------------------------


def test_a_config_round_trips_through_its_file(tmp_path: Path) -> None:
    cfg = _custom()
    path = write_localization(tmp_path, cfg)
    assert path == tmp_path / LOCALIZATION_FILE and path.is_file()
    json.loads(path.read_text())  # plain JSON
    back = read_localization(tmp_path)
    assert back == cfg
    assert back.to_dict() == cfg.to_dict()
    assert back.calibrated
    # Typed back, not left as dicts/lists.
    assert isinstance(back.verification.ransac, RansacConfig)
    assert isinstance(back.verification.icp, ICPConfig)
    assert isinstance(back.verification.match, KeypointMatchConfig)
    assert isinstance(back.confidence.coefficients, tuple)


def test_the_defaults_round_trip_too(tmp_path: Path) -> None:
    write_localization(tmp_path, LocalizationConfig())
    assert read_localization(tmp_path) == LocalizationConfig()


def test_a_folder_without_the_file_gives_the_uncalibrated_defaults(tmp_path: Path) -> None:
    cfg = read_localization(tmp_path)
    assert cfg == LocalizationConfig()
    assert not cfg.calibrated and cfg.calibration == {}
    assert read_localization(tmp_path / "no-such-folder") == LocalizationConfig()


def test_a_partial_file_fills_the_rest_with_defaults(tmp_path: Path) -> None:
    (tmp_path / LOCALIZATION_FILE).write_text(json.dumps({"keypoint_decision": {"min_inliers": 40}}))
    cfg = read_localization(tmp_path)
    assert cfg.keypoint_decision == KeypointDecision(min_inliers=40)
    assert cfg.keypoints == KeypointConfig() and cfg.verification == VerificationConfig()
    assert not cfg.calibrated


@pytest.mark.parametrize(
    "text",
    [
        "{not json",
        "",
        "[1, 2, 3]",
        '"a string"',
        json.dumps({"keypoints": {"max_keypoints": 0}}),  # a value its dataclass refuses
        json.dumps({"keypoints": {"no_such_option": 1}}),  # an unknown key
        json.dumps({"keypoints": [1, 2]}),  # a section that is not an object
        json.dumps({"verification": {"ransac": {"inlier_threshold": -1}}}),
        json.dumps({"verification": {"match": None}}),
        json.dumps({"verification": {"candidates": 2, "hypotheses": 3}}),
        json.dumps({"keypoint_decision": None}),
        json.dumps({"confidence": {"coefficients": 3}}),
        json.dumps({"confidence": ["x"]}),
    ],
)
def test_a_malformed_file_raises_a_format_error_naming_the_file(tmp_path: Path, text: str) -> None:
    (tmp_path / LOCALIZATION_FILE).write_text(text)
    with pytest.raises(LocalizationFormatError) as info:
        read_localization(tmp_path)
    assert LOCALIZATION_FILE in str(info.value)
    assert isinstance(info.value, ValueError)


def test_a_file_that_is_not_json_names_its_full_path(tmp_path: Path) -> None:
    path = tmp_path / LOCALIZATION_FILE
    path.write_text("{oops")
    with pytest.raises(LocalizationFormatError, match=str(path).replace("\\", "\\\\")):
        read_localization(tmp_path)


# --- the keypoint decision -----------------------------------------------------------------------------


def test_keypoint_decision_accepts_strong_evidence_without_reasons() -> None:
    decision = KeypointDecision(min_inliers=30, min_inlier_ratio=None, min_fitness=0.5)
    assert decision.accepts(30, 0.1, 0.5) == (True, ())
    assert decision.accepts(200, 0.9, 0.95) == (True, ())


def test_keypoint_decision_names_every_failed_criterion() -> None:
    decision = KeypointDecision(min_inliers=30, min_inlier_ratio=0.4, min_fitness=0.5)
    ok, reasons = decision.accepts(29, 0.6, 0.7)
    assert not ok and len(reasons) == 1 and "inliers 29 < 30" in reasons[0]
    ok, reasons = decision.accepts(50, 0.2, 0.7)
    assert not ok and len(reasons) == 1 and "ratio" in reasons[0]
    ok, reasons = decision.accepts(50, 0.6, 0.3)
    assert not ok and len(reasons) == 1 and "fitness" in reasons[0] and "0.30" in reasons[0]
    ok, reasons = decision.accepts(10, 0.1, 0.1)
    assert not ok and len(reasons) == 3


def test_keypoint_decision_refuses_a_missing_icp_fitness_and_says_so() -> None:
    ok, reasons = KeypointDecision(min_fitness=0.5).accepts(100, 0.8, float("nan"))
    assert not ok and len(reasons) == 1 and "n/a" in reasons[0]
    # A NaN ratio fails a set ratio criterion too.
    ok, _ = KeypointDecision(min_inlier_ratio=0.2, min_fitness=None).accepts(100, float("nan"), 0.9)
    assert not ok


def test_criteria_set_to_none_are_off() -> None:
    decision = KeypointDecision(min_inliers=12, min_inlier_ratio=None, min_fitness=None)
    assert decision.accepts(12, 0.0, float("nan")) == (True, ())


# --- the confidence model ------------------------------------------------------------------------------


def test_the_default_confidence_rises_with_the_evidence_and_stays_a_probability() -> None:
    model = ConfidenceModel()
    weak, mid, strong = (
        model.probability(10, 0.3, 0.2),
        model.probability(40, 0.5, 0.5),
        model.probability(300, 0.9, 0.95),
    )
    assert 0.0 <= weak < mid < strong <= 1.0
    assert 0.3 < mid < 0.7  # documented: about 0.5 at 40 inliers and fitness 0.5
    assert model.probability(0, 0.0, float("nan")) < 0.01  # NaN fitness counts as none
    assert 0.0 <= model.probability(1e9, 1.0, 1.0) <= 1.0


def _evidence(n: int, rng: np.random.Generator, good: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    if good:
        return rng.uniform(60, 300, n), rng.uniform(0.5, 0.95, n), rng.uniform(0.6, 0.95, n)
    return rng.uniform(3, 25, n), rng.uniform(0.05, 0.4, n), rng.uniform(0.0, 0.35, n)


def test_a_fitted_confidence_model_separates_strong_from_weak_evidence() -> None:
    rng = np.random.default_rng(0)
    gi, gr, gf = _evidence(80, rng, True)
    bi, br, bf = _evidence(80, rng, False)
    inliers, ratio, fitness = np.r_[gi, bi], np.r_[gr, br], np.r_[gf, bf]
    fitness[100:110] = np.nan  # some failures had no ICP
    correct = np.r_[np.ones(80, bool), np.zeros(80, bool)]
    model = fit_confidence_model(inliers, ratio, fitness, correct)
    assert len(model.coefficients) == 4 and all(math.isfinite(c) for c in model.coefficients)
    p_good = [model.probability(i, r, f) for i, r, f in zip(gi, gr, gf, strict=True)]
    p_bad = [model.probability(i, r, f) for i, r, f in zip(bi, br, bf, strict=True)]
    assert min(p_good) > max(p_bad)
    assert np.mean(p_good) > 0.9 and np.mean(p_bad) < 0.1
    assert model.probability(200, 0.8, 0.9) > model.probability(8, 0.2, 0.1)


def test_a_fitted_confidence_model_on_overlapping_data_is_monotone_in_inliers() -> None:
    rng = np.random.default_rng(1)
    inliers = rng.uniform(5, 200, 400)
    ratio = np.full(400, 0.5)
    fitness = np.full(400, 0.6)
    # Correct with probability rising in log inliers.
    p_true = 1 / (1 + np.exp(-(np.log1p(inliers) - np.log1p(40)) * 3))
    correct = rng.uniform(size=400) < p_true
    model = fit_confidence_model(inliers, ratio, fitness, correct)
    probs = [model.probability(n, 0.5, 0.6) for n in (5, 20, 40, 80, 200)]
    assert all(a < b for a, b in zip(probs, probs[1:], strict=False))
    assert 0.2 < model.probability(40, 0.5, 0.6) < 0.8


# --- the operating point -------------------------------------------------------------------------------


def _calibration_rows(seed: int = 0) -> dict[str, np.ndarray]:
    """In-map queries, mostly correct at strong evidence, some wrong at medium evidence (and a few wrong
    with many inliers but a poor ICP fit), and out-of-map queries with chance-level evidence."""
    rng = np.random.default_rng(seed)
    n_ok, n_wrong, n_wrong_inl, n_oom = 120, 30, 6, 40
    inliers = np.r_[
        rng.integers(20, 200, n_ok),
        rng.integers(8, 30, n_wrong),
        rng.integers(40, 70, n_wrong_inl),
        rng.integers(3, 22, n_oom),
    ].astype(float)
    fitness = np.r_[
        rng.uniform(0.45, 0.95, n_ok),
        rng.uniform(0.1, 0.5, n_wrong),
        rng.uniform(0.2, 0.4, n_wrong_inl),
        rng.uniform(0.1, 0.6, n_oom),
    ]
    fitness[n_ok + 5 : n_ok + 15] = np.nan  # no pose at all
    n = len(inliers)
    correct = np.zeros(n, bool)
    correct[:n_ok] = True
    wrong = np.zeros(n, bool)
    wrong[n_ok : n_ok + n_wrong + n_wrong_inl] = True
    out_of_map = np.zeros(n, bool)
    out_of_map[n - n_oom :] = True
    return {
        "inliers": inliers,
        "fitness": fitness,
        "correct": correct,
        "wrong": wrong,
        "out_of_map": out_of_map,
    }


def _accepted(decision: KeypointDecision, rows: dict[str, np.ndarray]) -> np.ndarray:
    return np.array(
        [decision.accepts(int(i), 1.0, f)[0] for i, f in zip(rows["inliers"], rows["fitness"], strict=True)]
    )


@pytest.mark.parametrize("max_wrong_rate", [0.0, 0.01, 0.05])
def test_the_operating_point_respects_the_wrong_rate_and_rejects_every_out_of_map_query(
    max_wrong_rate: float,
) -> None:
    rows = _calibration_rows()
    decision, stats = choose_operating_point(**rows, max_wrong_rate=max_wrong_rate)
    acc = _accepted(decision, rows)
    in_map = ~rows["out_of_map"]
    assert not (acc & rows["out_of_map"]).any()
    assert (acc & rows["wrong"]).sum() <= max_wrong_rate * in_map.sum()
    assert not (acc & np.isnan(rows["fitness"])).any()  # no pose, never LOCALIZED
    assert (acc & rows["correct"]).sum() > 0.5 * rows["correct"].sum()  # still useful
    # The statistics describe that point.
    assert stats["localized_correct"] == pytest.approx((acc & rows["correct"]).sum() / in_map.sum())
    assert stats["localized_wrong"] == pytest.approx((acc & rows["wrong"]).sum() / in_map.sum())
    assert stats["out_of_map_localized"] == 0.0
    assert stats["in_map_queries"] == in_map.sum() and stats["out_of_map_queries"] == rows["out_of_map"].sum()


def test_a_looser_wrong_rate_never_localizes_fewer_correct_queries() -> None:
    rows = _calibration_rows(seed=2)
    localized = [
        choose_operating_point(**rows, max_wrong_rate=rate)[1]["localized_correct"]
        for rate in (0.0, 0.02, 0.1)
    ]
    assert localized == sorted(localized)


def test_the_operating_point_never_goes_below_the_floors() -> None:
    # Everything is correct, even at weak evidence: the thresholds still stay at the floors or above.
    rng = np.random.default_rng(3)
    n = 50
    inliers = rng.integers(3, 15, n).astype(float)
    fitness = rng.uniform(0.05, 0.3, n)
    rows = {
        "inliers": inliers,
        "fitness": fitness,
        "correct": np.ones(n, bool),
        "wrong": np.zeros(n, bool),
        "out_of_map": np.zeros(n, bool),
    }
    decision, _ = choose_operating_point(**rows, max_wrong_rate=1.0)
    assert decision.min_inliers >= MIN_INLIERS_FLOOR
    assert decision.min_fitness is not None and decision.min_fitness >= MIN_FITNESS_FLOOR
    assert not _accepted(decision, rows)[inliers < MIN_INLIERS_FLOOR].any()


def test_ties_keep_the_least_strict_point() -> None:
    # All queries correct at strong evidence: every grid point accepts all of them.
    n = 20
    rows = {
        "inliers": np.full(n, 150.0),
        "fitness": np.full(n, 0.95),
        "correct": np.ones(n, bool),
        "wrong": np.zeros(n, bool),
        "out_of_map": np.zeros(n, bool),
    }
    decision, stats = choose_operating_point(**rows)
    assert decision.min_inliers == MIN_INLIERS_FLOOR
    assert decision.min_fitness == pytest.approx(MIN_FITNESS_FLOOR)
    assert stats["localized_correct"] == 1.0 and stats["out_of_map_queries"] == 0


def test_an_out_of_map_query_with_strong_evidence_raises_the_thresholds_above_it() -> None:
    rows = _calibration_rows(seed=4)
    # One out-of-map query with 60 inliers and fitness 0.7 (a repetitive room).
    i = int(np.nonzero(rows["out_of_map"])[0][0])
    rows["inliers"][i], rows["fitness"][i] = 60.0, 0.7
    decision, _ = choose_operating_point(**rows)
    assert not decision.accepts(60, 1.0, 0.7)[0]
    assert not (_accepted(decision, rows) & rows["out_of_map"]).any()


def test_without_a_feasible_point_nothing_out_of_map_is_accepted() -> None:
    rows = {
        "inliers": np.array([100.0, 90.0, 200.0]),
        "fitness": np.array([0.95, 0.9, 0.99]),
        "correct": np.array([True, True, False]),
        "wrong": np.zeros(3, bool),
        "out_of_map": np.array([False, False, True]),
    }
    decision, stats = choose_operating_point(**rows)
    assert stats == {"feasible": 0.0}
    assert not _accepted(decision, rows).any()


@pytest.mark.parametrize(
    "section",
    [
        {"keypoint_decision": {"min_inliers": "30"}},
        {"confidence": {"coefficients": [1.0, 2.0]}},
    ],
)
def test_decision_and_confidence_values_of_the_wrong_kind_are_format_errors(
    tmp_path: Path, section: dict
) -> None:
    (tmp_path / LOCALIZATION_FILE).write_text(json.dumps(section))
    with pytest.raises(LocalizationFormatError):
        cfg = read_localization(tmp_path)
        # Had it loaded, using it must work.
        cfg.keypoint_decision.accepts(40, 0.5, 0.7)
        cfg.confidence.probability(40, 0.5, 0.7)


def test_a_calibrated_config_says_so() -> None:
    assert not LocalizationConfig().calibrated
    assert replace(LocalizationConfig(), calibration={"date": "2024-01-01"}).calibrated
