"""``placerec localize``: which stored frames of a map see what a query frame sees.

    placerec localize --map office --url http://127.0.0.1:8000 --depth d.png --color c.jpg \\
        --intrinsics 517.3,516.5,318.6,255.3 --depth-scale 5000
    placerec localize --map office --store ./placerec-store --frame-file query.json
    placerec localize --map office --url ... --source tum data/fr1_rpy --index 120

Prints the status (LOCALIZED / NOT_LOCALIZED), the best matches with their scores, the estimated
pose and, on one line, the evidence it rests on (method, candidate, inliers/matches, ICP fitness);
``--json`` prints the REST response body. Exit codes: 0 answered (either status); 2 bad arguments or
invalid query (the field is named); 3 the server or store could not be used.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer

from service.cli.targets import EXIT_BAD_INPUT, EXIT_OK, TargetError, open_target
from service.frames import FrameInput


def _fail(message: str, code: int, as_json: bool) -> None:
    if as_json:
        typer.echo(json.dumps({"ok": False, "error": message, "exit_code": code}))
    else:
        typer.echo(f"error: {message}", err=True)
    raise typer.Exit(code)


def _query(
    depth: Path | None,
    color: Path | None,
    intrinsics: str | None,
    depth_scale: float,
    frame_file: Path | None,
    source: str | None,
    source_path: Path | None,
    index: int,
) -> FrameInput:
    from service.cli.batch_inputs import BatchInputError, from_files, from_source

    chosen = sum(x is not None for x in (depth, frame_file, source))
    if chosen != 1:
        raise BatchInputError(
            "give exactly one query: --depth (with --intrinsics), --frame-file, or --source"
        )
    if frame_file is not None:
        return next(iter(from_files(frame_file).frames)).frame
    if source is not None:
        if source_path is None:
            raise BatchInputError("--source needs the dataset folder as the argument")
        # Every stride-th frame from 0: with stride = index the second one is frame `index`, and only
        # the frames taken are decoded.
        queries = from_source(source, source_path, stride=max(index, 1), limit=2 if index else 1)
        frames = list(queries.frames)
        if len(frames) < (2 if index else 1):
            raise BatchInputError(f"--index {index} is past the last frame of {source_path}")
        return frames[-1].frame
    if intrinsics is None:
        raise BatchInputError("--depth needs --intrinsics fx,fy,cx,cy")
    try:
        fx, fy, cx, cy = (float(v) for v in intrinsics.split(","))
    except ValueError as exc:
        raise BatchInputError("--intrinsics must be four comma-separated numbers fx,fy,cx,cy") from exc
    try:
        return FrameInput(
            frame_id=depth.name,  # type: ignore[union-attr]
            depth=depth.read_bytes(),  # type: ignore[union-attr]
            color=None if color is None else color.read_bytes(),
            depth_scale=depth_scale,
            intrinsics=(fx, fy, cx, cy),
        )
    except OSError as exc:
        raise BatchInputError(f"cannot read the query images: {exc}") from exc


def localize(
    map_id: Annotated[str, typer.Option("--map", help="Map to localize in.")],
    source_path: Annotated[Path | None, typer.Argument(help="With --source: the dataset folder.")] = None,
    url: Annotated[str | None, typer.Option(envvar="PLACEREC_URL", help="REST base URL of a server.")] = None,
    store: Annotated[Path | None, typer.Option(help="A store folder to query directly.")] = None,
    model_dir: Annotated[Path | None, typer.Option(help="With --store: the model folder.")] = None,
    api_key: Annotated[str | None, typer.Option(envvar="PLACEREC_API_KEY", help="API key (Bearer).")] = None,
    depth: Annotated[Path | None, typer.Option(help="16-bit PNG depth image of the query.")] = None,
    color: Annotated[Path | None, typer.Option(help="JPEG/PNG colour image of the query.")] = None,
    intrinsics: Annotated[str | None, typer.Option(help="fx,fy,cx,cy of the depth image.")] = None,
    depth_scale: Annotated[float, typer.Option(help="Depth units per metre.")] = 1000.0,
    frame_file: Annotated[
        Path | None, typer.Option(help="A REST frame JSON file (see placerec batch).")
    ] = None,
    source: Annotated[str | None, typer.Option(help="Read the query from a dataset of this layout.")] = None,
    index: Annotated[int, typer.Option(min=0, help="With --source: the frame's index.")] = 0,
    top_n: Annotated[int | None, typer.Option(min=1, help="Retrieval candidates.")] = None,
    top_k: Annotated[int | None, typer.Option(min=1, help="Matches returned.")] = None,
    rerank: Annotated[bool, typer.Option("--rerank/--no-rerank", help="Rerank with CSCC.")] = True,
    pose: Annotated[bool, typer.Option("--pose/--no-pose", help="Estimate the query's pose.")] = True,
    as_json: Annotated[bool, typer.Option("--json", help="Print the response body as JSON.")] = False,
) -> None:
    """Localize one query frame in a map, over REST or straight from a store."""
    from service.cli.batch_inputs import BatchInputError

    try:
        query = _query(depth, color, intrinsics, depth_scale, frame_file, source, source_path, index)
    except BatchInputError as exc:
        _fail(str(exc), EXIT_BAD_INPUT, as_json)
    try:
        target = open_target(url, store, model_dir, api_key)
    except TargetError as exc:
        _fail(str(exc), exc.exit_code, as_json)
    try:
        result = target.localize(map_id, query, top_n=top_n, top_k=top_k, rerank=rerank, return_pose=pose)
    except TargetError as exc:
        _fail(str(exc), exc.exit_code, as_json)
    finally:
        target.close()
    if as_json:
        typer.echo(json.dumps(result))
    else:
        typer.echo(
            f"{result['status']} (map version {result['map_version']}, {result['timing_ms']['total']:.1f} ms)"
        )
        for m in result["matches"]:
            overlap = "" if m.get("overlap") is None else f", overlap {m['overlap']:.3f}"
            typer.echo(f"  {m['frame_id']}: score {m['score']:.4f}, global {m['global_score']:.4f}{overlap}")
        if result.get("pose") is not None:
            rows = [result["pose"][i : i + 4] for i in range(0, 16, 4)]
            typer.echo(
                f"  pose (confidence {result.get('pose_confidence')}, inliers {result.get('inliers')}):"
            )
            for row in rows:
                typer.echo("    " + " ".join(f"{v: .4f}" for v in row))
        if result.get("evidence") is not None:
            typer.echo("  " + evidence_line(result["evidence"]))
    raise typer.Exit(EXIT_OK)


def evidence_line(evidence: dict) -> str:
    """The REST `evidence` object on one line: method, candidate, inliers/matches, ICP fitness (and note)."""
    fitness = evidence.get("icp_fitness")
    line = (
        f"evidence: {evidence['method']}, candidate {evidence.get('candidate') or '-'}, "
        f"inliers {evidence['inliers']}/{evidence['matches']}, "
        f"ICP fitness {'-' if fitness is None else f'{fitness:.3f}'}"
    )
    return line + (f" ({evidence['note']})" if evidence.get("note") else "")
