"""`placerec train` and `placerec eval` end to end on the tiny dataset (the `test` variant)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from service.cli.app import app

runner = CliRunner()


@pytest.mark.slow
def test_train_then_eval_write_checkpoints_logs_and_a_report(tiny_dataset: Path, tmp_path: Path) -> None:
    run = tmp_path / "run"
    args = ["train", "--data-all", str(tiny_dataset), "--variant", "test", "--out", str(run), "--epochs", "1"]
    args += [
        "--queries-per-epoch",
        "4",
        "--recipe",
        "two_stage",
        "--rerank-epochs",
        "1",
        "--rerank-frames",
        "20",
    ]
    args += ["--min-positives", "1", "--no-progress", "--cache-dir", str(tmp_path / "cache")]
    result = runner.invoke(app, args)
    assert result.exit_code == 0, result.output
    assert {"last.pt", "best.pt", "state.pt", "log.jsonl", "loss.png"} <= {p.name for p in run.iterdir()}
    report_dir = tmp_path / "eval"
    args = ["eval", "--checkpoint", str(run / "best.pt"), "--data", str(tiny_dataset), "--split", "train"]
    args += ["--out", str(report_dir), "--max-queries", "4", "--cache-dir", str(tmp_path / "cache")]
    result = runner.invoke(app, args)
    assert result.exit_code == 0, result.output
    report = json.loads((report_dir / "report.json").read_text())
    strict = report["results"]["strict"]
    assert {"global", "reranked", "geometric", "chance"} <= set(strict)
    assert all(0.0 <= v <= 1.0 for v in strict["global"])
    assert report["config"]["model"]["name"] == "test"
    assert (report_dir / "recall.png").is_file() and (report_dir / "predictions.npz").is_file()


def test_bad_input_exits_with_code_2(tmp_path: Path) -> None:
    result = runner.invoke(app, ["train", "--data", str(tmp_path / "missing"), "--variant", "test"])
    assert result.exit_code == 2
    assert "error:" in result.output
    result = runner.invoke(app, ["eval", "--checkpoint", str(tmp_path / "none.pt"), "--data", str(tmp_path)])
    assert result.exit_code == 2


@pytest.mark.slow
def test_real_augment_is_recorded_kept_on_resume_and_changes_the_training(
    tiny_dataset: Path, tmp_path: Path
) -> None:
    import torch

    from model.checkpoint import read_checkpoint

    def train(out: Path, *extra: str) -> dict:
        args = ["train", "--data-all", str(tiny_dataset), "--variant", "test", "--out", str(out)]
        args += [
            "--queries-per-epoch",
            "2",
            "--min-positives",
            "1",
            "--mining-every",
            "0",
            "--val-every",
            "0",
        ]
        args += ["--no-progress", "--cache-dir", str(tmp_path / "cache"), *extra]
        result = runner.invoke(app, args)
        assert result.exit_code == 0, result.output
        return json.loads((out / "train_config.json").read_text())["train"]["augment"]

    real = train(tmp_path / "real", "--epochs", "1", "--real-augment", "--point-set-share", "1")
    assert real["crop"] == 0.5 and real["view_shift_m"] == 0.15 and real["point_set_share"] == 1.0
    real_weights = read_checkpoint(tmp_path / "real" / "last.pt").state_dict
    plain = train(tmp_path / "plain", "--epochs", "1")
    assert plain["crop"] == 0.0 and plain["point_set_share"] == 1.0 and plain["depth_noise"] == 0.0
    plain_weights = read_checkpoint(tmp_path / "plain" / "last.pt").state_dict
    # Same seed, same samples: only the point-set augmentation differs, and it reaches the weights.
    assert any(not torch.equal(real_weights[k], plain_weights[k]) for k in real_weights)
    # A resume without the options keeps the recorded ones; naming them changes them.
    assert train(tmp_path / "real", "--epochs", "2", "--resume") == real
    off = train(tmp_path / "real", "--epochs", "3", "--resume", "--no-real-augment")
    assert off == plain
    # --point-set-share without any point-set augmentation says so.
    result = runner.invoke(
        app, ["train", "--data-all", str(tiny_dataset), "--variant", "test", "--point-set-share", "0.5"]
    )
    assert result.exit_code == 2 and "--point-set-share" in result.output
