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
