"""`placerec batch --engine ray`: localize many queries on a Ray Data pipeline against the map store.

    read   (Ray tasks)        query i -> its frame (a dataset reader, a line of a frame file, or a row of a
                              Parquet query table, read by the plain batch's reader), encoded
                              for the wire exactly as the plain `placerec batch` sends it
    answer (an actor pool)    each actor holds a `Recognizer`: the ONNX sessions and the map's view, opened
                              once; decode -> preprocess -> embed -> search -> rerank -> pose, the same
                              code the server runs
    write  (the driver)       JSON lines in input order, the plain batch's format, one flushed line each

Embedding and matching share one actor, not two pools: `Recognizer.localize` is the server's one code
path from frame to answer (so the answers are the server's), and what would cross between the two
stages (the network input and the decoded frame for the pose) is larger than the frame itself.

Resumable: beside OUT a small ``OUT.job.json`` names the job (map, input, options); a rerun of the same
job keeps OUT's complete lines (a prefix, since lines are written in order), drops a torn last line,
and queries only the rest, so a killed run resumes without duplicating rows. Another job overwrites.
"""

from __future__ import annotations

import functools
import json
import pickle
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np


class BatchEngineError(RuntimeError):
    """The Ray job failed as a whole (an actor could not open the model or store, a worker died...)."""


@dataclass(frozen=True)
class BatchJob:
    """What a batch computes: the same job (all fields equal) may resume an earlier run's output."""

    map_id: str
    path: str
    source: str | None
    stride: int
    limit: int | None
    top_n: int
    top_k: int
    rerank: bool
    pose: bool


@dataclass(frozen=True)
class PipelineConfig:
    """Ray Data sizing: `actors` recognizers (each holds the model and the map), `actor_cpus` reserved per
    actor, `rows_per_block` queries per block (a block is the unit that streams back and is written: small
    blocks keep the output, and with it the resume point, close behind the work done; a query takes
    ~0.1-1 s, far more than a block's overhead)."""

    actors: int = 1
    actor_cpus: float = 1.0
    rows_per_block: int = 1


def job_file(out: Path) -> Path:
    return out.with_name(out.name + ".job.json")


def resume_point(out: Path, job: BatchJob) -> int:
    """How many leading result lines of `out` this job keeps (0: start over); trims a torn last line."""
    if not out.is_file() or not job_file(out).is_file():
        return 0
    try:
        if json.loads(job_file(out).read_text(encoding="utf-8")) != asdict(job):
            return 0
    except (OSError, json.JSONDecodeError):
        return 0
    keep, offset = 0, 0
    with out.open("rb") as handle:
        for raw in handle:
            if not raw.endswith(b"\n"):
                break  # torn by the kill
            try:
                line = json.loads(raw)
            except json.JSONDecodeError:
                break
            if line.get("index") != keep:
                break
            keep += 1
            offset += len(raw)
    with out.open("r+b") as handle:
        handle.truncate(offset)
    return keep


def query_refs(job: BatchJob) -> list[dict[str, Any]]:
    """One small row per query (where to read it), in input order; raises BatchInputError."""
    from service.cli.batch_inputs import BatchInputError, frame_files, from_source, is_parquet, parquet_files

    path = Path(job.path)
    if job.source:
        count = from_source(job.source, path, stride=job.stride, limit=job.limit).count
        return [{"index": i, "file": "", "at": i * job.stride} for i in range(count)]
    rows: list[tuple[str, int]] = []  # (file, where in it), in input order
    if is_parquet(path):  # where: the row's number in its file (file, then row order, as the plain batch)
        import pyarrow.parquet as pq

        for f in parquet_files(path):
            rows.extend((str(f), k) for k in range(pq.ParquetFile(f).metadata.num_rows))
    else:
        from service.cli.batch_inputs import _json_frames

        for f in frame_files(path):
            if f.suffix == ".jsonl":  # where: the line's byte offset
                offset = 0
                with f.open("rb") as handle:
                    for raw in handle:
                        if raw.strip():
                            rows.append((str(f), offset))
                        offset += len(raw)
            else:  # where: the frame's position in the file
                rows.extend((str(f), k) for k in range(len(_json_frames(f))))
    if not rows:
        raise BatchInputError(f"{path}: no frames")
    return [{"index": i, "file": file, "at": at} for i, (file, at) in enumerate(rows)]


@functools.lru_cache(maxsize=4)
def _dataset(name: str, path: str):  # -> model.data.sources reader
    """A dataset reader, opened once per worker process (opening one parses its index files: seconds)."""
    from model.data.sources import open_source

    return open_source(name, Path(path))


def _dataset_query(source, index: int):  # -> QueryFrame
    """Frame `index` of an open reader, encoded as the single-process batch encodes it."""
    from service.cli.batch_inputs import query_frame

    return query_frame(source[index])


@functools.lru_cache(maxsize=2)
def _row_group(file: str, group: int):  # -> (pyarrow.Table, first row number)
    """A decoded row group, kept per worker: one-row blocks of the same group then read it once."""
    from service.cli.batch_inputs import read_row_group

    return read_row_group(Path(file), group)


def _parquet_query(file: str, at: int):  # -> QueryFrame
    """Row `at` of a Parquet query table, converted as the single-process batch converts it."""
    import pyarrow.parquet as pq

    from service.cli.batch_inputs import frame_from_row

    meta, group, first = pq.ParquetFile(file).metadata, 0, 0
    while first + meta.row_group(group).num_rows <= at:
        first += meta.row_group(group).num_rows
        group += 1
    table, _ = _row_group(file, group)
    return frame_from_row(table.slice(at - first, 1).to_pylist()[0], f"{file}:row {at}")


def read_queries(batch: dict[str, np.ndarray], job: BatchJob) -> dict[str, list]:
    """Ray Data task: rows {index, file, at} -> {index, frame_id, known_pose (JSON), frame (pickled)}."""
    from service.cli.batch_inputs import _json_frames, frame_from_json

    refs = list(zip(batch["index"].tolist(), batch["file"].tolist(), batch["at"].tolist(), strict=True))
    if job.source:
        source = _dataset(job.source, job.path)
        queries = [_dataset_query(source, at) for _, _, at in refs]
    else:
        queries = []
        for _, file, at in refs:
            if file.endswith(".parquet"):
                queries.append(_parquet_query(file, at))
            elif file.endswith(".jsonl"):
                with open(file, "rb") as handle:
                    handle.seek(at)
                    queries.append(frame_from_json(json.loads(handle.readline()), f"{file}@{at}"))
            else:
                queries.append(frame_from_json(_json_frames(Path(file))[at], f"{file}[{at}]"))
    return {
        "index": [i for i, _, _ in refs],
        "frame_id": [q.frame.frame_id or "" for q in queries],
        "known_pose": [json.dumps(q.known_pose) for q in queries],
        "frame": [pickle.dumps(q.frame) for q in queries],
    }


class AnswerActor:
    """Ray Data actor: one recognizer (model + maps, opened once), localizing batches of queries."""

    def __init__(self, settings, job: BatchJob) -> None:
        from service.recognizer import Recognizer

        self.job = job
        self.recognizer = Recognizer.open(settings)

    def __call__(self, batch: dict[str, np.ndarray]) -> dict[str, list]:
        from service.errors import ServiceError
        from service.grpc.result_messages import localize_response, localize_response_dict

        lines = []
        for index, frame_id, known, blob in zip(
            batch["index"].tolist(), batch["frame_id"], batch["known_pose"], batch["frame"], strict=True
        ):
            line: dict[str, Any] = {
                "index": int(index),
                "frame_id": frame_id or None,
                "known_pose": json.loads(known),
            }
            try:
                result = self.recognizer.localize(
                    self.job.map_id,
                    pickle.loads(blob),
                    top_n=self.job.top_n or None,
                    top_k=self.job.top_k or None,
                    rerank=self.job.rerank,
                    return_pose=self.job.pose,
                )
                # Through the gRPC message, so the numbers are rounded as the plain batch receives them.
                line.update(localize_response_dict(localize_response(result)))
            except ServiceError as exc:
                line["error"] = {"code": exc.grpc_code, "message": exc.message, "field": exc.field or None}
            lines.append(json.dumps(line))
        return {"index": batch["index"].tolist(), "line": lines}


def run_pipeline(
    settings, job: BatchJob, pipeline: PipelineConfig, out: Path, on_line: Callable[[dict], None]
) -> tuple[int, int]:
    """Answer the job's queries not yet in `out` and append them in input order; `on_line(result)` sees
    each line as written. Returns (queries in the job, lines kept from an earlier run)."""
    import ray.data

    refs = query_refs(job)
    kept = resume_point(out, job)
    out.parent.mkdir(parents=True, exist_ok=True)
    if kept == 0:
        out.write_bytes(b"")
        job_file(out).write_text(json.dumps(asdict(job)), encoding="utf-8")
    todo = refs[kept:]
    if not todo:
        return len(refs), kept
    ctx = ray.data.DataContext.get_current()
    ctx.execution_options.preserve_order = True
    blocks = max(1, -(-len(todo) // pipeline.rows_per_block))
    ds = ray.data.from_items(todo, override_num_blocks=blocks)
    ds = ds.map_batches(read_queries, fn_kwargs={"job": job}, batch_size=pipeline.rows_per_block)
    ds = ds.map_batches(
        AnswerActor,
        fn_constructor_kwargs={"settings": settings, "job": job},
        batch_size=pipeline.rows_per_block,
        compute=ray.data.ActorPoolStrategy(size=pipeline.actors),
        num_cpus=pipeline.actor_cpus,
    )
    pending: dict[int, str] = {}
    next_index = kept
    with out.open("a", encoding="utf-8") as sink:
        for row in _rows(ds):
            pending[int(row["index"])] = row["line"]
            while next_index in pending:  # preserve_order keeps it; this keeps it regardless
                text = pending.pop(next_index)
                sink.write(text + "\n")
                sink.flush()
                on_line(json.loads(text))
                next_index += 1
    if next_index != len(refs):  # a gap: never report a short output as a finished job
        raise BatchEngineError(f"the pipeline returned lines up to query {next_index} of {len(refs)}")
    return len(refs), kept


def _rows(ds) -> Iterator[dict[str, Any]]:
    for batch in ds.iter_batches(batch_size=None, batch_format="numpy"):
        for index, line in zip(batch["index"].tolist(), batch["line"].tolist(), strict=True):
            yield {"index": index, "line": line}


def run_job(settings, job: BatchJob, pipeline: PipelineConfig, session, out: Path, progress: bool) -> dict:
    """Start (or join) Ray, run the pipeline, and summarise OUT as the plain batch does (exit_code 0: all
    answered, 1: some lines carry errors). `session`: a RaySessionConfig."""
    import time

    from service.cluster.ray_session import start_ray, stop_ray

    counts = {"LOCALIZED": 0, "NOT_LOCALIZED": 0, "errors": 0}
    server_ms: list[float] = []

    def count(line: dict) -> None:
        if "error" in line:
            counts["errors"] += 1
        else:
            counts[line["status"]] += 1
            server_ms.append(line["timing_ms"].get("total", 0.0))

    start_ray(session)
    try:
        import ray.data
        import ray.exceptions

        ray.data.DataContext.get_current().enable_progress_bars = progress
        started = time.perf_counter()
        try:
            total, kept = run_pipeline(settings, job, pipeline, out, count)
        except ray.exceptions.RayError as exc:
            # Ray's message is long (the remote traceback); its last line names the user-code failure.
            lines = [line for line in str(exc).strip().splitlines() if line.strip()]
            raise BatchEngineError(lines[-1] if lines else type(exc).__name__) from exc
        elapsed = time.perf_counter() - started
    finally:
        stop_ray()
    answered = counts["LOCALIZED"] + counts["NOT_LOCALIZED"] + counts["errors"]
    ordered = sorted(server_ms)

    def pct(q: float) -> float | None:
        return (
            round(ordered[min(len(ordered) - 1, int(round(q / 100 * (len(ordered) - 1))))], 2)
            if ordered
            else None
        )

    return {
        "ok": counts["errors"] == 0,
        "engine": "ray",
        "queries": total,
        "resumed_after": kept,
        "answered": answered,
        "localized": counts["LOCALIZED"],
        "not_localized": counts["NOT_LOCALIZED"],
        "errors": counts["errors"],
        "seconds": round(elapsed, 3),
        "queries_per_s": round(answered / elapsed, 2) if elapsed > 0 and answered else None,
        "server_ms_p50": pct(50),
        "server_ms_p99": pct(99),
        "out": str(out),
        "map": job.map_id,
        "exit_code": 1 if counts["errors"] else 0,
    }
