"""`placerec batch --engine ray` on TUM fr1/rpy (run by test_ray_engine.py in a loopback-only namespace):
killed part-way and rerun, its output equals the plain `placerec batch` (a server over gRPC) on the same
store, line for line, with no row duplicated or lost.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
import server_process
from namespace import require_namespace
from server_process import placerec_cli, quiet_env

SEQUENCE = "tum/rgbd_dataset_freiburg1_rpy"
QUERIES = ["--source", "tum", "--stride", "59", "--limit", "12"]  # 12 queries, between map frames


@pytest.fixture(scope="module")
def job(tmp_path_factory, shared_data: Path) -> tuple[Path, Path, Path]:
    """(store with map "desk": every 50th frame of fr1/rpy, the model folder, the sequence folder)."""
    require_namespace()
    from service.settings import shipped_model_dir

    model = shipped_model_dir()
    if not (model / "encoder.onnx").is_file():
        pytest.skip("the shipped model (model/weights/cpu_fast) is not present")
    store = tmp_path_factory.mktemp("ray-batch") / "store"
    sequence = shared_data / SEQUENCE
    subprocess.run(
        [
            *placerec_cli(),
            "ingest",
            str(sequence),
            "--map",
            "desk",
            "--source",
            "tum",
            "--stride",
            "50",
            "--store",
            str(store),
            "--model-dir",
            str(model),
            "--json",
        ],
        check=True,
        capture_output=True,
        env=quiet_env(),
        timeout=300,
    )
    return store, model, sequence


def _lines(path: Path) -> list[dict]:
    return [json.loads(line) for line in path.read_text().splitlines()]


def test_ray_batch_resumes_after_kill_and_equals_plain(job, tmp_path: Path) -> None:
    store, model, sequence = job
    ray_out = tmp_path / "ray.jsonl"
    ray_cmd = [
        *placerec_cli(),
        "batch",
        str(sequence),
        "--map",
        "desk",
        *QUERIES,
        "--engine",
        "ray",
        "--store",
        str(store),
        "--model-dir",
        str(model),
        "--num-cpus",
        "2",
        "--no-progress",
        "--out",
        str(ray_out),
        "--json",
    ]
    log = open(tmp_path / "ray-batch.log", "ab")  # noqa: SIM115
    first = subprocess.Popen(ray_cmd, stdout=log, stderr=log, env=quiet_env(), start_new_session=True)
    deadline = time.monotonic() + 240
    while time.monotonic() < deadline and first.poll() is None:
        if ray_out.is_file() and ray_out.read_bytes().count(b"\n") >= 2:
            break
        time.sleep(0.02)
    os.killpg(first.pid, signal.SIGKILL)  # the driver and its local Ray, mid-job
    first.wait(timeout=30)
    written = ray_out.read_bytes().count(b"\n")
    assert 2 <= written < 12, (
        f"the kill came after {written} of 12 lines; {(tmp_path / 'ray-batch.log').read_text()[-3000:]}"
    )

    rerun = subprocess.run(
        ray_cmd, capture_output=True, text=True, env=quiet_env(), timeout=300, start_new_session=True
    )
    assert rerun.returncode == 0, rerun.stderr[-3000:]
    summary = json.loads(rerun.stdout.strip().splitlines()[-1])
    assert summary["resumed_after"] >= written - 1 and summary["queries"] == 12
    ray_lines = _lines(ray_out)
    assert [line["index"] for line in ray_lines] == list(range(12))

    plain = server_process.start(store, model, tmp_path / "plain.log")
    try:
        plain_out = tmp_path / "plain.jsonl"
        done = subprocess.run(
            [
                *placerec_cli(),
                "batch",
                str(sequence),
                "--map",
                "desk",
                *QUERIES,
                "--url",
                plain.grpc_addr,
                "--no-progress",
                "--out",
                str(plain_out),
            ],
            capture_output=True,
            text=True,
            env=quiet_env(),
            timeout=300,
        )
        assert done.returncode == 0, done.stderr[-3000:]
    finally:
        server_process.stop(plain)
    plain_lines = _lines(plain_out)
    assert len(plain_lines) == 12
    for got, want in zip(ray_lines, plain_lines, strict=True):
        assert (got["index"], got["frame_id"], got["known_pose"]) == (
            want["index"],
            want["frame_id"],
            want["known_pose"],
        )
        assert got["status"] == want["status"] and got["map_version"] == want["map_version"]
        assert [m["frame_id"] for m in got["matches"]] == [m["frame_id"] for m in want["matches"]]
        np.testing.assert_allclose(
            [m["score"] for m in got["matches"]], [m["score"] for m in want["matches"]], atol=1e-5
        )
        if want["pose"] is None:
            assert got["pose"] is None
        else:
            np.testing.assert_allclose(got["pose"], want["pose"], atol=1e-6)
        assert got["reasons"] == want["reasons"]
    assert any(line["status"] == "LOCALIZED" for line in plain_lines)
