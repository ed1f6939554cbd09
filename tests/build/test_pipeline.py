"""The whole build on a tiny hand-made scene: labels as computed by hand, the exact labels.json schema,
memory-mappable records, idempotent re-runs."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from model.data.build.config import BuildConfig, LabelConfig
from model.data.build.labelfile import SceneLabels, read_labels
from model.data.build.pipeline import run
from model.data.build.records import load_records
from model.data.build.stats import coverage_histogram, dataset_stats


@pytest.fixture
def tiny(tmp_path: Path, kit) -> tuple[Path, Path]:
    """(input folder 'tinyroom' in 7-Scenes layout, output folder)."""
    return kit.write_sevenscenes(tmp_path / "tinyroom", kit.tiny_scene_frames()), tmp_path / "ds"


def _cfg(folder: Path, out: Path, **kwargs) -> BuildConfig:
    return BuildConfig(out=out, source="7scenes", inputs=(folder,), workers=1, progress=False, **kwargs)


def test_tiny_scene_labels_match_the_hand_computed_values(tiny) -> None:
    folder, out = tiny
    report = run(_cfg(folder, out))
    assert [r.status for r in report.scenes] == ["built"]
    scene = out / "scenes" / "tinyroom"
    labels = read_labels(scene)
    # All four frames are keyframes: IoU(A, B) = IoU(B, C) = 2.8 / 6.8 = 0.41 < 0.5, D sees elsewhere.
    assert [f.source_frame for f in labels.frames] == [f"frame-{n:06d}" for n in range(4)]
    a, b, c, d = (f.id for f in labels.frames)
    assert labels.keyframes == (a, b, c, d)
    expected = np.array(
        [
            [1, 2.8 / 4.8, 0.8 / 4.8, 0],
            [2.8 / 4.8, 1, 2.8 / 4.8, 0],
            [0.8 / 4.8, 2.8 / 4.8, 1, 0],
            [0, 0, 0, 1],
        ]
    )
    assert np.allclose(np.load(scene / "coverage.npy"), expected, atol=0.02)
    by_id = {f.id: f for f in labels.frames}
    # T_p = 0.2, T_n = 0.01: c(A->C) = 0.167 lies in between and is ignored.
    assert by_id[a].positives == (b,) and by_id[a].negatives == (d,)
    assert by_id[b].positives == (a, c) and by_id[b].negatives == (d,)
    assert by_id[c].positives == (b,) and by_id[c].negatives == (d,)
    assert by_id[d].positives == () and by_id[d].negatives == (a, b, c)
    # Dominating set of the positive graph A-B-C plus the isolated D.
    database = set(labels.database)
    assert d in database
    assert all(f in database or set(by_id[f].positives) & database for f in (a, b, c))
    assert len(database) <= 3
    assert labels.scene == "tinyroom" and labels.source == "7scenes" and labels.similar_scenes == ()
    np.testing.assert_allclose(np.array(by_id[b].pose).reshape(4, 4)[:3, 3], [2.0, 0.0, 0.0], atol=1e-6)


def test_labels_json_has_exactly_the_schema(tiny) -> None:
    folder, out = tiny
    run(_cfg(folder, out))
    data = json.loads((out / "scenes" / "tinyroom" / "labels.json").read_text())
    assert list(data) == ["scene", "source", "similar_scenes", "frames", "keyframes", "database"]
    assert isinstance(data["scene"], str) and isinstance(data["source"], str)
    assert isinstance(data["similar_scenes"], list)
    ids = [frame["id"] for frame in data["frames"]]
    for frame in data["frames"]:
        assert list(frame) == ["id", "source_frame", "pose", "positives", "negatives"]
        assert isinstance(frame["id"], str) and isinstance(frame["source_frame"], str)
        assert len(frame["pose"]) == 16 and all(isinstance(v, float) for v in frame["pose"])
        assert set(frame["positives"]) <= set(ids) and set(frame["negatives"]) <= set(ids)
        assert frame["id"] not in frame["positives"] + frame["negatives"]
    assert set(data["keyframes"]) <= set(ids) and set(data["database"]) <= set(data["keyframes"])
    assert SceneLabels.from_json(data).to_json() == data
    with pytest.raises(ValueError, match="unexpected"):
        SceneLabels.from_json({**data, "extra": 1})


def test_records_load_memory_mapped_with_the_documented_shapes(tiny) -> None:
    folder, out = tiny
    run(_cfg(folder, out))
    scene = out / "scenes" / "tinyroom"
    records = load_records(scene)
    assert isinstance(records.points, np.memmap)
    assert records.points.shape == (4, 3000, 3) and records.points.dtype == np.float32
    assert records.normals.shape == (4, 3000, 3) and records.normals.dtype == np.float16
    assert records.colors.shape == (4, 3000, 3) and records.colors.dtype == np.uint8
    assert records.poses.shape == (4, 4, 4) and records.intrinsics.shape == (4, 4)
    assert records.ids.tolist() == list(read_labels(scene).keyframes)
    assert records.source_frames.tolist() == [f"frame-{n:06d}" for n in range(4)]
    assert np.allclose(records.intrinsics[0], [100.0, 100.0, 79.5, 59.5])
    points = records.network_points(0)
    assert points.shape == (3000, 9)
    assert np.allclose(points[:, 2], 3.025, atol=2e-3)  # camera frame: the wall 3.025 m ahead
    assert np.allclose(np.abs(points[:, 5]), 1.0, atol=1e-2)  # its normal along the optical axis
    assert 0.0 <= points[:, 6:].min() and points[:, 6:].max() <= 1.0


def test_rerun_skips_finished_scenes_and_rebuilds_changed_ones(tiny) -> None:
    folder, out = tiny
    run(_cfg(folder, out))
    labels_file = out / "scenes" / "tinyroom" / "labels.json"
    stamp = labels_file.stat().st_mtime_ns
    again = run(_cfg(folder, out))
    assert [r.status for r in again.scenes] == ["skipped"]
    assert again.scenes[0].keyframes == 4
    assert labels_file.stat().st_mtime_ns == stamp
    changed = run(_cfg(folder, out, labels=LabelConfig(positive=0.5)))
    assert [r.status for r in changed.scenes] == ["rebuilt"]
    assert not [p for p in (out / "scenes").iterdir() if p.name.startswith(".")]
    manifest = json.loads((out / "dataset.json").read_text())
    assert manifest["thresholds"]["T_p"] == 0.5 and manifest["counts"]["keyframes"] == 4


def test_similar_scenes_are_declared_and_a_change_only_rewrites_the_labels(tmp_path: Path, kit) -> None:
    frames = kit.tiny_scene_frames()
    one = kit.write_sevenscenes(tmp_path / "room_a", frames[:2])
    two = kit.write_sevenscenes(tmp_path / "room_b", frames[1:3])
    out = tmp_path / "ds"
    cfg = BuildConfig(out=out, source="7scenes", inputs=(one, two), workers=1, progress=False)
    run(cfg)
    assert read_labels(out / "scenes" / "room_a").similar_scenes == ()
    report = run(BuildConfig(**{**cfg.__dict__, "similar": (("room_a", "room_b"),)}))
    assert [r.status for r in report.scenes] == ["relabelled", "relabelled"]
    assert read_labels(out / "scenes" / "room_a").similar_scenes == ("room_b",)
    assert read_labels(out / "scenes" / "room_b").similar_scenes == ("room_a",)
    splits = json.loads((out / "splits.json").read_text())
    assert splits["train"] == ["room_a", "room_b"]  # one group: train only


def test_stats_count_the_dataset_and_draw_the_histogram(tiny) -> None:
    folder, out = tiny
    run(_cfg(folder, out))
    stats = dataset_stats(out)
    assert (stats.scenes, stats.frames, stats.keyframes, stats.frames_in_sources) == (1, 4, 4, 4)
    assert stats.mean_positives == pytest.approx(4 / 4)  # A:1, B:2, C:1, D:0
    assert stats.no_positive_share == pytest.approx(0.25)
    assert stats.coverage_pairs == 12
    png = coverage_histogram(out)
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
