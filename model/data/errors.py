"""Typed errors of the dataset readers, so the CLI and services can report a bad download clearly."""

from __future__ import annotations

from pathlib import Path


class DatasetFormatError(ValueError):
    """A dataset folder or file that does not follow its layout.

    The message always names the offending file (or folder) and what is wrong with it, e.g.
    ``/data/seq-01/frame-000003.pose.txt: not a rigid transform (determinant 1.2)``.
    """

    def __init__(self, path: Path | str, problem: str) -> None:
        self.path = Path(path)
        self.problem = problem
        super().__init__(f"{path}: {problem}")


class UnknownSourceError(KeyError):
    """``open_source`` was given a reader name that is not registered (the message lists the choices)."""

    def __str__(self) -> str:  # KeyError would quote the message
        return str(self.args[0]) if self.args else ""
