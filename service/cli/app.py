"""The ``placerec`` console script: a typer app that composes the sub-commands.

Sub-commands import their heavy dependencies inside the command body, so ``placerec --help`` is fast
and the serving commands never pull in torch.

Whatever a command does not handle itself ends as one ``error: ...`` line on stderr, never a traceback
(``PLACEREC_DEBUG=1`` re-raises it): exit 2 for bad input (a malformed dataset, a wrong path, a value
out of range), 3 for a store or service that cannot be used, 4 for anything unexpected.
"""

from __future__ import annotations

import os
import sys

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
app.command("train-curve")(train_cmd.train_curve)
app.command("eval")(eval_cmd.evaluate)


@app.command("version")
def version() -> None:
    """Print the installed placerec version and which compiled kernels of model.geometry run."""
    from importlib.metadata import version as package_version

    from model.geometry.fastgeom import kernels_in_use

    typer.echo(package_version("placerec"))
    in_use = kernels_in_use()
    names = ", ".join(name for name, used in in_use.items() if used)
    numpy = ", ".join(name for name, used in in_use.items() if not used)
    typer.echo(f"compiled kernels: {names or 'none'}" + (f" (numpy path for {numpy})" if numpy else ""))


EXIT_BAD_INPUT, EXIT_UNUSABLE, EXIT_INTERNAL = 2, 3, 4


def exit_code_of(error: Exception) -> int:
    """The exit code of an error no command handled (see the module docstring)."""
    from service.errors import InvalidInput, ServiceError, TooLarge

    if isinstance(error, (InvalidInput, TooLarge)):
        return EXIT_BAD_INPUT
    if isinstance(error, ServiceError):
        return EXIT_UNUSABLE
    # The path named on the command line is wrong (missing, a file for a folder, not readable).
    if isinstance(error, (FileNotFoundError, FileExistsError, NotADirectoryError, IsADirectoryError)):
        return EXIT_BAD_INPUT
    if isinstance(error, PermissionError):
        return EXIT_BAD_INPUT
    if isinstance(error, OSError):
        return EXIT_UNUSABLE
    # Dataset format, geometry and map-name errors are ValueErrors whose message names the culprit.
    if isinstance(error, (ValueError, LookupError)):
        return EXIT_BAD_INPUT
    return EXIT_INTERNAL


def main() -> None:
    """Entry point of the console script."""
    try:
        app()
    except Exception as error:  # noqa: BLE001 - one line for the user, never a traceback
        if os.environ.get("PLACEREC_DEBUG") == "1":
            raise
        code = exit_code_of(error)
        message = str(error).strip().splitlines()[0] if str(error).strip() else type(error).__name__
        prefix = "internal error" if code == EXIT_INTERNAL else "error"
        print(f"{prefix}: {message} ({type(error).__name__})", file=sys.stderr)
        raise SystemExit(code) from None


if __name__ == "__main__":
    main()
