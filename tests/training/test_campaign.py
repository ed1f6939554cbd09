"""A campaign's run: early stopping on the dense validation keeps best.pt and ends the run, a killed run
resumes on the same schedule (weights, validation count and log), and the curve command writes a PNG."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from model.checkpoint import read_checkpoint, save_checkpoint
from model.cscpr import CSCPRModel
from model.training.augment import AugmentConfig
from model.training.config import TrainConfig
from model.training.frame_table import FrameTable
from model.training.mining import MiningConfig
from model.training.run_log import RunLog
from model.training.sampling import SamplingConfig
from model.training.trainer import train
from model.training.validation import DenseScene, DenseSplit, DenseValidation
from model.variants import get_variant
from service.cli.app import app

# Each trains a tiny model for a few epochs (15-40 s of a quiet 2-core host).
pytestmark = pytest.mark.slow

VARIANT = get_variant("test")
TINY_SPLIT = DenseSplit(map_fraction=0.5, map_every=1, query_every=1)


@pytest.fixture(scope="module")
def room(tiny_room: Path) -> Path:
    """conftest.tiny_room: A, B the map, C, D the queries."""
    return tiny_room


@pytest.fixture(scope="module")
def dense(room: Path, tmp_path_factory: pytest.TempPathFactory) -> DenseValidation:
    scene = DenseScene.build("room", "7scenes", room, VARIANT.preprocess, TINY_SPLIT)
    return DenseValidation((scene,), select="room")


def _cfg(**overrides: object) -> TrainConfig:
    base = TrainConfig(
        recipe="joint",
        epochs=6,
        batch_size=2,
        lr=1e-3,
        seed=0,
        log_every=2,
        val_every=1,
        sampling=SamplingConfig(min_positives=1, queries_per_epoch=4),
        mining=MiningConfig(every=0),
        augment=AugmentConfig(enabled=False),
        freeze_batchnorm=True,  # no BatchNorm recalibration before each validation: seconds, not minutes
    )
    return replace(base, **overrides)  # type: ignore[arg-type]


def test_early_stopping_ends_the_run_and_keeps_the_best_checkpoint(
    table: FrameTable, dense: DenseValidation, tmp_path: Path
) -> None:
    # min_delta 2: no validation can improve on the start (-1) by more than 2, so every one counts as no
    # gain, and patience 2 ends the run at the validation after the first of six planned epochs (the
    # first validation is of the --init model, before any step).
    cfg = _cfg(patience=2, min_delta=2.0)
    out = tmp_path / "run"
    torch.manual_seed(1)
    init = save_checkpoint(tmp_path / "init.pt", CSCPRModel(VARIANT), {})
    result = train(VARIANT, cfg, table, np.arange(len(table)), out, val=dense, init=init, progress=False)
    events = RunLog(out / "log.jsonl").read()
    vals = [e for e in events if e["event"] == "val"]
    assert [e["bad_validations"] for e in vals] == [1, 2]
    assert any(e["event"] == "early_stop" for e in events)
    assert vals[0]["total_step"] == 0 and vals[0]["elapsed_s"] == 0
    assert result.state.finished and result.state.epoch == 1 < cfg.epochs
    best = read_checkpoint(out / "best.pt")
    # best.pt holds the best validation's model (the joint recipe selects on the reranked order).
    assert best.metadata["val"]["rerank"] == max(v["metric"] for v in vals)
    assert (out / "last.pt").is_file() and (out / "val_curve.png").stat().st_size > 0
    # Every validation logs R@1 / R@3 of both orders at the three thresholds with the training time.
    assert set(vals[0]["scenes"]["room"]) >= {"20", "40", "60", "map_frames", "queries"}
    assert "rerank" in vals[1]["scenes"]["room"]["20"] and vals[1]["elapsed_s"] > 0
    # Resuming a finished run does nothing more.
    again = train(VARIANT, cfg, table, np.arange(len(table)), out, val=dense, resume=True, progress=False)
    assert again.state.total_step == result.state.total_step


def test_a_run_stopped_mid_epoch_resumes_the_same_schedule_and_patience_count(
    table: FrameTable, dense: DenseValidation, tmp_path: Path
) -> None:
    cfg = _cfg(epochs=3, patience=5)
    frames = np.arange(len(table))
    straight = train(VARIANT, cfg, table, frames, tmp_path / "a", val=dense, progress=False)
    train(VARIANT, replace(cfg, max_steps=3), table, frames, tmp_path / "b", val=dense, progress=False)
    resumed = train(VARIANT, cfg, table, frames, tmp_path / "b", val=dense, resume=True, progress=False)
    assert resumed.state.total_step == straight.state.total_step
    assert resumed.state.bad_validations == straight.state.bad_validations
    a, b = read_checkpoint(straight.last).state_dict, read_checkpoint(resumed.last).state_dict
    for key in a:
        torch.testing.assert_close(a[key], b[key], rtol=0, atol=0, msg=key)
    # Identical weights after the same steps: the same draws and the same cosine learning rates.
    resume = [e for e in RunLog(tmp_path / "b" / "log.jsonl").read() if e["event"] == "resume"]
    assert [e["total_step"] for e in resume] == [3]


def _train_args(data: Path, room: Path, out: Path) -> list[str]:
    return [
        "train", "--data-all", str(data), "--variant", "test", "--out", str(out),
        "--epochs", "40", "--queries-per-epoch", "4",
        "--batch-size", "2", "--min-positives", "1", "--mining-every", "0", "--no-augment",
        "--val-every", "1", "--lr", "1e-3", "--seed", "0", "--threads", "1", "--no-progress",
    ]  # fmt: skip


@pytest.mark.slow
def test_a_killed_cli_run_resumes_from_its_last_checkpoint(
    tiny_dataset: Path, room: Path, tmp_path: Path
) -> None:
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "service.cli.app", *_train_args(tiny_dataset, room, out)]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    errors = (tmp_path / "stderr.txt").open("w")
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=errors)
    try:
        deadline = time.monotonic() + 300
        # Wait for the second epoch's checkpoint, then kill without warning (no handler runs).
        while time.monotonic() < deadline:
            if proc.poll() is not None:
                pytest.fail(
                    f"the run exited ({proc.returncode}): {(tmp_path / 'stderr.txt').read_text()[-2000:]}"
                )
            state = out / "state.pt"
            if state.is_file():
                saved = torch.load(state, weights_only=True)
                if json.loads(saved["state"])["epoch"] >= 2:
                    break
            time.sleep(0.2)
        else:
            pytest.fail("the run wrote no checkpoint of epoch 2 within 300 s")
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    killed_at = read_checkpoint(out / "last.pt").metadata["total_step"]
    result = CliRunner().invoke(
        app, [*_train_args(tiny_dataset, room, out), "--resume", "--max-minutes", "0.05"]
    )
    assert result.exit_code == 0, result.output
    events = RunLog(out / "log.jsonl").read()
    resume = [e for e in events if e["event"] == "resume"]
    assert resume and resume[-1]["total_step"] == killed_at
    assert read_checkpoint(out / "last.pt").metadata["total_step"] >= killed_at


def test_the_curve_command_writes_a_png(table: FrameTable, dense: DenseValidation, tmp_path: Path) -> None:
    out = tmp_path / "run"
    train(VARIANT, _cfg(epochs=2), table, np.arange(len(table)), out, val=dense, progress=False)
    target = tmp_path / "curve.png"
    result = CliRunner().invoke(app, ["train-curve", str(out), "--out", str(target)])
    assert result.exit_code == 0, result.output
    assert target.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    empty = tmp_path / "empty"
    empty.mkdir()
    (empty / "log.jsonl").write_text('{"event": "start"}\n')
    result = CliRunner().invoke(app, ["train-curve", str(empty)])
    assert result.exit_code == 2 and "no dense validation" in result.output
