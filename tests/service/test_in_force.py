"""Each model folder is served with its own ranking and operating point, and /readyz says which values
are in force and where they came from (the model folder, a setting, or uncalibrated defaults)."""

from __future__ import annotations

import shutil
from dataclasses import replace
from pathlib import Path

from model.localization import LocalizationConfig, write_localization
from model.ranking import RankingConfig, write_ranking


def _calibrated_copy(model_dir: Path, dest: Path, min_inliers: int) -> Path:
    shutil.copytree(model_dir, dest)
    base = LocalizationConfig()
    cfg = replace(
        base,
        keypoint_decision=replace(base.keypoint_decision, min_inliers=min_inliers, min_fitness=0.3),
        calibration={"scenes": {"kitchen": {}}, "date": "2026-12-20"},
    )
    write_localization(dest, cfg)
    write_ranking(dest, RankingConfig(mode="global"), {"scenes": {"livingroom": {}}, "date": "2026-12-20"})
    return dest


def test_two_model_folders_are_served_with_their_own_values(model_dir, make_app, tmp_path) -> None:
    a = _calibrated_copy(model_dir, tmp_path / "a", min_inliers=30)
    b = _calibrated_copy(model_dir, tmp_path / "b", min_inliers=17)
    ready_a = make_app(model_dir=a).get("/readyz").json()["in_force"]
    ready_b = make_app(model_dir=b).get("/readyz").json()["in_force"]
    assert ready_a["pose"]["keypoint_min_inliers"] == {"value": 30, "source": "model"}
    assert ready_b["pose"]["keypoint_min_inliers"] == {"value": 17, "source": "model"}
    assert ready_a["pose"]["keypoint_min_fitness"] == {"value": 0.3, "source": "model"}
    assert ready_a["pose"]["calibrated_on"] == ["kitchen"] and ready_a["pose"]["date"] == "2026-12-20"
    assert ready_a["ranking"] == {
        "mode": "global",
        "global_weight": None,
        "verified_first": "never",
        "pose_order": "verified",
        "source": "model",
        "chosen_on": ["livingroom"],
        "date": "2026-12-20",
    }
    assert ready_a["model_dir"] == str(a)


def test_a_setting_overrides_one_value_and_says_so(model_dir, make_app, tmp_path) -> None:
    a = _calibrated_copy(model_dir, tmp_path / "a", min_inliers=30)
    pose = make_app(model_dir=a, keypoint_min_inliers=40).get("/readyz").json()["in_force"]["pose"]
    assert pose["keypoint_min_inliers"] == {"value": 40, "source": "settings"}
    assert pose["keypoint_min_fitness"] == {"value": 0.3, "source": "model"}


def test_a_folder_without_calibration_is_served_with_the_defaults_and_says_so(model_dir, make_app) -> None:
    in_force = make_app().get("/readyz").json()["in_force"]
    defaults = LocalizationConfig().keypoint_decision
    assert in_force["pose"]["keypoint_min_inliers"] == {"value": defaults.min_inliers, "source": "defaults"}
    assert in_force["pose"]["calibrated_on"] == []
    assert in_force["model_dir"] == str(model_dir)
