"""``placerec eval``: Recall@K of a checkpoint (default: the shipped model's) on a dataset's
test split, global retrieval vs reranked, beside the geometric and attention baselines.

torch and the evaluation package are imported inside the command. Bad input exits with code 2.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer

from service.cli.ranking_options import GlobalWeight, ranking_config
from service.settings import shipped_model_dir

if TYPE_CHECKING:
    from model.ranking import RankingConfig

#: The shipped model's checkpoint (model/weights/<service.settings.SHIPPED_MODEL>/checkpoint.pt).
DEFAULT_CHECKPOINT = shipped_model_dir() / "checkpoint.pt"


def _fail(error: Exception) -> typer.Exit:
    typer.echo(f"error: {error}", err=True)
    return typer.Exit(code=2)


def _evaluate_served(
    scenes: list[str],
    negatives: list[str],
    model_dir: Path | None,
    calibrate_on: list[str],
    out: Path,
    write_calibration: bool,
    map_every: int,
    query_offset: int,
    query_every: int,
) -> None:
    import shlex
    import sys

    from model.data.errors import DatasetFormatError, UnknownSourceError
    from model.localization import LocalizationFormatError
    from service.reloc_eval import Protocol, SceneSpec, SceneSpecError, evaluate_relocalization, report_table
    from service.runtime import ModelLoadError
    from service.settings import shipped_model_dir

    try:
        specs = [SceneSpec.parse(s) for s in scenes]
        negs = [SceneSpec.parse_source(n) for n in negatives]
        proto = Protocol(map_every=map_every, query_offset=query_offset, query_every=query_every)
        report = evaluate_relocalization(
            Path(model_dir) if model_dir else shipped_model_dir(),
            specs,
            out,
            calibrate_on=calibrate_on,
            negatives=negs,
            proto=proto,
            write_calibration=write_calibration,
            command="placerec " + " ".join(shlex.quote(a) for a in sys.argv[1:]),
            progress=lambda line: typer.echo(line, err=True),
        )
    except (
        SceneSpecError,
        UnknownSourceError,
        DatasetFormatError,
        FileNotFoundError,
        NotADirectoryError,
        LocalizationFormatError,
        ModelLoadError,
    ) as error:
        raise _fail(error) from None
    typer.echo(report_table(report))
    typer.echo(f"wrote {out / 'report.json'}")


def _evaluate_retrieval(
    scenes: list[str],
    model_dir: Path | None,
    choose_on: list[str],
    write: bool,
    out: Path,
    protocol: str,
    distractors: int,
) -> None:
    import shlex
    import sys

    from model.data.errors import DatasetFormatError, UnknownSourceError
    from service.reloc_eval import SceneSpec, SceneSpecError
    from service.retrieval_eval import DatabaseProtocol, DenseProtocol, evaluate_retrieval, report_table
    from service.runtime import ModelLoadError
    from service.settings import shipped_model_dir

    try:
        if protocol not in ("dense", "database"):
            raise SceneSpecError(f"--protocol must be 'dense' or 'database', got {protocol!r}")
        report = evaluate_retrieval(
            Path(model_dir) if model_dir else shipped_model_dir(),
            [SceneSpec.parse(s) for s in scenes],
            out,
            choose_on=choose_on,
            write=write,
            proto=DatabaseProtocol(distractors=distractors) if protocol == "database" else DenseProtocol(),
            command="placerec " + " ".join(shlex.quote(a) for a in sys.argv[1:]),
            progress=lambda line: typer.echo(line, err=True),
        )
    except (
        SceneSpecError,
        UnknownSourceError,
        DatasetFormatError,
        FileNotFoundError,
        NotADirectoryError,
        ModelLoadError,
    ) as error:
        raise _fail(error) from None
    typer.echo(report_table(report))
    if report["choice"]:
        typer.echo(f"ranking chosen on {', '.join(choose_on)}: {report['choice']['order']}")
    typer.echo(f"wrote {out / 'report.json'}")


def evaluate(
    data: Annotated[
        list[Path] | None,
        typer.Option("--data", help="Dataset folder whose --split scenes are queried (repeatable)."),
    ] = None,
    checkpoint: Annotated[
        Path, typer.Option(help="Checkpoint (default: the shipped model's).")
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
    pose: Annotated[
        bool,
        typer.Option(
            "--pose",
            help="Relocalization instead of recall: pose errors per --data map, each map queried by the "
            "others' frames as out-of-map queries (pose_report.json, pose_cdf.png, rejection.png).",
        ),
    ] = False,
    calibrate_on: Annotated[
        list[Path] | None,
        typer.Option(
            help="With --pose: a --data map the rejection is calibrated on (repeatable; default: the "
            "first); the other maps are held out."
        ),
    ] = None,
    ranking: Annotated[
        str,
        typer.Option(
            help="With --pose: how candidates are ordered before the pose step, 'local' (reranker score) or "
            "'fused' (as `placerec export --ranking`). Recall reports always show both."
        ),
    ] = "local",
    global_weight: GlobalWeight = 0.5,
    scene: Annotated[
        list[str] | None,
        typer.Option(
            help="With --pose: relocalization of the served pipeline (exported model, no torch) on a real "
            "sequence, NAME=SOURCE:PATH (map every --map-every-th frame, queries --query-offset later) or "
            "NAME=SOURCE:MAP_PATH+SOURCE:QUERY_PATH (repeatable; see service/reloc_eval.py). "
            "--calibrate-on then names scenes."
        ),
    ] = None,
    negatives: Annotated[
        list[str] | None,
        typer.Option(help="With --scene: SOURCE:PATH of another place, queried as out-of-map (repeatable)."),
    ] = None,
    model_dir: Annotated[
        Path | None, typer.Option(help="With --scene: the exported model folder (default: the shipped one).")
    ] = None,
    write_calibration: Annotated[
        bool,
        typer.Option(
            help="With --scene and --calibrate-on: write the operating point into the model folder."
        ),
    ] = False,
    map_every: Annotated[int, typer.Option(min=2, help="With --scene: map every N-th frame.")] = 6,
    query_offset: Annotated[int, typer.Option(min=1, help="With --scene: queries N frames after each.")] = 3,
    query_every: Annotated[
        int, typer.Option(min=1, help="With --scene: every N-th frame of a separate query sequence.")
    ] = 1,
    retrieval: Annotated[
        bool,
        typer.Option(
            "--retrieval",
            help="With --scene: Recall@K of the served pipeline on a dense map (every 3rd frame of the "
            "first 60 % of the sequence; every 4th later frame a query; see service/retrieval_eval.py).",
        ),
    ] = False,
    choose_ranking_on: Annotated[
        list[str] | None,
        typer.Option(
            help="With --retrieval: a --scene (validation) on which the served order is chosen "
            "(repeatable): the best R@1 among orders never below global retrieval there."
        ),
    ] = None,
    write_ranking: Annotated[
        bool,
        typer.Option(help="With --choose-ranking-on: write the chosen order into the model folder."),
    ] = False,
    protocol: Annotated[
        str,
        typer.Option(
            help="With --retrieval: 'dense' (the map a service holds) or 'database' (the dataset protocol, "
            "served: keyframes, a dominating set as the map, the other keyframes as queries, with "
            "--procedural-distractors scenes' database frames in every map)."
        ),
    ] = "dense",
    procedural_distractors: Annotated[
        int,
        typer.Option(min=0, help="With --protocol database: procedural scenes whose frames join every map."),
    ] = 4,
) -> None:
    """Evaluate: export predictions, then Recall@K (strict and loose GT), chance, timings, plot."""
    if scene and retrieval:
        if pose:
            raise _fail(ValueError("--retrieval and --pose are two evaluations: give one"))
        _evaluate_retrieval(
            scene,
            model_dir,
            [str(c) for c in choose_ranking_on or []],
            write_ranking,
            out,
            protocol,
            procedural_distractors,
        )
        return
    if scene:
        if not pose:
            raise _fail(ValueError("--scene needs --pose (relocalization) or --retrieval (recall)"))
        _evaluate_served(
            scene,
            negatives or [],
            model_dir,
            [str(c) for c in calibrate_on or []],
            out,
            write_calibration,
            map_every,
            query_offset,
            query_every,
        )
        return
    if not data:
        raise _fail(ValueError("give --data (a dataset folder), or --pose with --scene"))
    from model.checkpoint import CheckpointError, read_checkpoint
    from model.config_json import config_to_dict
    from model.evaluation.evaluate import EvalConfig
    from model.evaluation.evaluate import evaluate as run_eval
    from model.evaluation.report import write_report
    from model.training.frame_table import DatasetError, DatasetSelection, FrameTable
    from model.training.threads import host_info, set_threads

    set_threads(threads)
    order = ranking_config(ranking, global_weight)
    fused = ranking_config("fused", global_weight)
    if pose:
        _evaluate_poses(data, checkpoint, split, out, rerank_top, max_queries, cache_dir, calibrate_on, order)
        return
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
            fused=fused,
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


def _evaluate_poses(
    data: list[Path],
    checkpoint: Path,
    split: str,
    out: Path,
    rerank_top: int,
    max_queries: int | None,
    cache_dir: Path | None,
    calibrate_on: list[Path] | None,
    ranking: RankingConfig,
) -> None:
    """placerec eval --pose (model/evaluation/pose_eval.py)."""
    from model.checkpoint import CheckpointError, read_checkpoint
    from model.config_json import config_to_dict
    from model.evaluation.pose_eval import PoseEvalConfig, evaluate_poses, write_pose_report
    from model.training.frame_table import DatasetError, DatasetSelection, FrameTable
    from model.training.threads import host_info

    try:
        ckpt = read_checkpoint(checkpoint)
        model = ckpt.build()
        roots = [Path(d).resolve() for d in data]
        table = FrameTable.load(
            [DatasetSelection(r, (split,), "query") for r in roots], ckpt.config.preprocess.pyramid, cache_dir
        )
        maps = {r.name: [k for k, s in enumerate(table.scenes) if s.dataset == r.name] for r in roots}
        cfg = PoseEvalConfig(
            rerank_top=rerank_top, max_queries=max_queries if max_queries else 60, ranking=ranking
        )
        calib = [Path(c).resolve().name for c in calibrate_on] if calibrate_on else [roots[0].name]
        report = evaluate_poses(cfg, model, table, maps, {r.name: r for r in roots}, out, calib)
        report["config"] = {
            "checkpoint": str(Path(checkpoint).resolve()),
            "fingerprint": ckpt.fingerprint,
            "data": [str(r) for r in roots],
            "split": split,
            "pose_eval": config_to_dict(cfg),
            "host": host_info(),
        }
        json_path, pngs = write_pose_report(report, out)
    except (DatasetError, CheckpointError, ValueError, KeyError, FileNotFoundError) as error:
        raise _fail(error) from None
    for name, block in report["pose"].items():
        line = ", ".join(
            f"{kind} median {block[kind]['median_translation_m'] * 100:.1f} cm / "
            f"{block[kind]['median_rotation_deg']:.1f} deg, 5cm/5deg {block[kind]['within_5cm_5deg']:.2f}"
            for kind in ("top", "consensus", "oracle")
        )
        typer.echo(f"{name}: {line}")
    rej = report.get("rejection")
    if rej and "held_out_point" in rej:
        p = rej["held_out_point"]
        typer.echo(
            f"rejection (calibrated on {rej['calibrated_on']}): held-out precision {p['precision']:.3f}, "
            f"recall {p['recall']:.3f}, out-of-map rejected {p['out_of_map_rejected']:.3f}"
        )
    typer.echo(f"wrote {json_path} and {', '.join(str(p) for p in pngs)}")
