"""``placerec maps list|show|delete|export|import|compact``: manage the maps of a server (--url) or a store
(--store).

export/import read and write files, so they work on a store folder (``--store``); stop the server or
point them at a copy when it is writing. compact works on a store folder too, safely beside a server
serving it (one writer per map at a time; see `index.history`). Exit codes: 0 done; 2 bad arguments;
3 the server or store could not be used (unknown map, conflict, unreachable).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated, Any

import typer

from service.cli.targets import TargetError, open_target

app = typer.Typer(help="List, show, delete, export, import and compact maps.", no_args_is_help=True)

Url = Annotated[str | None, typer.Option(envvar="PLACEREC_URL", help="REST base URL of a server.")]
Store = Annotated[Path | None, typer.Option(help="A store folder to act on directly.")]
ModelDir = Annotated[Path | None, typer.Option(help="With --store: the model folder.")]
ApiKey = Annotated[str | None, typer.Option(envvar="PLACEREC_API_KEY", help="API key (Bearer).")]
AsJson = Annotated[bool, typer.Option("--json", help="Print JSON on stdout.")]


def _run(
    url: str | None, store: Path | None, model_dir: Path | None, api_key: str | None, as_json: bool, op: Any
) -> Any:
    try:
        target = open_target(url, store, model_dir, api_key)
    except TargetError as exc:
        _fail(exc, as_json)
    try:
        return op(target)
    except TargetError as exc:
        _fail(exc, as_json)
    finally:
        target.close()


def _fail(exc: TargetError, as_json: bool) -> None:
    if as_json:
        typer.echo(json.dumps({"ok": False, "error": str(exc), "exit_code": exc.exit_code}))
    else:
        typer.echo(f"error: {exc}", err=True)
    raise typer.Exit(exc.exit_code)


def _show(info: dict[str, Any]) -> str:
    flag = "" if info["compatible"] else "  (another model: not served)"
    return f"{info['map_id']}: {info['frame_count']} frames, version {info['version']}, {info['size_bytes']} bytes{flag}"


@app.command("list")
def list_maps(
    url: Url = None,
    store: Store = None,
    model_dir: ModelDir = None,
    api_key: ApiKey = None,
    as_json: AsJson = False,
) -> None:
    """List the maps."""
    maps = _run(url, store, model_dir, api_key, as_json, lambda t: t.list_maps())
    if as_json:
        typer.echo(json.dumps({"maps": maps}))
    else:
        for info in maps:
            typer.echo(_show(info))


@app.command("show")
def show(
    map_id: Annotated[str, typer.Argument(help="The map.")],
    url: Url = None,
    store: Store = None,
    model_dir: ModelDir = None,
    api_key: ApiKey = None,
    as_json: AsJson = False,
) -> None:
    """Show a map's frame count, version and model fingerprint."""
    info = _run(url, store, model_dir, api_key, as_json, lambda t: t.describe_map(map_id))
    typer.echo(json.dumps(info) if as_json else _show(info) + f"\n  model {info['model_fingerprint']}")


@app.command("delete")
def delete(
    map_id: Annotated[str, typer.Argument(help="The map.")],
    url: Url = None,
    store: Store = None,
    model_dir: ModelDir = None,
    api_key: ApiKey = None,
    as_json: AsJson = False,
) -> None:
    """Delete a map and all its versions."""
    _run(url, store, model_dir, api_key, as_json, lambda t: t.delete_map(map_id))
    typer.echo(json.dumps({"ok": True, "deleted": map_id}) if as_json else f"deleted {map_id}")


@app.command("export")
def export(
    map_id: Annotated[str, typer.Argument(help="The map.")],
    out: Annotated[Path, typer.Argument(help="Export file to write.")],
    store: Store = None,
    model_dir: ModelDir = None,
    as_json: AsJson = False,
) -> None:
    """Write a map's current version to one portable, checksummed file (store folders only)."""
    path = _run(None, store, model_dir, None, as_json, lambda t: t.export_map(map_id, out))
    typer.echo(json.dumps({"ok": True, "path": str(path)}) if as_json else f"exported {map_id} to {path}")


@app.command("import")
def import_(
    path: Annotated[Path, typer.Argument(help="Export file to read.")],
    map_id: Annotated[str, typer.Argument(help="Name of the new map.")],
    store: Store = None,
    model_dir: ModelDir = None,
    as_json: AsJson = False,
) -> None:
    """Create a map from an export file (store folders only)."""
    info = _run(None, store, model_dir, None, as_json, lambda t: t.import_map(path, map_id))
    typer.echo(json.dumps(info) if as_json else "imported " + _show(info))


@app.command("compact")
def compact(
    map_id: Annotated[str | None, typer.Argument(help="The map (default: every map of the store).")] = None,
    store: Annotated[Path | None, typer.Option(help="The store folder.")] = None,
    keep_versions: Annotated[
        int | None,
        typer.Option(min=1, help="Newest versions to keep; tagged ones are kept too (default 16)."),
    ] = None,
    grace_s: Annotated[
        float | None,
        typer.Option(min=0, help="Seconds the files of dropped versions stay for readers (default 60)."),
    ] = None,
    as_json: AsJson = False,
) -> None:
    """Compact the history now: merge small fragments, keep the newest --keep-versions versions, delete
    the files of the others (store folders only; the frames and the current version are unchanged)."""
    import dataclasses

    from index import HistoryPolicy, InvalidMapName, MapStore, OpenOptions, StoreError

    given = {"keep_versions": keep_versions, "grace_s": grace_s}
    policy = HistoryPolicy(**{k: v for k, v in given.items() if v is not None})
    if store is None or not store.is_dir():
        _fail(
            TargetError(f"no store folder {store}" if store else "give --store (a store folder)", 2), as_json
        )
    maps = MapStore(store)
    reports = []
    try:
        for name in [map_id] if map_id is not None else maps.list_maps():
            with maps.open_map(name, OpenOptions(verify="lazy", history=policy)) as m:
                reports.append({"map_id": name, **dataclasses.asdict(m.compact_history())})
    except InvalidMapName as exc:
        _fail(TargetError(str(exc), 2), as_json)
    except StoreError as exc:
        _fail(TargetError(str(exc), 3), as_json)
    if as_json:
        typer.echo(json.dumps({"ok": True, "maps": reports}))
        return
    for r in reports:
        typer.echo(
            f"{r['map_id']}: version {r['version']}, {r['versions_kept']} versions kept "
            f"({r['versions_dropped']} dropped), {r['fragments_merged']} fragments merged, "
            f"{r['lance_versions_removed']} old versions' files removed ({r['bytes_removed']} bytes)"
        )
