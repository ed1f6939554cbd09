"""The README's first command ends in `placerec serve`, and that command starts a working service.

Run as written, with only the environment a user could set (free ports, a temporary store); the
shipped model when present, else the test variant through PLACEREC_MODEL_DIR.
"""

from __future__ import annotations

import shlex
import subprocess
import sys
import time
from pathlib import Path

import httpx
import pytest
import server_process

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / ".ci"))

from quickstart import quickstart_commands  # noqa: E402

pytestmark = pytest.mark.slow


def test_readme_main_command_serves(model_dir: Path, shipped_model_dir: Path | None, tmp_path: Path) -> None:
    main = quickstart_commands(ROOT / "README.md")[0]
    serve = shlex.split(main.split("&&")[-1])
    assert serve[:2] == ["placerec", "serve"], main
    env = {"PLACEREC_STORE": str(tmp_path / "store"), "PLACEREC_HTTP_PORT": "0", "PLACEREC_GRPC_PORT": "0"}
    if shipped_model_dir is None:
        env["PLACEREC_MODEL_DIR"] = str(model_dir)
    process = subprocess.Popen(
        [*server_process.placerec_cli(), *serve[1:]],
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        env=server_process.quiet_env(env),
        text=True,
    )
    try:
        assert process.stdout is not None
        rest = process.stdout.readline().strip()
        grpc = process.stdout.readline().strip()
        assert rest.startswith("placerec: REST on http://127.0.0.1:") and grpc.startswith("placerec: gRPC on")
        url = rest.split(" on ", 1)[1]
        ready = None
        for _ in range(300):
            try:
                ready = httpx.get(url + "/readyz", timeout=2)
                if ready.status_code == 200:
                    break
            except httpx.HTTPError:
                pass
            time.sleep(0.2)
        assert ready is not None and ready.status_code == 200
        assert httpx.post(url + "/v1/maps", json={"map_id": "first"}, timeout=30).status_code == 201
        assert (tmp_path / "store" / "first").is_dir()
    finally:
        process.terminate()
        assert process.wait(timeout=30) == 0
        process.stdout.close()


def test_serve_without_a_model_says_what_to_do(tmp_path: Path) -> None:
    env = server_process.quiet_env({"PLACEREC_MODEL_DIR": str(tmp_path / "no-model")})
    cmd = [*server_process.placerec_cli(), "serve", "--store", str(tmp_path / "s"), "--http-port", "0"]
    done = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=120)
    assert done.returncode == 2
    assert "model folder" in done.stderr and "--model-dir" in done.stderr
