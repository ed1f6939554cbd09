"""The build from real readers (TUM, on the shared data) and from the synthetic generator."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from model.data.build.config import BuildConfig
from model.data.build.labelfile import read_labels
from model.data.build.pipeline import run
from model.data.build.records import load_records


@pytest.mark.data
def test_tum_scene_names_frames_as_the_reader_does(shared_data: Path, tmp_path: Path) -> None:
    folder = shared_data / "tum" / "rgbd_dataset_freiburg1_xyz_first10"
    if not folder.is_dir():
        pytest.skip(f"{folder} not found")
    out = tmp_path / "ds"
    report = run(BuildConfig(out=out, source="tum", inputs=(folder,), workers=1, progress=False))
    assert report.scenes[0].frames_in_source == 10
    labels = read_labels(out / "scenes" / folder.name)
    assert labels.scene == folder.name and labels.source == "tum"
    assert labels.frames[0].source_frame.startswith("depth/") and labels.frames[0].source_frame.endswith(
        ".png"
    )
    assert 1 <= len(labels.frames) <= 10
    records = load_records(out / "scenes" / folder.name)
    assert np.allclose(records.intrinsics[0], [517.3, 516.5, 318.6, 255.3])
    assert records.image_sizes[0].tolist() == [480, 640]


def test_synthetic_scenes_build_and_declare_their_similar_scenes(tmp_path: Path) -> None:
    pytest.importorskip("model.data.synthetic")
    out = tmp_path / "ds"
    cfg = BuildConfig(
        out=out, source="synthetic", synthetic_scenes=2, synthetic_frames=4, workers=1, progress=False
    )
    report = run(cfg)
    names = [r.name for r in report.scenes]
    assert len(names) == 2
    manifest = json.loads((out / "dataset.json").read_text())
    assert manifest["source"] == "synthetic" and manifest["counts"]["frames_in_sources"] == 8
    for name in names:
        labels = read_labels(out / "scenes" / name)
        assert labels.source == "synthetic"
        # Scene 0 of a run always has a variant, so the first two scenes are a similar pair.
        assert labels.similar_scenes == tuple(n for n in names if n != name)
    splits = json.loads((out / "splits.json").read_text())
    homes = {next((s for s in ("train", "val", "test") if n in splits[s]), "excluded") for n in names}
    assert len(homes) == 1 or "excluded" in homes  # a similar pair never straddles two splits
