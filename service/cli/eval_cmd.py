"""``placerec eval``: Recall@K of a checkpoint (default: the shipped model/weights/cpu) on a dataset's
test split, global retrieval vs reranked, beside the geometric and attention baselines.

torch and the evaluation package are imported inside the command. Bad input exits with code 2.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Annotated

import typer

#: The shipped checkpoint (written by `placerec export --checkpoint CKPT --out model/weights/cpu`).
DEFAULT_CHECKPOINT = Path(__file__).resolve().parents[2] / "model" / "weights" / "cpu" / "checkpoint.pt"


def _fail(error: Exception) -> typer.Exit:
    typer.echo(f"error: {error}", err=True)
    return typer.Exit(code=2)


def evaluate(
    data: Annotated[
        list[Path],
        typer.Option("--data", help="Dataset folder whose --split scenes are queried (repeatable)."),
    ],
    checkpoint: Annotated[
        Path, typer.Option(help="Checkpoint (default: the shipped model/weights/cpu).")
    ] = DEFAULT_CHECKPOINT,
    split: Annotated[str, typer.Option(help="Split of --data that is evaluated.")] = "test",
    distractors: Annotated[
        list[Path] | None,
        typer.Option(
            help="Dataset folder whose --distractor-split database frames join the database (repeatable)."
        ),
    ] = None,
    distractor_split: Annotated[str, typer.Option(help="Split of the distractor folders.")] = "test",
    out: Annotated[
        Path, typer.Option(help="Report folder (report.json, recall.png, predictions.npz).")
    ] = Path("eval"),
    max_k: Annotated[int, typer.Option(min=1, help="Recall@1..K.")] = 20,
    rerank_top: Annotated[int, typer.Option(min=1, help="Global candidates reranked.")] = 20,
    database: Annotated[
        str,
        typer.Option(
            help="dominating (spec: the scenes' dominating sets) or all (every keyframe, leave one out)."
        ),
    ] = "dominating",
    max_queries: Annotated[
        int | None,
        typer.Option(min=1, help="Score a seeded random subset of this many queries (all methods)."),
    ] = None,
    geometric: Annotated[bool, typer.Option(help="Run the FPFH + RANSAC + Kabsch baseline.")] = True,
    attention: Annotated[
        Path | None, typer.Option(help="Checkpoint of the attention ablation on the same encoder (baseline).")
    ] = None,
    cache_dir: Annotated[
        Path | None, typer.Option(help="Pyramid cache root (default <dataset>/cache).")
    ] = None,
    threads: Annotated[int, typer.Option(min=0, help="torch threads (0: torch's default).")] = 0,
) -> None:
    """Evaluate: export predictions, then Recall@K (strict and loose GT), chance, timings, plot."""
    from model.checkpoint import CheckpointError, read_checkpoint
    from model.config_json import config_to_dict
    from model.evaluation.evaluate import EvalConfig
    from model.evaluation.evaluate import evaluate as run_eval
    from model.evaluation.report import write_report
    from model.training.frame_table import DatasetError, DatasetSelection, FrameTable
    from model.training.threads import host_info, set_threads

    set_threads(threads)
    try:
        started = time.perf_counter()
        ckpt = read_checkpoint(checkpoint)
        model = ckpt.build()
        others = {}
        if attention is not None:
            other = read_checkpoint(attention)
            if other.config.encoder != ckpt.config.encoder:
                raise ValueError(f"{attention}: its encoder config differs from {checkpoint}'s")
            others["attention"] = other.build()
        selections = [DatasetSelection(Path(d), (split,), "query") for d in data]
        selections += [
            DatasetSelection(Path(d), (distractor_split,), "distractor") for d in distractors or []
        ]
        table = FrameTable.load(selections, ckpt.config.preprocess.pyramid, cache_dir)
        query_scenes = [k for k, s in enumerate(table.scenes) if s.role == "query"]
        database_scenes = list(range(len(table.scenes)))
        cfg = EvalConfig(
            max_k=max_k,
            rerank_top=rerank_top,
            database=database,
            max_queries=max_queries,
            geometric=geometric,
        )
        report = run_eval(cfg, model, table, query_scenes, database_scenes, out, ckpt.fingerprint, others)
        thresholds = {}
        for d in data:
            manifest = Path(d) / "dataset.json"
            if manifest.is_file():
                thresholds[str(Path(d).resolve())] = json.loads(manifest.read_text()).get("thresholds")
        report["config"] = {
            "checkpoint": str(Path(checkpoint).resolve()),
            "fingerprint": ckpt.fingerprint,
            "model": config_to_dict(ckpt.config),
            "checkpoint_metadata": ckpt.metadata,
            "attention_checkpoint": str(attention.resolve()) if attention else None,
            "data": [str(Path(d).resolve()) for d in data],
            "split": split,
            "distractors": [str(Path(d).resolve()) for d in distractors or []],
            "distractor_split": distractor_split,
            "eval": config_to_dict(cfg),
            "dataset_thresholds": thresholds,
            "gt": {
                "strict": "database frames with coverage > T_p (the query's positives)",
                "loose": "same-scene database frames with coverage > T_n (not a negative), not the query",
            },
            "host": host_info(),
        }
        report["timings"]["total_s"] = round(time.perf_counter() - started, 2)
        json_path, png = write_report(report, out)
    except (DatasetError, CheckpointError, ValueError, KeyError, FileNotFoundError) as error:
        raise _fail(error) from None
    res = report["results"]["strict"]
    line = ", ".join(
        f"{name} R@1 {values[0]:.3f}" for name, values in res.items() if isinstance(values, list) and values
    )
    typer.echo(
        f"{report['protocol']['queries']} queries, {report['protocol']['database']} database frames; "
        f"strict GT: {line}"
    )
    typer.echo(f"wrote {json_path} and {png}")
