"""A tiny synthetic dataset, built once per session with model.data.build (source synthetic), its frame
table for the `test` variant, and a 4-frame hand-made RGB-D sequence for the dense validation protocol."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest

from model.data.build.config import SPLITS, BuildConfig
from model.data.build.pipeline import run
from model.training.frame_table import DatasetSelection, FrameTable
from model.variants import get_variant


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


@pytest.fixture(scope="module")
def table(tiny_dataset: Path, tmp_path_factory: pytest.TempPathFactory) -> FrameTable:
    """The tiny dataset's frames as the `test` variant trains on them (a pyramid cache per module)."""
    cache = tmp_path_factory.mktemp("pyramids")
    return FrameTable.load(
        [DatasetSelection(tiny_dataset, SPLITS)], get_variant("test").preprocess.pyramid, cache, log=False
    )


def _build_kit():
    """tests/build/conftest.py's ray-cast frames (a module of helpers, not fixtures of this folder)."""
    path = Path(__file__).resolve().parents[1] / "build" / "conftest.py"
    spec = importlib.util.spec_from_file_location("placerec_build_kit", path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # its dataclasses look their module up
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="session")
def tiny_room(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 7-Scenes-layout folder of 4 frames: A (x=0), B (x=2), C (x=4) facing a wall 3 m ahead, D facing
    away; coverage(C -> B) = 0.583, coverage(C -> A) = 0.167, 0 between D and the others."""
    kit = _build_kit()
    return kit.write_sevenscenes(tmp_path_factory.mktemp("room") / "room", kit.tiny_scene_frames())
