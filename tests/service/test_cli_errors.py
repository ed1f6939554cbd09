"""`placerec` as a user runs it (a subprocess): real 7-Scenes ground truth ingests, and bad input of
representative commands ends with one `error:` line and a non-zero exit, never a traceback."""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from server_process import placerec_cli, quiet_env

LOUNGE = "7scenes_layout/3dmatch_lounge"


def _run(*args: str, timeout: float = 180.0) -> subprocess.CompletedProcess:
    return subprocess.run(
        [*placerec_cli(), *args], capture_output=True, text=True, env=quiet_env(), timeout=timeout
    )


def _assert_one_line_error(result: subprocess.CompletedProcess, code: int, *needles: str) -> None:
    assert result.returncode == code, (result.returncode, result.stderr)
    assert "Traceback" not in result.stderr and "Traceback" not in result.stdout
    lines = [line for line in result.stderr.splitlines() if line.startswith(("error:", "placerec:"))]
    assert len(lines) == 1, result.stderr
    for needle in needles:
        assert needle in lines[0], lines[0]


def _lounge_copy(shared_data: Path, root: Path, scale: float, frames: int = 3) -> Path:
    """The first frames of the shared lounge in the 7-Scenes layout, rotations scaled by `scale`."""
    source = shared_data / LOUNGE
    (root / "seq-01").mkdir(parents=True)
    shutil.copy(source / "camera-intrinsics.txt", root)
    for n in range(frames):
        for suffix in ("color.png", "depth.png"):
            shutil.copy(source / "seq-01" / f"frame-{n:06d}.{suffix}", root / "seq-01")
        pose = np.loadtxt(source / "seq-01" / f"frame-{n:06d}.pose.txt")
        pose[:3, :3] *= scale
        np.savetxt(root / "seq-01" / f"frame-{n:06d}.pose.txt", pose, fmt="%.8f")
    return root


@pytest.mark.slow
@pytest.mark.data
def test_ingest_7scenes_with_original_determinants(
    shared_data: Path, model_dir: Path, tmp_path: Path
) -> None:
    data = _lounge_copy(shared_data, tmp_path / "lounge", 0.9995 ** (1 / 3))
    det = np.linalg.det(np.loadtxt(data / "seq-01" / "frame-000000.pose.txt")[:3, :3])
    assert abs(det - 0.9995) < 1e-5  # the lounge files are rigid to ~3e-6
    store = ["--store", str(tmp_path / "store"), "--model-dir", str(model_dir)]
    result = _run("ingest", str(data), "--map", "lounge", "--source", "7scenes", "--json", *store)
    assert result.returncode == 0, result.stderr
    summary = json.loads(result.stdout)
    assert summary["stored"] == 3 and summary["rejected"] == []


@pytest.mark.slow
@pytest.mark.data
def test_a_pose_beyond_the_tolerance_is_one_line(shared_data: Path, tmp_path: Path) -> None:
    data = _lounge_copy(shared_data, tmp_path / "lounge", 1.05, frames=1)
    for command in ("ingest", "localize"):
        result = _run(command, str(data), "--map", "m", "--source", "7scenes", "--store", str(tmp_path / "s"))
        _assert_one_line_error(result, 2, "frame-000000.pose.txt", "determinant is 1.157")
    as_json = _run(
        "ingest", str(data), "--map", "m", "--source", "7scenes", "--store", str(tmp_path / "s"), "--json"
    )
    assert as_json.returncode == 2 and "Traceback" not in as_json.stderr
    summary = json.loads(as_json.stdout)
    assert summary["ok"] is False and "determinant is 1.157" in summary["error"]


@pytest.mark.slow
def test_a_store_path_that_is_a_file_is_one_line(tmp_path: Path) -> None:
    not_a_folder = tmp_path / "file.txt"
    not_a_folder.write_text("x")
    _assert_one_line_error(_run("maps", "show", "m", "--store", str(not_a_folder)), 2, "file.txt")


@pytest.mark.slow
def test_serve_with_a_key_file_without_keys_refuses_to_start(tmp_path: Path) -> None:
    keys = tmp_path / "keys.txt"
    keys.write_text("# the keys go here\n\n   # none yet\n")
    result = _run(
        "serve",
        "--api-key-file",
        str(keys),
        "--store",
        str(tmp_path / "s"),
        "--host",
        "127.0.0.1",
        "--http-port",
        "0",
        "--grpc-port",
        "0",
        timeout=60,
    )
    _assert_one_line_error(result, 2, "keys.txt", "no API key")
