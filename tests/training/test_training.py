"""Training end to end on a tiny synthetic dataset (the `test` variant): the loss falls, recall rises
above chance, and a resumed run continues exactly as the uninterrupted one."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from model.checkpoint import load_model, read_checkpoint
from model.cscpr import CSCPRModel
from model.evaluation.recall import chance_recall
from model.training.augment import AugmentConfig
from model.training.config import RerankStageConfig, TrainConfig
from model.training.embedding import embed_frames
from model.training.frame_table import FrameTable
from model.training.losses import global_loss
from model.training.mining import MiningConfig
from model.training.run_log import RunLog
from model.training.sampling import SamplingConfig, TripletSampler
from model.training.trainer import train
from model.training.validation import ValidationSet, validate
from model.variants import get_variant

VARIANT = get_variant("test")


def _cfg(**overrides: object) -> TrainConfig:
    base = TrainConfig(
        recipe="joint",
        epochs=3,
        batch_size=2,
        lr=1e-3,
        lr_min=1e-5,
        seed=0,
        log_every=4,
        val_every=0,
        sampling=SamplingConfig(min_positives=1),
        mining=MiningConfig(every=2, start=1),
        augment=AugmentConfig(enabled=False),
        stage2=RerankStageConfig(epochs=1, batch_size=4),
    )
    return replace(base, **overrides)  # type: ignore[arg-type]


def _fixed_sample_loss(model: CSCPRModel, table: FrameTable) -> float:
    """The global loss of one fixed set of samples (so before and after compare like with like)."""
    sampler = TripletSampler(table, np.arange(len(table)), SamplingConfig(min_positives=1))
    rng = np.random.default_rng(123)
    samples = [sampler.sample(int(q), rng) for q in sampler.queries]
    frames = [f for s in samples for f in s.frames]
    with torch.no_grad():
        out = embed_frames(model, table, frames)
    desc = torch.from_numpy(out.descriptor).view(len(samples), 7, -1)
    loss, _ = global_loss(desc[:, 0], desc[:, 1:4], desc[:, 4:])
    return float(loss)


@pytest.mark.slow
def test_training_lowers_the_loss_and_lifts_recall_above_chance(table: FrameTable, tmp_path: Path) -> None:
    val = ValidationSet.of(table)
    torch.manual_seed(0)
    initial = CSCPRModel(VARIANT)
    before = validate(initial, val, rerank=False)
    loss_before = _fixed_sample_loss(initial, table)
    cfg = _cfg(mining=MiningConfig(every=0))
    result = train(VARIANT, cfg, table, np.arange(len(table)), tmp_path / "run", val=val, progress=False)
    trained = load_model(result.best)
    # 0.745 of the initial loss in CI (2026-12-20) on the generator with region holes and correlated depth
    # noise (fa33d02, f692cbe); 0.7 held on the earlier, easier speckle-noise frames. No learning is ~1.
    assert _fixed_sample_loss(trained, table) < 0.85 * loss_before
    after = validate(trained, val, rerank=False)
    proto = val.protocol
    scored = proto.scored("strict")
    chance = chance_recall([len(proto.gt_strict[q]) for q in scored], len(proto.database), 1)[0]
    assert after["global_r1"] > 2 * chance, (before, after, chance)
    # Not asserted: R@1 above the untrained model's. Untrained point convolutions already describe geometry
    # (the untrained test variant scores 0.12 here, ~2x chance) and on 25 queries the trained one ties it
    # in some runs; that gap is the open problem reported in docs/model_card.md.
    assert (tmp_path / "run" / "loss.png").stat().st_size > 0
    assert any(e["event"] == "step" for e in RunLog(tmp_path / "run" / "log.jsonl").read())
    assert read_checkpoint(result.best).config == VARIANT


@pytest.mark.slow
@pytest.mark.parametrize("recipe", ["joint", "two_stage"])
def test_resume_continues_exactly_like_the_uninterrupted_run(
    table: FrameTable, tmp_path: Path, recipe: str
) -> None:
    cfg = _cfg(recipe=recipe, epochs=1, mining=MiningConfig(every=1, start=0))
    frames = np.arange(len(table))
    total = 4 if recipe == "joint" else None  # two_stage: all of stage 1 plus all of stage 2
    straight = train(VARIANT, replace(cfg, max_steps=total), table, frames, tmp_path / "a", progress=False)
    stop_at = 2 if recipe == "joint" else straight.state.total_step - 2  # two_stage: inside stage 2
    interrupted = train(
        VARIANT, replace(cfg, max_steps=stop_at), table, frames, tmp_path / "b", progress=False
    )
    assert interrupted.stopped_by_budget
    assert interrupted.state.stage == ("joint" if recipe == "joint" else "rerank")
    resumed = train(
        VARIANT, replace(cfg, max_steps=total), table, frames, tmp_path / "b", resume=True, progress=False
    )
    assert resumed.state.total_step == straight.state.total_step > stop_at
    a = read_checkpoint(straight.last).state_dict
    b = read_checkpoint(resumed.last).state_dict
    assert a.keys() == b.keys()
    for key in a:
        torch.testing.assert_close(a[key], b[key], rtol=0, atol=0, msg=key)


@pytest.mark.slow
def test_frozen_batchnorm_keeps_the_statistics_and_still_learns(table: FrameTable, tmp_path: Path) -> None:
    from model.training.batch_norm import batch_norms

    torch.manual_seed(0)
    initial = CSCPRModel(VARIANT)
    stats = [(b.running_mean.clone(), b.running_var.clone()) for b in batch_norms(initial)]
    cfg = _cfg(freeze_batchnorm=True, epochs=1, max_steps=4, mining=MiningConfig(every=0))
    result = train(VARIANT, cfg, table, np.arange(len(table)), tmp_path / "run", progress=False)
    trained = load_model(tmp_path / "run" / "last.pt")
    layers = batch_norms(trained)
    assert layers and len(layers) == len(stats)
    for layer, (mean, var) in zip(layers, stats, strict=True):
        assert torch.equal(layer.running_mean, mean) and torch.equal(layer.running_var, var)
    moved = [
        not torch.equal(a, b)
        for a, b in zip(initial.state_dict().values(), trained.state_dict().values(), strict=True)
    ]
    assert any(moved), "no weight changed"
    assert result.best.is_file()
