"""A tiny synthetic dataset, built once per session with model.data.build (source synthetic)."""

from __future__ import annotations

from pathlib import Path

import pytest

from model.data.build.config import BuildConfig
from model.data.build.pipeline import run


@pytest.fixture(scope="session")
def tiny_dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """3 procedural scenes (one with a similar-scene variant) of 20 frames each."""
    out = tmp_path_factory.mktemp("tiny_ds") / "ds"
    run(
        BuildConfig(
            out=out,
            source="synthetic",
            synthetic_scenes=3,
            synthetic_frames=20,
            seed=5,
            workers=1,
            progress=False,
        )
    )
    return out
