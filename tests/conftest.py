"""Shared fixtures: where the real RGB-D sequences live (never committed; tests skip when absent)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

# The data sit beside the project checkout (../shared/data) on development machines; CI or users with
# their own copy point PLACEREC_SHARED_DATA at it.
_DEFAULT_SHARED_DATA = Path(__file__).resolve().parents[1] / ".." / "shared" / "data"


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """The folder holding the real sequences (tum/, icl_nuim/, 7scenes_layout/), or skip the test."""
    env = os.environ.get("PLACEREC_SHARED_DATA")
    path = Path(env) if env else _DEFAULT_SHARED_DATA
    path = path.resolve()
    if not path.is_dir():
        pytest.skip(f"shared data folder {path} not found; set PLACEREC_SHARED_DATA")
    return path
