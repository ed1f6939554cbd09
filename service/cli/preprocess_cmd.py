"""``placerec preprocess``: turn RGB-D frames into network inputs and report what came out, and how fast."""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Annotated

import numpy as np
import typer


def preprocess(
    path: Annotated[
        Path | None, typer.Argument(help="A sequence folder of the chosen --source; omit with --demo.")
    ] = None,
    source: Annotated[str, typer.Option(help="Reader for PATH (see `placerec sources`).")] = "tum",
    demo: Annotated[
        bool, typer.Option("--demo", help="Use a rendered demo frame instead of a dataset.")
    ] = False,
    limit: Annotated[int, typer.Option(min=1, help="Frames to process from PATH.")] = 5,
    as_json: Annotated[bool, typer.Option("--json", help="Print one JSON object per frame.")] = False,
) -> None:
    """Run the shared preprocessing (depth -> 3000 points + normals + FPS pyramid + kNN) on frames."""
    from model.geometry.errors import GeometryError
    from model.geometry.preprocess import PreprocessConfig, preprocess_frame

    frames = _frames(path, source, demo, limit)
    cfg = PreprocessConfig()
    failures = 0
    for frame in frames:
        start = time.perf_counter()
        try:
            net_input = preprocess_frame(frame, cfg)
        except GeometryError as error:
            failures += 1
            _report({"frame_id": frame.frame_id, "error": str(error)}, as_json)
            continue
        elapsed_ms = (time.perf_counter() - start) * 1000.0
        points = net_input.points
        _report(
            {
                "frame_id": frame.frame_id,
                "points": list(points.shape),
                "levels": [len(level) for level in net_input.levels],
                "extent_m": np.round(points[:, :3].max(0) - points[:, :3].min(0), 3).tolist(),
                "mean_rgb": np.round(points[:, 6:9].mean(0), 3).tolist(),
                "ms": round(elapsed_ms, 2),
            },
            as_json,
        )
    if failures:
        raise typer.Exit(code=1)


def _frames(path: Path | None, source: str, demo: bool, limit: int) -> list:
    if demo:
        from service.cli.demo_frame import demo_frame

        return [demo_frame()]
    if path is None:
        raise typer.BadParameter("give a sequence folder, or --demo")
    from itertools import islice

    from model.data.errors import DatasetFormatError
    from model.data.sources import open_source

    try:
        return list(islice(iter(open_source(source, path)), limit))
    except (DatasetFormatError, KeyError) as error:
        typer.echo(f"error: {error}", err=True)
        raise typer.Exit(code=2) from error


def _report(record: dict, as_json: bool) -> None:
    if as_json:
        typer.echo(json.dumps(record))
    else:
        typer.echo("  ".join(f"{key}={value}" for key, value in record.items()))
