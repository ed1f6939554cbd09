"""`placerec dataset build|stats` from the command line: clear errors (exit 2), no partial scene folders."""

from __future__ import annotations

import json
from pathlib import Path

from typer.testing import CliRunner

from service.cli.app import app

runner = CliRunner()


def _scene_folders(out: Path) -> list[str]:
    scenes = out / "scenes"
    return sorted(p.name for p in scenes.iterdir()) if scenes.is_dir() else []


def test_missing_input_is_a_clear_error(tmp_path: Path) -> None:
    out = tmp_path / "ds"
    result = runner.invoke(
        app, ["dataset", "build", "--source", "7scenes", str(tmp_path / "nope"), "--out", str(out)]
    )
    assert result.exit_code == 2
    assert "error:" in result.output and "nope" in result.output
    assert "Traceback" not in result.output
    assert _scene_folders(out) == []


def test_corrupt_frame_leaves_no_partial_scene_folder(tmp_path: Path, kit) -> None:
    frames = kit.tiny_scene_frames()
    good = kit.write_sevenscenes(tmp_path / "good", frames)
    bad = kit.write_sevenscenes(tmp_path / "bad", frames)
    (bad / "seq-01" / "frame-000002.depth.png").write_bytes(b"\x89PNG\r\n\x1a\nnot really a png")
    out = tmp_path / "ds"
    args = [
        "dataset",
        "build",
        "--source",
        "7scenes",
        str(good),
        str(bad),
        "--out",
        str(out),
        "--workers",
        "1",
    ]
    result = runner.invoke(app, args)
    assert result.exit_code == 2, result.output
    assert "frame-000002.depth.png" in result.output and "cannot decode" in result.output
    assert "Traceback" not in result.output
    # The good scene is complete, the bad one absent, and no temporary folder is left.
    assert _scene_folders(out) == ["good"]
    assert (out / "scenes" / "good" / "labels.json").is_file()


def test_parallel_build_reports_errors_from_the_workers(tmp_path: Path, kit) -> None:
    frames = kit.tiny_scene_frames()[:2]
    good = kit.write_sevenscenes(tmp_path / "good", frames)
    bad = kit.write_sevenscenes(tmp_path / "bad", frames)
    (bad / "seq-01" / "frame-000001.depth.png").write_bytes(b"garbage")
    out = tmp_path / "ds"
    args = [
        "dataset",
        "build",
        "--source",
        "7scenes",
        str(good),
        str(bad),
        "--out",
        str(out),
        "--workers",
        "2",
    ]
    result = runner.invoke(app, args)
    assert result.exit_code == 2, result.output
    assert "frame-000001.depth.png" in result.output
    assert "bad" not in _scene_folders(out)
    assert not [name for name in _scene_folders(out) if name.startswith(".")]


def test_bad_requests_are_clear_errors(tmp_path: Path, kit) -> None:
    folder = kit.write_sevenscenes(tmp_path / "room", kit.tiny_scene_frames()[:2])
    base = [
        "dataset",
        "build",
        "--source",
        "7scenes",
        str(folder),
        "--out",
        str(tmp_path / "ds"),
        "--workers",
        "1",
    ]
    for extra, message in [
        (["--similar", "room,elsewhere"], "unknown scene"),
        (["--split", "room=holdout"], "one of"),
        (["--positive-threshold", "0.001"], "T_n <= T_p"),
    ]:
        result = runner.invoke(app, base + extra)
        assert result.exit_code == 2, (extra, result.output)
        assert message in result.output and "Traceback" not in result.output
    result = runner.invoke(
        app, ["dataset", "build", "--source", "nosuch", str(folder), "--out", str(tmp_path / "x")]
    )
    assert result.exit_code == 2 and "unknown source" in result.output
    result = runner.invoke(app, ["dataset", "stats", str(tmp_path / "nothing")])
    assert result.exit_code == 2 and "not a built dataset" in result.output


def test_build_then_stats_from_the_cli(tmp_path: Path, kit) -> None:
    folder = kit.write_sevenscenes(tmp_path / "room", kit.tiny_scene_frames())
    out = tmp_path / "ds"
    result = runner.invoke(
        app,
        [
            "dataset",
            "build",
            "--source",
            "7scenes",
            str(folder),
            "--out",
            str(out),
            "--workers",
            "1",
            "--json",
        ],
    )
    assert result.exit_code == 0, result.output
    summary = json.loads(result.output)
    assert summary["scenes"][0]["keyframes"] == 4 and "preprocess" in summary["stage_seconds"]
    result = runner.invoke(app, ["dataset", "stats", str(out)])
    assert result.exit_code == 0, result.output
    assert "frames (keyframes): 4" in result.output and "mean positives per frame: 1.00" in result.output
    assert (out / "coverage_hist.png").is_file()
