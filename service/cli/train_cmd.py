"""``placerec train``: train a CSCPR model on datasets built by ``placerec dataset build``.

torch and the training package are imported inside the command, so ``placerec --help`` and the serving
commands never load them. Bad input exits with code 2 and a one-line message.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer

if TYPE_CHECKING:
    from model.training.augment import AugmentConfig


def _fail(error: Exception) -> typer.Exit:
    typer.echo(f"error: {error}", err=True)
    return typer.Exit(code=2)


def _dense_spec(value: str) -> tuple[str, str, Path]:
    """NAME=SOURCE:PATH -> (name, reader, path)."""
    name, sep, rest = value.partition("=")
    kind, colon, path = rest.partition(":")
    if not sep or not colon or not name or not kind or not path:
        raise ValueError(
            f"--dense-val takes NAME=SOURCE:PATH (e.g. rpy=tum:../shared/data/tum/...), got {value!r}"
        )
    return name.strip(), kind.strip(), Path(path)


def _augment_config(
    enabled: bool, real: bool | None, share: float | None, resumed: Path | None
) -> AugmentConfig:
    """The run's AugmentConfig: the rigid + colour path as --augment says; the point-set fields from
    --real-augment / --point-set-share, else from the resumed run's train_config.json (so a resumed run
    keeps them), else off."""
    from dataclasses import fields, replace

    from model.config_json import config_from_dict
    from model.training.augment import LIGHT_FIELDS, REAL_FRAMES, AugmentConfig

    base = AugmentConfig()
    recorded = resumed / "train_config.json" if resumed is not None else None
    if real:
        base = REAL_FRAMES
    elif real is None and recorded is not None and recorded.is_file():
        stored = json.loads(recorded.read_text())["train"].get("augment")
        if stored is not None:
            base = config_from_dict(AugmentConfig, stored, f"{recorded}: train.augment")
    point_set = {f.name: getattr(base, f.name) for f in fields(AugmentConfig) if f.name not in LIGHT_FIELDS}
    if share is not None:
        point_set["point_set_share"] = share
    cfg = replace(AugmentConfig(enabled=enabled), **point_set)
    if share is not None and not replace(cfg, enabled=True).changes_point_set:
        raise ValueError(
            "--point-set-share needs point-set augmentation (--real-augment, or a resumed run with it)"
        )
    return cfg


def train_curve(
    run_dir: Annotated[Path, typer.Argument(help="A run folder (its log.jsonl).")],
    out: Annotated[Path | None, typer.Option(help="PNG to write (default RUN_DIR/val_curve.png).")] = None,
) -> None:
    """Plot a run's dense validation Recall@1 against training time, global and reranked (from log.jsonl)."""
    from model.training.run_log import RunLog, plot_validation_curve

    log = RunLog(run_dir / "log.jsonl")
    if not log.path.is_file():
        raise _fail(FileNotFoundError(f"{log.path} not found"))
    target = out or run_dir / "val_curve.png"
    if plot_validation_curve(log, target) is None:
        raise _fail(ValueError(f"{log.path} holds no dense validation (train with --dense-val)"))
    typer.echo(str(target))


def train(
    data: Annotated[
        list[Path] | None,
        typer.Option("--data", help="Dataset folder whose train split is trained on (repeatable)."),
    ] = None,
    data_all: Annotated[
        list[Path] | None,
        typer.Option("--data-all", help="Dataset folder trained on whole: every split (repeatable)."),
    ] = None,
    val: Annotated[
        list[Path] | None,
        typer.Option(help="Dataset folder for validation recall (repeatable; default: the --data folders)."),
    ] = None,
    val_split: Annotated[str, typer.Option(help="Split of the validation folders (val or test).")] = "val",
    val_queries: Annotated[
        int | None, typer.Option(min=1, help="Validate on this many random queries (default: all).")
    ] = None,
    variant: Annotated[str, typer.Option(help="Model variant (model.variants).")] = "cpu",
    out: Annotated[Path, typer.Option(help="Run folder (checkpoints, log.jsonl, loss.png).")] = Path("run"),
    recipe: Annotated[
        str, typer.Option(help="joint (paper), two_stage (authors' README) or reranker.")
    ] = "joint",
    epochs: Annotated[int, typer.Option(min=0, help="Global / joint epochs.")] = 10,
    rerank_epochs: Annotated[int, typer.Option(min=0, help="Reranker epochs (two_stage, reranker).")] = 4,
    rerank_share: Annotated[
        float, typer.Option(help="two_stage: share of --max-minutes kept for the reranker stage.")
    ] = 0.2,
    batch_size: Annotated[int, typer.Option(min=1, help="Samples (1 + 3 + 3 frames) per step.")] = 2,
    rerank_batch_size: Annotated[int, typer.Option(min=1, help="Queries per reranker-stage step.")] = 4,
    max_minutes: Annotated[
        float | None, typer.Option(help="Wall-clock budget; stops with a checkpoint.")
    ] = None,
    seed: Annotated[int, typer.Option(help="Seeds model init, sampling and augmentation.")] = 0,
    lr: Annotated[float, typer.Option(help="Initial learning rate (cosine to --lr-min).")] = 1e-4,
    lr_min: Annotated[float, typer.Option(help="Final learning rate.")] = 1e-7,
    freeze_batchnorm: Annotated[
        bool, typer.Option(help="Keep BatchNorm layers as fixed affine maps (eval mode) while training.")
    ] = False,
    min_positives: Annotated[
        int,
        typer.Option(min=1, help="Queries need this many positives (fewer than 3 are drawn with repeats)."),
    ] = 3,
    queries_per_epoch: Annotated[
        int | None, typer.Option(min=1, help="Queries drawn per epoch (default: all).")
    ] = None,
    mining_frames: Annotated[
        int | None, typer.Option(min=1, help="Mine among this many random training frames (default: all).")
    ] = None,
    rerank_frames: Annotated[
        int | None,
        typer.Option(min=2, help="Reranker stage on this many random training frames (default: all)."),
    ] = None,
    rerank_balance: Annotated[
        bool,
        typer.Option(help="Reranker stage: each dataset's share of the queries grows as sqrt(its size)."),
    ] = False,
    mining_every: Annotated[
        int, typer.Option(min=0, help="Mine hard negatives every N epochs (0: never).")
    ] = 2,
    mining_start: Annotated[int, typer.Option(min=0, help="First epoch that mines.")] = 1,
    rerank_loss: Annotated[
        str, typer.Option(help="bce (paper), softmax_ce (authors' code) or listwise (softmax over logits).")
    ] = "bce",
    augment: Annotated[bool, typer.Option(help="Rotation and colour augmentation.")] = True,
    real_augment: Annotated[
        bool | None,
        typer.Option(
            "--real-augment/--no-real-augment",
            help="Point-set augmentation of real frames (viewpoint, crop, dropout, depth noise, colour; "
            "experiments/data_realism's values). Default: off, or what a --resume'd run recorded.",
        ),
    ] = None,
    point_set_share: Annotated[
        float | None,
        typer.Option(
            min=0.0,
            max=1.0,
            help="Share of frames given the point-set augmentation (default 0.3 with --real-augment, or "
            "what a --resume'd run recorded).",
        ),
    ] = None,
    val_every: Annotated[int, typer.Option(min=0, help="Epochs between validation recalls.")] = 1,
    dense_val: Annotated[
        list[str] | None,
        typer.Option(
            help="Validate on a dense map of a real sequence: NAME=SOURCE:PATH (repeatable; the map is its "
            "first 60 %, the queries its later frames; replaces --val)."
        ),
    ] = None,
    dense_select: Annotated[
        str | None,
        typer.Option(
            help="The --dense-val scene that picks best.pt and drives --patience (default: the first)."
        ),
    ] = None,
    patience: Annotated[
        int,
        typer.Option(min=0, help="Early stopping: end a stage after N validations without gain (0: off)."),
    ] = 0,
    min_delta: Annotated[float, typer.Option(min=0.0, help="The gain --patience counts as one.")] = 0.0,
    init: Annotated[Path | None, typer.Option(help="Start from this checkpoint's weights.")] = None,
    resume: Annotated[bool, typer.Option(help="Continue the run in --out from last.pt.")] = False,
    cache_dir: Annotated[
        Path | None, typer.Option(help="Pyramid cache root (default <dataset>/cache).")
    ] = None,
    threads: Annotated[int, typer.Option(min=0, help="torch threads (0: torch's default).")] = 0,
    progress: Annotated[bool, typer.Option(help="Progress bar.")] = True,
) -> None:
    """Train a model: global loss + reranking loss, hard-negative mining, cosine LR, checkpoints."""
    from dataclasses import replace

    import numpy as np

    from model.data.build.config import SPLITS
    from model.training.config import RerankStageConfig, TrainConfig
    from model.training.frame_table import DatasetError, DatasetSelection, FrameTable
    from model.training.losses import RERANK_LOSSES
    from model.training.mining import MiningConfig
    from model.training.sampling import SamplingConfig
    from model.training.threads import set_threads
    from model.training.trainer import train as run_training
    from model.training.validation import DenseScene, DenseValidation, ValidationSet
    from model.variants import get_variant

    set_threads(threads)
    try:
        model_cfg = get_variant(variant)
        cfg = TrainConfig(
            recipe=recipe,  # type: ignore[arg-type]
            epochs=epochs,
            batch_size=batch_size,
            lr=lr,
            freeze_batchnorm=freeze_batchnorm,
            lr_min=lr_min,
            seed=seed,
            max_minutes=max_minutes,
            rerank_loss=rerank_loss,  # type: ignore[arg-type]
            val_every=val_every,
            patience=patience,
            min_delta=min_delta,
            sampling=SamplingConfig(min_positives=min_positives, queries_per_epoch=queries_per_epoch),
            mining=MiningConfig(every=mining_every, start=mining_start, max_frames=mining_frames),
            augment=_augment_config(augment, real_augment, point_set_share, out if resume else None),
            stage2=RerankStageConfig(
                epochs=rerank_epochs,
                batch_size=rerank_batch_size,
                share=rerank_share,
                max_frames=rerank_frames,
                balance_datasets=rerank_balance,
            ),
        )
        if rerank_loss not in RERANK_LOSSES:
            raise ValueError(f"--rerank-loss must be one of {', '.join(RERANK_LOSSES)}, got {rerank_loss!r}")
        selections = [DatasetSelection(Path(d), ("train",), "train") for d in data or []]
        selections += [DatasetSelection(Path(d), SPLITS, "train") for d in data_all or []]
        if not selections:
            raise ValueError("give at least one --data or --data-all dataset folder")
        if resume and not (out / "last.pt").is_file():
            raise ValueError(f"--resume: {out}/last.pt not found")
        started = time.perf_counter()
        table = FrameTable.load(selections, model_cfg.preprocess.pyramid, cache_dir)
        val_set: ValidationSet | DenseValidation | None = None
        val_dirs = list(val) if val is not None else [Path(d) for d in data or []]
        val_sel = []
        for d in val_dirs if not dense_val else []:
            splits = (
                json.loads((Path(d) / "splits.json").read_text())
                if (Path(d) / "splits.json").is_file()
                else {}
            )
            if splits.get(val_split):
                val_sel.append(DatasetSelection(Path(d), (val_split,), "val"))
        if val_sel:
            val_set = ValidationSet.of(
                FrameTable.load(val_sel, model_cfg.preprocess.pyramid, cache_dir), val_queries, seed
            )
        dense_specs = [_dense_spec(v) for v in dense_val or []]
        if dense_specs:
            val_set = DenseValidation(
                tuple(
                    DenseScene.build(
                        name, kind, path, model_cfg.preprocess, cache_dir=out / "dense_val_cache"
                    )
                    for name, kind, path in dense_specs
                ),
                select=dense_select or dense_specs[0][0],
            )
        elif dense_select:
            raise ValueError("--dense-select needs --dense-val")
        queries = (
            sum(len(s.inputs) - s.map_count for s in val_set.scenes)
            if isinstance(val_set, DenseValidation)
            else len(val_set.protocol.queries)
            if val_set
            else 0
        )
        typer.echo(
            f"train: {len(table)} frames in {len(table.scenes)} scenes; "
            f"val: {queries} queries; "
            f"data loaded in {time.perf_counter() - started:.1f} s",
            err=True,
        )
        metadata = {
            "data": [{"root": str(s.root.resolve()), "splits": list(s.splits)} for s in selections],
            "val": [{"root": str(s.root.resolve()), "splits": list(s.splits)} for s in val_sel],
            "dense_val": [
                {"name": n, "source": k, "path": str(Path(p).resolve())} for n, k, p in dense_specs
            ],
            "variant": variant,
        }
        result = run_training(
            model_cfg,
            replace(cfg),
            table,
            np.arange(len(table), dtype=np.int64),
            out,
            val=val_set,
            init=init,
            resume=resume,
            progress=progress,
            metadata=metadata,
        )
    except (DatasetError, ValueError, KeyError, FileNotFoundError) as error:
        raise _fail(error) from None
    state = result.state
    typer.echo(
        f"{'stopped by the budget' if result.stopped_by_budget else 'finished'}: stage {state.stage}, "
        f"epoch {state.epoch}, {state.total_step} steps, {state.elapsed_s / 60:.1f} min; "
        f"last {result.last}, best {result.best}"
    )
