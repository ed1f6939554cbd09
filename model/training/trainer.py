"""The training loop: joint, two-stage and reranker-only recipes, budgets, checkpoints, resume.

    result = train(model_cfg, train_cfg, data, out_dir, val=val_set)

Run folder (out_dir):
    last.pt        checkpoint (model.checkpoint format: carries the ModelConfig) of the latest step, with the
                   training model's running BatchNorm statistics (what --resume continues from)
    best.pt        checkpoint with the best validation Recall@1 of the final stage (reranked R@1 when the
                   stage trains the reranker, global R@1 otherwise; with a DenseValidation the mean R@1
                   over overlap > 20/40/60 % on its selection scene), with precise BatchNorm statistics
                   (batch_norm.py); the final model when there is no val set. The one to ship.
    best_global.pt two_stage only: the best stage-1 checkpoint (stage 2 starts from it)
    state.pt       optimiser, stage, epoch, step, mined pools: what --resume needs beside last.pt
    log.jsonl      one JSON object per event (step means, validation with the training time elapsed_s,
                   mining, checkpoints, early stops)
    loss.png       loss curves and validation recall
    val_curve.png  dense validation R@1 against training time, global and reranked (run_log.py)
    train_config.json

Early stopping (TrainConfig.patience): a stage whose validation metric has not improved for `patience`
validations in a row ends; the count is part of the resume state, so a run stopped by its budget or killed
continues the same count.

Determinism: every random draw comes from a numpy Generator seeded by (seed, stage, epoch, step), and
the model by torch.manual_seed(seed), so a resumed run draws what the uninterrupted run would have.
"""

from __future__ import annotations

import json
import math
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from model.checkpoint import read_checkpoint, save_checkpoint
from model.config_json import config_to_dict
from model.cscpr import CSCPRModel
from model.training.augment import augmented_batch
from model.training.batch_norm import batch_norms, recalibrated
from model.training.config import TrainConfig
from model.training.embedding import embed_frames
from model.training.frame_table import FrameTable
from model.training.losses import global_loss, rerank_loss
from model.training.mining import mine_pools, mining_frames
from model.training.run_log import RunLog, plot_curves, plot_validation_curve
from model.training.sampling import TripletSampler, sqrt_shares
from model.training.schedule import cosine_lr
from model.training.validation import DenseValidation, ValidationSet, validate, validate_dense
from model.variants import ModelConfig

STAGES = ("joint", "global", "rerank")
_STATE = "state.pt"


@dataclass
class TrainState:
    """Where a run is: resumable from last.pt + state.pt."""

    stage: str
    epoch: int = 0
    step_in_epoch: int = 0
    stage_step: int = 0
    total_step: int = 0
    best: float = -1.0
    best_global: float = -1.0
    pools: dict[int, list[int]] = field(default_factory=dict)
    elapsed_s: float = 0.0
    finished: bool = False
    bad_validations: int = 0

    def to_dict(self) -> dict[str, Any]:
        return {
            "stage": self.stage,
            "epoch": self.epoch,
            "step_in_epoch": self.step_in_epoch,
            "stage_step": self.stage_step,
            "total_step": self.total_step,
            "best": self.best,
            "best_global": self.best_global,
            "pools": {str(k): list(v) for k, v in self.pools.items()},
            "elapsed_s": self.elapsed_s,
            "finished": self.finished,
            "bad_validations": self.bad_validations,
        }

    @staticmethod
    def from_dict(data: dict[str, Any]) -> TrainState:
        return TrainState(
            stage=data["stage"],
            epoch=int(data["epoch"]),
            step_in_epoch=int(data["step_in_epoch"]),
            stage_step=int(data["stage_step"]),
            total_step=int(data["total_step"]),
            best=float(data["best"]),
            best_global=float(data["best_global"]),
            pools={int(k): [int(x) for x in v] for k, v in data["pools"].items()},
            elapsed_s=float(data["elapsed_s"]),
            finished=bool(data["finished"]),
            bad_validations=int(data.get("bad_validations", 0)),
        )


@dataclass(frozen=True)
class TrainResult:
    """What a train() call ended with."""

    out_dir: Path
    state: TrainState
    stopped_by_budget: bool
    last: Path
    best: Path


def _stages(cfg: TrainConfig) -> tuple[str, ...]:
    return {"joint": ("joint",), "two_stage": ("global", "rerank"), "reranker": ("rerank",)}[cfg.recipe]


def _rng(cfg: TrainConfig, stage: str, epoch: int, step: int) -> np.random.Generator:
    return np.random.default_rng([cfg.seed, STAGES.index(stage), epoch, step])


class _Budget:
    """Wall-clock limits of this invocation: the whole run and, in two_stage, stage 1's share."""

    def __init__(self, cfg: TrainConfig) -> None:
        self.start = time.monotonic()
        self.max_steps = cfg.max_steps
        self.total = None if cfg.max_minutes is None else cfg.max_minutes * 60.0
        self.share = cfg.stage2.share if cfg.recipe == "two_stage" else 0.0

    def used(self) -> float:
        return time.monotonic() - self.start

    def over(self, total_step: int) -> bool:
        """The whole budget (time or steps) is spent: stop with a checkpoint."""
        if self.max_steps is not None and total_step >= self.max_steps:
            return True
        return self.total is not None and self.used() >= self.total

    def stage1_over(self, stage: str) -> bool:
        """two_stage: stage 1 has used its share of the time; go on to the reranker stage."""
        if self.total is None or stage != "global" or self.share <= 0:
            return False
        return self.used() >= self.total * (1.0 - self.share)


class Trainer:
    """One run (see train())."""

    def __init__(
        self,
        model_cfg: ModelConfig,
        cfg: TrainConfig,
        table: FrameTable,
        train_frames: np.ndarray,
        out_dir: Path,
        val: ValidationSet | DenseValidation | None,
        init: Path | None,
        progress: bool,
        metadata: dict[str, Any],
    ) -> None:
        self.cfg = cfg
        self.table = table
        self.out = Path(out_dir)
        self.val = val
        self.progress = progress
        self.metadata = metadata
        self.log = RunLog(self.out / "log.jsonl")
        torch.manual_seed(cfg.seed)
        self.model = CSCPRModel(model_cfg)
        if init is not None:
            self._load_init(init)
        self.sampler = TripletSampler(table, train_frames, cfg.sampling)
        self.stages = _stages(cfg)
        self.state = TrainState(stage=self.stages[0])
        self.optimizer = self._optimizer(self.state.stage)
        self._rerank_data: tuple[torch.Tensor, torch.Tensor, dict[int, tuple[np.ndarray, np.ndarray]]] | None
        self._rerank_data = None
        self._rerank_split: tuple[np.ndarray, np.ndarray] | None = None
        self._rerank_frames = np.zeros(0, dtype=np.int64)

    # ---- setup -------------------------------------------------------------------------------------
    def _load_init(self, init: Path) -> None:
        """The encoder's weights (and the reranker's) from a checkpoint. Configs may differ where the
        weights do not: a variant with the same widths but a smaller input (fewer points, smaller pyramid
        levels, fewer reducer neighbours) starts from the checkpoint's weights unchanged."""
        ckpt = read_checkpoint(init)
        for part in ("encoder", "reranker"):
            module = getattr(self.model, part)
            weights = {k[len(part) + 1 :]: v for k, v in ckpt.state_dict.items() if k.startswith(part + ".")}
            own = module.state_dict()
            same = weights.keys() == own.keys() and all(weights[k].shape == own[k].shape for k in own)
            if not same:
                if part == "encoder":
                    raise ValueError(
                        f"{init}: its encoder weights do not fit the {self.model.cfg.name} variant"
                    )
                continue  # another reranker: it starts from its seeded initialisation
            module.load_state_dict(weights, strict=True)
        self.log.write(
            "init",
            path=str(init),
            variant=ckpt.config.name,
            same_config=ckpt.config == self.model.cfg,
        )

    def _params(self, stage: str) -> list[torch.nn.Parameter]:
        if stage == "global":
            return list(self.model.encoder.parameters())
        if stage == "rerank":
            return list(self.model.reranker.parameters())
        return list(self.model.parameters())

    def _optimizer(self, stage: str) -> torch.optim.Adam:
        return torch.optim.Adam(self._params(stage), lr=self.cfg.lr, weight_decay=0.0)

    def steps_per_epoch(self, stage: str) -> int:
        if stage == "rerank":
            return max(1, math.ceil(len(self._rerank_queries()[1]) / self.cfg.stage2.batch_size))
        return max(1, math.ceil(self.sampler.epoch_size() / self.cfg.batch_size))

    def epochs(self, stage: str) -> int:
        return self.cfg.stage2.epochs if stage == "rerank" else self.cfg.epochs

    # ---- checkpoints -------------------------------------------------------------------------------
    def _meta(self, extra: dict[str, Any] | None = None) -> dict[str, Any]:
        return {
            "train_config": config_to_dict(self.cfg),
            "stage": self.state.stage,
            "epoch": self.state.epoch,
            "step_in_epoch": self.state.step_in_epoch,
            "total_step": self.state.total_step,
            "elapsed_s": round(self.state.elapsed_s, 1),
            **self.metadata,
            **(extra or {}),
        }

    def save_last(self) -> Path:
        path = self.out / "last.pt"
        save_checkpoint(path, self.model, self._meta())
        payload = {"state": json.dumps(self.state.to_dict()), "optimizer": self.optimizer.state_dict()}
        tmp = self.out / f".{_STATE}.tmp"
        torch.save(payload, tmp)
        tmp.replace(self.out / _STATE)
        self.log.write("checkpoint", path=str(path), total_step=self.state.total_step)
        return path

    def resume(self) -> None:
        """Continue from last.pt + state.pt in the run folder."""
        ckpt = read_checkpoint(self.out / "last.pt")
        if ckpt.config != self.model.cfg:
            raise ValueError(f"{self.out}/last.pt holds another model config than this run's")
        self.model.load_state_dict(ckpt.state_dict, strict=True)
        payload = torch.load(self.out / _STATE, map_location="cpu", weights_only=True)
        self.state = TrainState.from_dict(json.loads(payload["state"]))
        if self.state.total_step != int(ckpt.metadata.get("total_step", -1)):
            raise ValueError(f"{self.out}: state.pt and last.pt are from different steps")
        self.optimizer = self._optimizer(self.state.stage)
        self.optimizer.load_state_dict(payload["optimizer"])
        self.sampler.set_pools({k: np.array(v, dtype=np.int64) for k, v in self.state.pools.items()})
        self.log.write("resume", total_step=self.state.total_step, stage=self.state.stage)

    # ---- validation --------------------------------------------------------------------------------
    def _precise(self, stage: str, epoch: int) -> CSCPRModel:
        """A copy of the model with recomputed BatchNorm statistics (batch_norm.py), from training-like
        batches drawn with their own seeded generator (the training draws are untouched). With frozen
        BatchNorm the statistics never change, so the model itself is what is used."""
        if self.cfg.freeze_batchnorm:
            return self.model
        rng = _rng(self.cfg, stage, epoch, 4_000_000 + self.state.step_in_epoch)

        def make_batch(_: int) -> dict[str, torch.Tensor]:
            queries = rng.choice(self.sampler.queries, size=self.cfg.batch_size)
            frames = [f for q in queries for f in self.sampler.sample(int(q), rng).frames]
            return {k: torch.from_numpy(v) for k, v in self.table.batch(frames).items()}

        return recalibrated(self.model, self.cfg.bn_batches, make_batch)

    def _usable(self, stage: str) -> CSCPRModel:
        """The model as used for validation, mining and checkpoints meant for use: with precise BN
        statistics once the encoder trains; the training model itself in the reranker stage."""
        return self.model if stage == "rerank" else self._precise(stage, self.state.epoch)

    def _validate(self, stage: str, scheduled: bool = True) -> bool:
        """Validate, keep the stage's best checkpoint, count validations without improvement; True when
        early stopping ends the stage (TrainConfig.patience).

        scheduled=False (the validation at a budget stop): logged for the curve only. It neither counts
        toward patience nor replaces best.pt, so where a run was cut into segments changes nothing."""
        if self.val is None:
            return False
        started = time.perf_counter()
        usable = self._usable(stage)
        if isinstance(self.val, DenseValidation):
            # Both orders are logged in every stage (the reranked one costs 20 CSCC scores per query), so
            # the curve shows the reranker on the encoder as it moves; the stage's own order selects.
            result = validate_dense(usable, self.val)
            metric = result["global"] if stage == "global" else result["rerank"]
        else:
            result = validate(usable, self.val, rerank=stage != "global")
            if result.get("queries", 0) == 0:
                return False
            metric = result["global_r1"] if stage == "global" else result["rerank_r1"]
        keeps_global = stage == "global" and len(self.stages) > 1
        previous = self.state.best_global if keeps_global else self.state.best
        if scheduled:
            gained = metric > previous + self.cfg.min_delta
            self.state.bad_validations = 0 if gained else self.state.bad_validations + 1
        self.log.write(
            "val",
            stage=stage,
            epoch=self.state.epoch,
            total_step=self.state.total_step,
            elapsed_s=round(self.state.elapsed_s, 1),
            seconds=round(time.perf_counter() - started, 2),
            metric=metric,
            best=max(metric, previous),
            bad_validations=self.state.bad_validations,
            scheduled=scheduled,
            **result,
        )
        if scheduled and metric >= previous:
            if keeps_global:
                self.state.best_global = metric
                save_checkpoint(self.out / "best_global.pt", usable, self._meta({"val": result}))
            else:
                self.state.best = metric
                save_checkpoint(self.out / "best.pt", usable, self._meta({"val": result}))
        if isinstance(self.val, DenseValidation):
            plot_validation_curve(self.log, self.out / "val_curve.png")
        return scheduled and self._patience_spent()

    def _patience_spent(self) -> bool:
        return self.cfg.patience > 0 and self.state.bad_validations >= self.cfg.patience

    # ---- global / joint steps ----------------------------------------------------------------------
    def _mine(self, stage: str, epoch: int) -> None:
        started = time.perf_counter()
        queries = self.sampler.epoch(_rng(self.cfg, stage, epoch, 1_000_000))
        rng = _rng(self.cfg, stage, epoch, 2_000_000)
        frames = mining_frames(self.sampler, queries, self.cfg.mining, rng)
        desc = embed_frames(self._precise(stage, epoch), self.table, frames).descriptor
        pools = mine_pools(self.sampler, queries, frames, desc, self.cfg.mining, rng)
        self.sampler.set_pools(pools)
        self.state.pools = {k: v.tolist() for k, v in pools.items()}
        self.log.write(
            "mining",
            stage=stage,
            epoch=epoch,
            frames=int(len(frames)),
            queries=int(len(pools)),
            seconds=round(time.perf_counter() - started, 2),
        )

    def _global_step(self, stage: str, queries: np.ndarray, rng: np.random.Generator) -> dict[str, float]:
        cfg = self.cfg
        p = cfg.sampling.positives
        samples = [self.sampler.sample(int(q), rng) for q in queries]
        frames = [f for s in samples for f in s.frames]
        arrays = augmented_batch(self.table, frames, cfg.augment, rng, self.model.cfg.preprocess)
        batch = {k: torch.from_numpy(v) for k, v in arrays.items()}
        b, per = len(samples), 1 + 2 * p
        if cfg.freeze_batchnorm:
            for layer in batch_norms(self.model):  # fixed affine maps (see TrainConfig.freeze_batchnorm)
                layer.eval()
        if stage == "joint":
            emb = self.model.embed(batch)
            desc = emb.descriptor
        else:
            desc = self.model.encoder.forward_batch(batch).descriptor
        desc = desc.view(b, per, -1)
        loss, parts = global_loss(desc[:, 0], desc[:, 1 : 1 + p], desc[:, 1 + p :], cfg.loss)
        parts["global"] = float(loss.detach())
        if stage == "joint":
            centres = emb.centres.view(b, per, *emb.centres.shape[1:])
            scores = self.model.rerank(centres[:, 0], centres[:, 1:])
            labels = torch.cat([torch.ones(b, p), torch.zeros(b, p)], dim=1)
            lr_loss = rerank_loss(scores, labels, cfg.rerank_loss)
            parts["rerank"] = float(lr_loss.detach())
            loss = loss + cfg.rerank_weight * lr_loss
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        self.optimizer.step()
        parts["loss"] = float(loss.detach())
        parts["frames"] = float(len(frames))
        return parts

    # ---- reranker-only steps -----------------------------------------------------------------------
    def _rerank_queries(self) -> tuple[np.ndarray, np.ndarray]:
        """(frames, queries) of the reranker stage: the training frames (or their seeded subset) and the
        queries among them with at least one GT positive and one admissible negative in them."""
        if self._rerank_split is None:
            frames = self.sampler.frames
            cap = self.cfg.stage2.max_frames
            if cap is not None and cap < len(frames):
                pick = _rng(self.cfg, "rerank", 0, 3_000_000).choice(frames, cap, replace=False)
                frames = np.sort(pick)
            queries = np.array(
                [
                    q
                    for q in self.sampler.queries
                    if np.isin(q, frames)
                    and np.isin(self.sampler.positives_of(int(q)), frames).any()
                    and np.isin(self.sampler.admissible(int(q)), frames).any()
                ],
                dtype=np.int64,
            )
            if len(queries) == 0:
                raise ValueError("the reranker stage has no query with a positive and a negative")
            self._rerank_split = (frames, queries)
        return self._rerank_split

    def _prepare_rerank(self) -> None:
        """Frozen-encoder taps of every training frame, and each query's retrieval candidates."""
        started = time.perf_counter()
        s2 = self.cfg.stage2
        frames, queries = self._rerank_queries()
        self._rerank_frames = frames
        out = embed_frames(self.model, self.table, frames, taps=True)
        row = {int(f): k for k, f in enumerate(frames)}
        sims = out.descriptor @ out.descriptor.T
        cands: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        for q in queries:
            q = int(q)
            order = frames[np.argsort(-sims[row[q]], kind="stable")]
            order = order[order != q][: s2.retrieval_top]
            pos_all = np.intersect1d(self.sampler.positives_of(q), frames)
            adm = np.intersect1d(self.sampler.admissible(q), frames)
            pos = order[np.isin(order, pos_all)]
            neg = order[np.isin(order, adm)]
            cands[q] = (pos if len(pos) else pos_all, neg if len(neg) >= s2.negatives else adm)
        self._rerank_data = (torch.from_numpy(out.tap), torch.from_numpy(out.centre_neighbours), cands)
        self.log.write(
            "rerank_candidates", seconds=round(time.perf_counter() - started, 2), queries=len(cands)
        )

    def _rerank_step(self, queries: np.ndarray, rng: np.random.Generator) -> dict[str, float]:
        assert self._rerank_data is not None
        taps, nbrs, cands = self._rerank_data
        s2 = self.cfg.stage2
        row = {int(f): k for k, f in enumerate(self._rerank_frames)}
        groups = []
        for q in queries:
            pos, neg = cands[int(q)]
            pos_pick = rng.choice(pos, size=s2.positives, replace=len(pos) < s2.positives)
            neg_pick = rng.choice(neg, size=s2.negatives, replace=len(neg) < s2.negatives)
            groups.append([row[int(q)], *(row[int(x)] for x in pos_pick), *(row[int(x)] for x in neg_pick)])
        idx = torch.tensor(groups, dtype=torch.int64)  # [B x (1 + P + N)]
        b, per = idx.shape
        centres = self.model.reranker.frame_features(taps[idx.flatten()], nbrs[idx.flatten()])
        centres = centres.view(b, per, *centres.shape[1:])
        scores = self.model.rerank(centres[:, 0], centres[:, 1:])
        labels = torch.cat([torch.ones(b, s2.positives), torch.zeros(b, s2.negatives)], dim=1)
        loss = rerank_loss(scores, labels, self.cfg.rerank_loss)
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        self.optimizer.step()
        return {"loss": float(loss.detach()), "rerank": float(loss.detach()), "frames": float(b * per)}

    # ---- the loop ----------------------------------------------------------------------------------
    def _batches(self, stage: str, epoch: int) -> Iterator[tuple[int, np.ndarray]]:
        rng = _rng(self.cfg, stage, epoch, 1_000_000)
        if stage == "rerank":
            queries = self._rerank_queries()[1]
            if self.cfg.stage2.balance_datasets:
                order = rng.choice(queries, size=len(queries), p=self._dataset_balance(queries))
            else:
                order = rng.permutation(queries)
        else:
            order = self.sampler.epoch(rng)
        batch = self.cfg.stage2.batch_size if stage == "rerank" else self.cfg.batch_size
        for i in range(self.steps_per_epoch(stage)):
            part = order[i * batch : (i + 1) * batch]
            if len(part):
                yield i, part

    def _dataset_balance(self, queries: np.ndarray) -> np.ndarray:
        """Probabilities [Q]: each dataset's total share proportional to sqrt(its query count)."""
        return sqrt_shares(
            np.array([self.table.scenes[int(self.table.scene_of[q])].dataset for q in queries])
        )

    def _enter_stage(self, stage: str) -> None:
        if stage == "rerank" and "global" in self.stages:
            best = self.out / "best_global.pt"
            if best.is_file():
                self.model.load_state_dict(read_checkpoint(best).state_dict, strict=True)
            else:
                # no validation: the last stage-1 weights, with precise statistics for the frozen encoder
                self.model.load_state_dict(
                    self._precise("global", self.state.epoch).state_dict(), strict=True
                )
        self.optimizer = self._optimizer(stage)

    def run(self, budget: _Budget) -> bool:
        """Train until done or over budget; returns True when stopped by the budget."""
        last_ckpt = time.monotonic()
        session_start = self.state.elapsed_s
        while not self.state.finished:
            stage = self.state.stage
            model_stage_train = stage != "rerank"
            self.model.train(model_stage_train)
            if stage == "rerank":
                self.model.reranker.train(True)
                if self._rerank_data is None:
                    self._prepare_rerank()
            total_steps = self.epochs(stage) * self.steps_per_epoch(stage)
            if self.state.epoch >= self.epochs(stage) or self._patience_spent():
                if self._patience_spent():
                    self.log.write("early_stop", stage=stage, total_step=self.state.total_step)
                self._next_stage()
                continue
            if budget.over(self.state.total_step):
                self._validate(stage, scheduled=False)
                self.save_last()
                return True
            if budget.stage1_over(stage):
                self._validate(stage)
                self._next_stage()
                continue
            epoch = self.state.epoch
            if stage != "rerank" and self.state.step_in_epoch == 0 and self.cfg.mining.due(epoch):
                self._mine(stage, epoch)
            bar = tqdm(
                total=self.steps_per_epoch(stage),
                initial=self.state.step_in_epoch,
                desc=f"{stage} epoch {epoch + 1}/{self.epochs(stage)}",
                disable=not self.progress,
                file=sys.stderr,
                dynamic_ncols=True,
            )
            window: list[dict[str, float]] = []
            window_start = time.perf_counter()
            for i, queries in self._batches(stage, epoch):
                if i < self.state.step_in_epoch:
                    continue
                if budget.over(self.state.total_step):
                    bar.close()
                    if window:
                        self._log_window(stage, epoch, window, time.perf_counter() - window_start)
                    self._validate(stage, scheduled=False)
                    self.save_last()
                    return True
                if budget.stage1_over(stage):
                    bar.close()
                    self._validate(stage)
                    self._next_stage()
                    break
                lr = cosine_lr(self.state.stage_step, total_steps, self.cfg.lr, self.cfg.lr_min)
                for group in self.optimizer.param_groups:
                    group["lr"] = lr
                rng = _rng(self.cfg, stage, epoch, i)
                parts = (
                    self._global_step(stage, queries, rng)
                    if stage != "rerank"
                    else self._rerank_step(queries, rng)
                )
                parts["lr"] = lr
                window.append(parts)
                self.state.step_in_epoch = i + 1
                self.state.stage_step += 1
                self.state.total_step += 1
                self.state.elapsed_s = session_start + budget.used()
                seconds = time.perf_counter() - window_start
                rate = sum(w["frames"] for w in window) / max(seconds, 1e-9)
                bar.set_postfix(loss=f"{parts['loss']:.3f}", frames_per_s=f"{rate:.1f}")
                bar.update(1)
                if len(window) >= self.cfg.log_every:
                    self._log_window(stage, epoch, window, seconds)
                    window, window_start = [], time.perf_counter()
                if time.monotonic() - last_ckpt >= self.cfg.checkpoint_minutes * 60.0:
                    self.save_last()
                    plot_curves(self.log, self.out / "loss.png")
                    last_ckpt = time.monotonic()
            else:
                bar.close()
                if window:
                    self._log_window(stage, epoch, window, time.perf_counter() - window_start)
                self.state.epoch += 1
                self.state.step_in_epoch = 0
                ve = self.cfg.val_every
                if self.state.epoch >= self.epochs(stage) or (ve > 0 and self.state.epoch % ve == 0):
                    self._validate(stage)  # an early stop is taken at the top of the loop
                self.save_last()
                last_ckpt = time.monotonic()
        return False

    def _next_stage(self) -> None:
        k = self.stages.index(self.state.stage)
        if k + 1 < len(self.stages):
            self.state = replace(
                self.state,
                stage=self.stages[k + 1],
                epoch=0,
                step_in_epoch=0,
                stage_step=0,
                pools={},
                bad_validations=0,
            )
            self.sampler.set_pools({})
            self._enter_stage(self.state.stage)
        else:
            self.state.finished = True
        self.save_last()

    def _log_window(self, stage: str, epoch: int, window: list[dict[str, float]], seconds: float) -> None:
        keys = sorted({k for w in window for k in w} - {"frames"})
        means = {k: float(np.mean([w[k] for w in window if k in w])) for k in keys}
        frames = sum(w["frames"] for w in window)
        self.log.write(
            "step",
            stage=stage,
            epoch=epoch,
            total_step=self.state.total_step,
            steps=len(window),
            frames_per_s=round(frames / max(seconds, 1e-9), 2),
            steps_per_s=round(len(window) / max(seconds, 1e-9), 4),
            elapsed_s=round(self.state.elapsed_s, 1),
            **means,
        )


def train(
    model_cfg: ModelConfig,
    cfg: TrainConfig,
    table: FrameTable,
    train_frames: np.ndarray,
    out_dir: Path,
    val: ValidationSet | DenseValidation | None = None,
    init: Path | None = None,
    resume: bool = False,
    progress: bool = True,
    metadata: dict[str, Any] | None = None,
) -> TrainResult:
    """Train a model of model_cfg on train_frames of table into out_dir (see the module docstring).

    resume: continue from out_dir/last.pt + state.pt (same configs and data). init: start from the
    weights of a checkpoint (the encoder; the reranker too when its config matches).
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    trainer = Trainer(model_cfg, cfg, table, train_frames, out_dir, val, init, progress, dict(metadata or {}))
    (out_dir / "train_config.json").write_text(
        json.dumps(
            {"train": config_to_dict(cfg), "model": config_to_dict(model_cfg), **(metadata or {})}, indent=1
        )
    )
    if resume:
        trainer.resume()
    else:
        trainer.log.write(
            "start",
            recipe=cfg.recipe,
            queries=int(len(trainer.sampler.queries)),
            train_frames=int(len(train_frames)),
            steps_per_epoch={s: trainer.steps_per_epoch(s) for s in trainer.stages},
        )
        if trainer.stages[0] == "rerank":
            trainer._enter_stage("rerank")
        if init is not None:
            # The starting point of the validation curve (the --init model's figures before any step),
            # and the figure the first stage must beat: best.pt stays the init model when training never
            # does better. (From a random init there is nothing worth keeping.)
            trainer._validate(trainer.stages[0])
    budget = _Budget(cfg)
    stopped = trainer.run(budget)
    if not stopped:
        trainer.save_last()
    best = out_dir / "best.pt"
    if not best.is_file():
        save_checkpoint(best, trainer._usable(trainer.state.stage), trainer._meta({"val": None}))
    trainer.log.write(
        "end",
        stopped_by_budget=stopped,
        total_step=trainer.state.total_step,
        elapsed_s=round(trainer.state.elapsed_s, 1),
    )
    plot_curves(trainer.log, out_dir / "loss.png")
    return TrainResult(out_dir, trainer.state, stopped, out_dir / "last.pt", best)
