"""Small text files of the dataset layouts (matrices, poses, listings), read with errors naming the file."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from model.data.errors import DatasetFormatError
from model.geometry.errors import InvalidPoseError
from model.geometry.pose import project_rigid


def require_file(path: Path, what: str = "file") -> Path:
    """path if it is an existing file, else DatasetFormatError ("missing <what>")."""
    if not path.is_file():
        raise DatasetFormatError(path, f"missing {what}")
    return path


def require_dir(path: Path, what: str = "folder") -> Path:
    """path if it is an existing folder, else DatasetFormatError ("missing <what>")."""
    if not path.is_dir():
        raise DatasetFormatError(path, f"missing {what}")
    return path


def read_text(path: Path, what: str = "file") -> str:
    """The file's text; a missing or unreadable file raises DatasetFormatError."""
    try:
        return path.read_text(encoding="utf-8")
    except FileNotFoundError as error:
        raise DatasetFormatError(path, f"missing {what}") from error
    except (OSError, UnicodeDecodeError) as error:
        raise DatasetFormatError(path, f"cannot read {what} ({error})") from error


def parse_floats(tokens: list[str], path: Path, line_number: int) -> list[float]:
    """Tokens -> floats ('inf'/'nan' allowed); anything else raises DatasetFormatError at path:line."""
    try:
        return [float(token) for token in tokens]
    except ValueError as error:
        raise DatasetFormatError(
            path, f"line {line_number}: expected numbers, got {' '.join(tokens)!r}"
        ) from error


def read_matrix(path: Path, rows: int, cols: int, what: str = "matrix file") -> np.ndarray:
    """A whitespace-separated matrix file -> [rows x cols] float64 (blank lines ignored)."""
    lines = [
        (n, line.split()) for n, line in enumerate(read_text(path, what).splitlines(), 1) if line.strip()
    ]
    if len(lines) != rows or any(len(tokens) != cols for _, tokens in lines):
        shape = [len(tokens) for _, tokens in lines]
        raise DatasetFormatError(path, f"expected a {rows} x {cols} matrix, got rows of lengths {shape}")
    return np.array([parse_floats(tokens, path, n) for n, tokens in lines], dtype=np.float64)


def checked_pose(matrix: np.ndarray, path: Path, where: str = "") -> np.ndarray:
    """matrix [4 x 4] as a rigid float64 camera->world pose (a near-rigid one projected onto SO(3), see
    `project_rigid`), or DatasetFormatError naming path (and where in it)."""
    try:
        return project_rigid(matrix, name=f"pose{' ' + where if where else ''}")[0]
    except InvalidPoseError as error:
        raise DatasetFormatError(path, str(error)) from error


def read_pose(path: Path) -> np.ndarray:
    """A 4 x 4 pose text file (7-Scenes, ScanNet export) -> checked [4 x 4] float64."""
    return checked_pose(read_matrix(path, 4, 4, "pose file"), path)
