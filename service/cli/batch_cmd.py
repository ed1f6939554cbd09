"""``placerec batch``: localize frame files, a Parquet query table or a dataset folder over gRPC.

    placerec batch --url 127.0.0.1:50051 --map office queries.jsonl --out results.jsonl
    placerec batch --url 127.0.0.1:50051 --map office queries.parquet --out results.jsonl
    placerec batch --url 127.0.0.1:50051 --map office --source tum data/rgbd_dataset_freiburg1_rpy \\
        --stride 10 --out results.jsonl --json

Queries stream over ``LocalizeStream`` (bidirectional: frames are read, encoded and sent while earlier
answers come back). The output is JSON lines, one per query in input order:

    {"index": 0, "frame_id": "depth/1305031102.160407.png", "known_pose": [...16] | null,
     "status": "LOCALIZED", "matches": [{"frame_id", "score", "global_score", "pose", "overlap"}], "pose": [...] | null,
     "pose_confidence", "inliers", "pose_candidate", "reasons": [...], "map_version", "timing_ms": {...},
     "evidence": {"method", "candidate", "candidates_verified", "matches", "inliers", "inlier_ratio",
                  "icp_fitness", "icp_rmse", "agreeing", "note"} | null}
    {"index": 1, "frame_id": "...", "known_pose": ..., "error": {"code": "INVALID_ARGUMENT", "message", "field"}}

(``known_pose`` is the input's own pose of the query, where it has one, for scoring; it is never sent.)
A progress bar runs on stderr; the end prints a throughput summary (``--json``: as one JSON object on
stdout).

Exit codes: 0 every query answered (LOCALIZED or NOT_LOCALIZED); 1 some queries failed (their lines
carry ``error``); 2 bad arguments or unreadable input; 3 the server could not be used (unreachable,
unknown map, authentication, deadline) — the gRPC status code is printed.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path
from typing import Annotated, Any

import typer

EXIT_OK, EXIT_ITEM_ERRORS, EXIT_BAD_INPUT, EXIT_SERVER = 0, 1, 2, 3


def _percentile(values: list[float], q: float) -> float | None:
    if not values:
        return None
    ordered = sorted(values)
    return round(ordered[min(len(ordered) - 1, int(round(q / 100.0 * (len(ordered) - 1))))], 2)


def _fail(message: str, exit_code: int, as_json: bool, **extra: Any) -> None:
    if as_json:
        typer.echo(json.dumps({"ok": False, "error": message, "exit_code": exit_code, **extra}))
    else:
        typer.echo(f"error: {message}", err=True)
    raise typer.Exit(exit_code)


def _batch_on_ray(
    path,
    map_id,
    out,
    source,
    stride,
    limit,
    top_n,
    top_k,
    rerank,
    pose,
    as_json,
    progress,
    store,
    model_dir,
    actors,
    address,
    num_cpus,
) -> None:
    """`--engine ray` (service.cluster.batch_engine): same inputs, output lines and exit codes 0-2."""
    try:
        from service.cluster.batch_engine import BatchEngineError, BatchJob, PipelineConfig, run_job
        from service.cluster.ray_session import RaySessionConfig
    except ImportError as exc:
        _fail(f"{exc} (--engine ray needs the `cluster` extra)", EXIT_BAD_INPUT, as_json)
    from service.cli.batch_inputs import BatchInputError
    from service.errors import ServiceError
    from service.settings import Settings

    overrides = {"store": store, "model_dir": model_dir}
    # One worker thread per actor (Ray runs the actors in parallel); the map version stays the one opened.
    settings = Settings(
        **{k: v for k, v in overrides.items() if v is not None}, worker_threads=1, refresh_interval_s=0
    )
    job = BatchJob(map_id, str(path), source, stride, limit, top_n, top_k, rerank, pose)
    try:
        summary = run_job(
            settings, job, PipelineConfig(actors=actors), RaySessionConfig(address, num_cpus), out, progress
        )
    except (BatchInputError, ServiceError) as exc:
        _fail(str(exc), EXIT_BAD_INPUT, as_json)
    except BatchEngineError as exc:  # lines written so far stay; a rerun resumes after them
        _fail(f"the Ray job failed: {exc}", EXIT_SERVER, as_json)
    if as_json:
        typer.echo(json.dumps(summary))
    else:
        typer.echo(
            f"{summary['answered']} new of {summary['queries']} queries in {summary['seconds']} s "
            f"({summary['queries_per_s']} q/s, {summary['resumed_after']} kept from an earlier run): "
            f"{summary['localized']} localized, {summary['not_localized']} not localized, "
            f"{summary['errors']} errors -> {out}"
        )
    raise typer.Exit(summary["exit_code"])


def batch(
    path: Annotated[
        Path,
        typer.Argument(
            help="A .json/.jsonl frame file or a folder of them, a .parquet query table or a folder of "
            "them, or (with --source) a dataset folder."
        ),
    ],
    map_id: Annotated[str, typer.Option("--map", help="Map to localize in.")],
    out: Annotated[
        Path, typer.Option("--out", help="JSON-lines file of results (one per query, input order).")
    ],
    url: Annotated[
        str, typer.Option("--url", envvar="PLACEREC_GRPC_URL", help="gRPC server HOST:PORT.")
    ] = "127.0.0.1:50051",
    source: Annotated[
        str | None, typer.Option(help="Dataset layout of PATH: tum, 7scenes, redwood, scannet or arkit.")
    ] = None,
    stride: Annotated[int, typer.Option(min=1, help="With --source: every stride-th frame.")] = 1,
    limit: Annotated[
        int | None, typer.Option(min=0, help="With --source: at most this many queries.")
    ] = None,
    top_n: Annotated[int, typer.Option(min=0, help="Retrieval candidates (0: the server's default).")] = 0,
    top_k: Annotated[int, typer.Option(min=0, help="Matches per query (0: the server's default).")] = 0,
    rerank: Annotated[bool, typer.Option("--rerank/--no-rerank", help="Rerank candidates with CSCC.")] = True,
    pose: Annotated[bool, typer.Option("--pose/--no-pose", help="Estimate each query's pose.")] = True,
    api_key: Annotated[str | None, typer.Option(envvar="PLACEREC_API_KEY", help="API key (Bearer).")] = None,
    timeout: Annotated[
        float | None, typer.Option(min=0.0, help="Deadline of the whole batch, seconds.")
    ] = None,
    progress: Annotated[
        bool, typer.Option("--progress/--no-progress", help="Progress bar on stderr.")
    ] = True,
    as_json: Annotated[bool, typer.Option("--json", help="Print the summary as one JSON object.")] = False,
    engine: Annotated[
        str, typer.Option(help="plain (a server, over gRPC) or ray (a Ray Data job on --store; resumable).")
    ] = "plain",
    store: Annotated[
        Path | None, typer.Option(help="--engine ray: the map store folder [PLACEREC_STORE].")
    ] = None,
    model_dir: Annotated[
        Path | None, typer.Option(help="--engine ray: exported model folder [PLACEREC_MODEL_DIR].")
    ] = None,
    actors: Annotated[int, typer.Option(min=1, help="--engine ray: recognizer actors.")] = 1,
    address: Annotated[
        str | None, typer.Option(help="--engine ray: Ray cluster to join; none starts one here.")
    ] = None,
    num_cpus: Annotated[int | None, typer.Option(min=1, help="--engine ray, local Ray: CPUs.")] = None,
) -> None:
    """Localize many query frames over gRPC (LocalizeStream) and write JSON lines of results."""
    if engine == "ray":
        _batch_on_ray(
            path,
            map_id,
            out,
            source,
            stride,
            limit,
            top_n,
            top_k,
            rerank,
            pose,
            as_json,
            progress,
            store,
            model_dir,
            actors,
            address,
            num_cpus,
        )
    if engine != "plain":
        _fail("--engine must be plain or ray", EXIT_BAD_INPUT, as_json)
    import grpc

    from proto.placerec.v1 import placerec_pb2 as pb
    from service.cli.batch_inputs import BatchInputError, from_path, from_source
    from service.grpc.client import connect
    from service.grpc.frame_messages import frame_to_proto
    from service.grpc.result_messages import localize_response_dict

    try:
        queries = from_source(source, path, stride=stride, limit=limit) if source else from_path(path)
    except BatchInputError as exc:
        _fail(str(exc), EXIT_BAD_INPUT, as_json)

    client = connect(url, api_key)
    try:
        client.stub.GetMap(pb.GetMapRequest(map_id=map_id), metadata=client.metadata, timeout=30)
    except grpc.RpcError as exc:
        client.close()
        _fail(f"{exc.code().name}: {exc.details()}", EXIT_SERVER, as_json, code=exc.code().name)

    sent: dict[int, tuple[str | None, tuple[float, ...] | None]] = {}
    input_error: list[BaseException] = []

    def requests():
        try:
            for index, query in enumerate(queries.frames):
                sent[index] = (query.frame.frame_id, query.known_pose)
                yield pb.LocalizeRequest(
                    map_id=map_id,
                    frame=frame_to_proto(query.frame),
                    top_n=top_n,
                    top_k=top_k,
                    rerank=rerank,
                    return_pose=pose,
                    request_id=str(index),
                )
        except Exception as exc:  # noqa: BLE001 - reported after the stream (exit 2), not lost in grpc's thread
            input_error.append(exc)

    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    bar = Progress(
        TextColumn("localize"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("{task.fields[rate]:.1f} q/s"),
        TimeRemainingColumn(),
        console=Console(stderr=True),
        disable=not progress,
        transient=False,
    )
    counts = {"LOCALIZED": 0, "NOT_LOCALIZED": 0, "errors": 0}
    server_ms: list[float] = []
    pending: dict[int, dict[str, Any]] = {}
    next_index = 0
    failure: grpc.RpcError | None = None
    started = time.perf_counter()
    out.parent.mkdir(parents=True, exist_ok=True)
    with out.open("w", encoding="utf-8") as sink, bar:
        task = bar.add_task("localize", total=queries.count, rate=0.0)
        call = client.stub.LocalizeStream(requests(), metadata=client.metadata, timeout=timeout)
        try:
            for response in call:
                index = int(response.request_id)
                frame_id, known_pose = sent.get(index, (None, None))
                line: dict[str, Any] = {"index": index, "frame_id": frame_id, "known_pose": known_pose}
                if response.HasField("error"):
                    counts["errors"] += 1
                    e = response.error
                    line["error"] = {"code": e.code, "message": e.message, "field": e.field or None}
                else:
                    result = localize_response_dict(response.result)
                    counts[result["status"]] += 1
                    server_ms.append(result["timing_ms"].get("total", 0.0))
                    line.update(result)
                pending[index] = line
                while next_index in pending:  # the server answers in order; this keeps it so regardless
                    sink.write(json.dumps(pending.pop(next_index)) + "\n")
                    next_index += 1
                done = next_index
                bar.update(task, completed=done, rate=done / max(time.perf_counter() - started, 1e-9))
        except grpc.RpcError as exc:
            failure = exc
        for index in sorted(pending):
            sink.write(json.dumps(pending[index]) + "\n")
    elapsed = time.perf_counter() - started
    client.close()

    answered = counts["LOCALIZED"] + counts["NOT_LOCALIZED"] + counts["errors"]
    summary = {
        "ok": failure is None and not input_error and counts["errors"] == 0,
        "queries": queries.count,
        "answered": answered,
        "localized": counts["LOCALIZED"],
        "not_localized": counts["NOT_LOCALIZED"],
        "errors": counts["errors"],
        "seconds": round(elapsed, 3),
        "queries_per_s": round(answered / elapsed, 2) if elapsed > 0 else None,
        "server_ms_p50": _percentile(server_ms, 50),
        "server_ms_p99": _percentile(server_ms, 99),
        "out": str(out),
        "url": url,
        "map": map_id,
    }
    if input_error:
        summary["error"] = f"input: {input_error[0]}"
        code = EXIT_BAD_INPUT
    elif failure is not None:
        summary["error"] = f"{failure.code().name}: {failure.details()}"
        summary["code"] = failure.code().name
        code = EXIT_SERVER
    else:
        code = EXIT_ITEM_ERRORS if counts["errors"] else EXIT_OK
    summary["exit_code"] = code
    if as_json:
        typer.echo(json.dumps(summary))
    else:
        rate = summary["queries_per_s"]
        typer.echo(
            f"{answered}/{queries.count} queries in {elapsed:.1f} s ({rate} q/s): "
            f"{counts['LOCALIZED']} localized, {counts['NOT_LOCALIZED']} not localized, "
            f"{counts['errors']} errors; server p50 {summary['server_ms_p50']} ms, "
            f"p99 {summary['server_ms_p99']} ms -> {out}",
            err=False,
        )
        if "error" in summary:
            typer.echo(f"error: {summary['error']}", err=True)
    sys.stdout.flush()
    raise typer.Exit(code)
