"""``placerec sources``: list the RGB-D dataset readers, or count the frames a folder yields."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer


def sources(
    path: Annotated[
        Path | None, typer.Argument(help="Optional folder to open with --source and count.")
    ] = None,
    source: Annotated[str | None, typer.Option(help="Reader to open PATH with.")] = None,
) -> None:
    """List the registered readers; with PATH and --source, print how many frames the folder yields."""
    from model.data.errors import DatasetFormatError
    from model.data.sources import SOURCES, open_source

    if path is None:
        for name in sorted(SOURCES):
            typer.echo(name)
        return
    if source is None:
        raise typer.BadParameter("--source is required with PATH")
    try:
        reader = open_source(source, path)
        typer.echo(f"{source} {path}: {len(reader)} frames")
    except (DatasetFormatError, KeyError, TypeError) as error:
        typer.echo(f"error: {error}", err=True)
        raise typer.Exit(code=2) from error
