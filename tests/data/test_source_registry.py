"""The reader registry: names, options by keyword, clear errors, extension."""

from __future__ import annotations

from pathlib import Path

import pytest

from model.data.errors import UnknownSourceError
from model.data.sources import SOURCES, FrameSource, SourceSpec, open_source


def test_registered_names() -> None:
    assert {"tum", "7scenes", "redwood", "scannet", "arkit"} <= set(SOURCES)


def test_unknown_name_lists_the_choices(tmp_path: Path) -> None:
    with pytest.raises(UnknownSourceError) as info:
        open_source("kitti", tmp_path)
    assert isinstance(info.value, KeyError)
    message = str(info.value)
    assert "unknown source 'kitti'" in message and "7scenes, arkit, redwood, scannet, tum" in message


def test_unknown_option_lists_the_accepted_ones(tmp_path: Path) -> None:
    with pytest.raises(TypeError, match="no option.*'colour'.*load_color"):
        open_source("redwood", tmp_path, colour=False)


def test_every_source_opens_a_written_dataset_with_keyword_options(tmp_path: Path, writers) -> None:
    cases = {
        "tum": writers.tum(tmp_path / "t").root,
        "7scenes": writers.sevenscenes(tmp_path / "s").root,
        "redwood": writers.redwood(tmp_path / "r").root,
        "scannet": writers.sens(tmp_path / "scene0000_00" / "scene0000_00.sens").root.parent,
        "arkit": writers.arkit(tmp_path / "a").root,
    }
    for name, path in cases.items():
        source = open_source(name, path, load_color=False)
        assert isinstance(source, FrameSource) and len(source) > 0, name
        frame = next(iter(source))
        assert frame.color is None and frame.pose.shape == (4, 4), name
        assert repr(source).startswith(type(source).__name__)


def test_register_source(tmp_path: Path, writers, monkeypatch: pytest.MonkeyPatch) -> None:
    import model.data.sources as sources

    monkeypatch.setattr(sources, "SOURCES", dict(sources.SOURCES))  # the real registry is left untouched
    spec = SourceSpec(SOURCES["redwood"].opener, SOURCES["redwood"].options, "another name for redwood")
    sources.register_source("synthetic-test", spec)
    assert len(sources.open_source("synthetic-test", writers.redwood(tmp_path / "r").root)) == 4
    with pytest.raises(ValueError, match="already registered"):
        sources.register_source("synthetic-test", spec)
    sources.register_source("synthetic-test", spec, replace=True)
    assert "synthetic-test" not in SOURCES
