"""The ``placerec`` console script: a typer app that composes the sub-commands.

Sub-commands import their heavy dependencies inside the command body, so ``placerec --help`` is fast
and the serving commands never pull in torch.
"""

from __future__ import annotations

import typer

from service.cli import (
    batch_cmd,
    dataset_cmd,
    eval_cmd,
    export_cmd,
    ingest_cmd,
    localize_cmd,
    maps_cmd,
    preprocess_cmd,
    serve_cmd,
    sources_cmd,
    train_cmd,
)

app = typer.Typer(
    name="placerec",
    help="RGB-D indoor place recognition and relocalization (CSCPR).",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)
app.command("preprocess")(preprocess_cmd.preprocess)
app.command("serve")(serve_cmd.serve)
app.command("ingest")(ingest_cmd.ingest)
app.command("localize")(localize_cmd.localize)
app.add_typer(maps_cmd.app, name="maps")
app.command("batch")(batch_cmd.batch)
app.command("sources")(sources_cmd.sources)
app.command("export")(export_cmd.export)
app.add_typer(dataset_cmd.app, name="dataset")
app.command("train")(train_cmd.train)
app.command("eval")(eval_cmd.evaluate)


@app.command("version")
def version() -> None:
    """Print the installed placerec version."""
    from importlib.metadata import version as package_version

    typer.echo(package_version("placerec"))


def main() -> None:
    """Entry point of the console script."""
    app()


if __name__ == "__main__":
    main()
