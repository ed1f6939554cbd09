"""``placerec ingest``: add a dataset sequence's frames (with their poses) to a map.

    placerec ingest --map office --source tum data/rgbd_dataset_freiburg1_rpy --url http://127.0.0.1:8000
    placerec ingest --map office --source redwood data/livingroom --store ./placerec-store --stride 5

To a running server (``--url``, REST) or straight into a store folder (``--store``, with the model of
``--model-dir``). The map is created when missing (``--no-create`` to refuse). Frames go in batches
(``--batch``), each one commit. Frames without a pose in the source are rejected by the server.

Exit codes: 0 every frame stored; 1 some frames rejected (the reasons are printed); 2 bad arguments or
unreadable input; 3 the server or store could not be used.
"""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

from service.cli.targets import EXIT_BAD_INPUT, EXIT_OK, EXIT_SOME_REJECTED, TargetError, open_target


def _fail(message: str, code: int, as_json: bool) -> None:
    if as_json:
        typer.echo(json.dumps({"ok": False, "error": message, "exit_code": code}))
    else:
        typer.echo(f"error: {message}", err=True)
    raise typer.Exit(code)


def ingest(
    path: Annotated[Path, typer.Argument(help="The dataset folder.")],
    map_id: Annotated[str, typer.Option("--map", help="Map to add the frames to.")],
    source: Annotated[str, typer.Option(help="Layout of PATH: tum, 7scenes, redwood, scannet or arkit.")],
    url: Annotated[str | None, typer.Option(envvar="PLACEREC_URL", help="REST base URL of a server.")] = None,
    store: Annotated[Path | None, typer.Option(help="A store folder to write directly.")] = None,
    model_dir: Annotated[Path | None, typer.Option(help="With --store: the model folder.")] = None,
    api_key: Annotated[str | None, typer.Option(envvar="PLACEREC_API_KEY", help="API key (Bearer).")] = None,
    stride: Annotated[int, typer.Option(min=1, help="Every stride-th frame.")] = 1,
    limit: Annotated[int | None, typer.Option(min=0, help="At most this many frames.")] = None,
    batch: Annotated[int, typer.Option(min=1, help="Frames per request (one commit each).")] = 8,
    create: Annotated[bool, typer.Option("--create/--no-create", help="Create the map when missing.")] = True,
    as_json: Annotated[bool, typer.Option("--json", help="Print one JSON summary on stdout.")] = False,
) -> None:
    """Add a dataset sequence's frames to a map, over REST or straight into a store."""
    from model.data.errors import DatasetFormatError
    from service.cli.batch_inputs import BatchInputError, from_source

    try:
        queries = from_source(source, path, stride=stride, limit=limit)
    except BatchInputError as exc:
        _fail(str(exc), EXIT_BAD_INPUT, as_json)
    try:
        target = open_target(url, store, model_dir, api_key)
    except TargetError as exc:
        _fail(str(exc), exc.exit_code, as_json)
    start = time.perf_counter()
    stored = 0
    rejected: list[dict[str, Any]] = []
    version = None
    try:
        try:
            target.describe_map(map_id)
        except TargetError:
            if not create:
                raise
            target.create_map(map_id)
        pending = []
        progress = Progress(
            TextColumn("ingest {task.fields[map]}"),
            BarColumn(),
            MofNCompleteColumn(),
            TextColumn("{task.fields[stored]} stored"),
            TimeRemainingColumn(),
            console=Console(stderr=True),
            disable=as_json,
        )
        task = progress.add_task("ingest", total=queries.count, map=map_id, stored=0)

        def flush() -> None:
            nonlocal stored, version
            if not pending:
                return
            result = target.ingest(map_id, pending)
            stored += result["stored"]
            version = result["map_version"] or version
            rejected.extend(f for f in result["frames"] if not f["stored"])
            progress.update(task, advance=len(pending), stored=stored)
            pending.clear()

        with progress:
            for query in queries.frames:
                pending.append(dataclasses.replace(query.frame, pose=query.known_pose))
                if len(pending) >= batch:
                    flush()
            flush()
    except TargetError as exc:
        _fail(str(exc), exc.exit_code, as_json)
    except DatasetFormatError as exc:  # a frame read as the sequence is walked (a bad pose file...)
        _fail(str(exc), EXIT_BAD_INPUT, as_json)
    finally:
        target.close()
    seconds = time.perf_counter() - start
    total = stored + len(rejected)
    summary = {
        "ok": not rejected,
        "map_id": map_id,
        "frames": total,
        "stored": stored,
        "rejected": rejected,
        "map_version": version,
        "seconds": round(seconds, 3),
        "frames_per_s": round(total / seconds, 3) if seconds > 0 else None,
    }
    if as_json:
        typer.echo(json.dumps(summary))
    else:
        typer.echo(
            f"{stored} of {total} frames stored in map {map_id!r} (version {version}), "
            f"{summary['frames_per_s']} frames/s"
        )
        for item in rejected:
            typer.echo(f"  rejected {item.get('frame_id')}: {item.get('error')} (field {item.get('field')})")
    raise typer.Exit(EXIT_OK if not rejected else EXIT_SOME_REJECTED)
