"""The image definition, checked without Docker (which these machines lack): the final stage is slim,
non-root and installs the serving extras only; its CMD, run directly with the image's environment (store,
model and host pointed at test locations), serves, and its HEALTHCHECK command passes against it;
compose mounts a volume at the store path."""

from __future__ import annotations

import json
import os
import shlex
import subprocess
import sys
import time
from pathlib import Path

import httpx
import pytest
import server_process

ROOT = Path(__file__).resolve().parents[2]
DOCKERFILE = ROOT / "docker" / "Dockerfile"


def _instructions(text: str) -> list[tuple[str, str]]:
    """(INSTRUCTION, arguments) of a Dockerfile, continuation lines joined, comments dropped."""
    out: list[tuple[str, str]] = []
    pending = ""
    for raw in text.splitlines():
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        if line.endswith("\\"):
            pending += line[:-1] + " "
            continue
        line = pending + line
        pending = ""
        word, _, rest = line.partition(" ")
        out.append((word.upper(), rest.strip()))
    return out


def _final_stage() -> list[tuple[str, str]]:
    steps = _instructions(DOCKERFILE.read_text())
    last_from = max(i for i, (word, _) in enumerate(steps) if word == "FROM")
    return steps[last_from:]


def _env(stage: list[tuple[str, str]]) -> dict[str, str]:
    env: dict[str, str] = {}
    for word, rest in stage:
        if word == "ENV":
            for item in shlex.split(rest):
                key, _, value = item.partition("=")
                env[key] = value
    return env


def test_final_stage_is_slim_non_root_and_torch_free() -> None:
    stage = _final_stage()
    assert stage[0][1].startswith("python:3.11-slim")
    users = [rest for word, rest in stage if word == "USER"]
    assert users and users[-1] not in ("root", "0")
    text = DOCKERFILE.read_text()
    assert '".[serve]"' in text and "train" not in text and "torch" not in text.replace("no torch", "")
    assert any(word == "HEALTHCHECK" for word, _ in stage)
    # The build context holds what `pip install .` needs, setup.py (compiled kernels) included.
    copied = " ".join(rest for word, rest in _instructions(text) if word == "COPY")
    for needed in ("pyproject.toml", "setup.py", "README.md", "service", "model", "index", "proto"):
        assert needed in copied and f"!{needed}" in (ROOT / "docker" / "Dockerfile.dockerignore").read_text()
    env = _env(stage)
    assert env["PLACEREC_STORE"] == "/data" and env["PLACEREC_HOST"] == "0.0.0.0"


def test_compose_mounts_a_volume_at_the_store() -> None:
    import yaml

    compose = yaml.safe_load((ROOT / "docker" / "compose.yaml").read_text())
    service = compose["services"]["placerec"]
    store = _env(_final_stage())["PLACEREC_STORE"]
    volumes = [v.split(":") for v in service["volumes"]]
    assert any(target == store and name in compose["volumes"] for name, target in volumes)
    assert service["build"]["dockerfile"] == "docker/Dockerfile"


@pytest.mark.slow
def test_the_image_fails_closed_without_keys(tmp_path: Path) -> None:
    stage = _final_stage()
    cmd = json.loads(next(rest for word, rest in stage if word == "CMD"))
    image_env = _env(stage)
    assert image_env["PLACEREC_HOST"] == "0.0.0.0" and image_env["PLACEREC_AUTH"] == "required"
    env = server_process.quiet_env(
        {
            **image_env,
            "PLACEREC_STORE": str(tmp_path / "data"),
            "PLACEREC_HTTP_PORT": "0",
            "PLACEREC_GRPC_PORT": "0",
        }
    )
    result = subprocess.run(
        [*server_process.placerec_cli(), *cmd[1:]], capture_output=True, text=True, env=env, timeout=60
    )
    assert result.returncode == 2 and "Traceback" not in result.stderr
    assert "PLACEREC_API_KEY_FILE" in result.stderr and "PLACEREC_AUTH=off" in result.stderr


def test_compose_passes_a_key_file() -> None:
    import yaml

    compose = yaml.safe_load((ROOT / "docker" / "compose.yaml").read_text())
    service = compose["services"]["placerec"]
    target = service["environment"]["PLACEREC_API_KEY_FILE"]
    (secret,) = service["secrets"]
    assert target == f"/run/secrets/{secret}" and secret in compose["secrets"]


@pytest.mark.slow
def test_image_command_serves_and_its_healthcheck_passes(model_dir: Path, tmp_path: Path) -> None:
    stage = _final_stage()
    cmd = json.loads(next(rest for word, rest in stage if word == "CMD"))
    health = next(rest for word, rest in stage if word == "HEALTHCHECK")
    health_cmd = json.loads(health[health.index("CMD") + 3 :].strip())
    assert cmd[0] == "placerec"
    keys = tmp_path / "keys"
    keys.write_text("ops-k3y admin\n")  # the image refuses to start without keys (next test)
    env = server_process.quiet_env(
        {
            **_env(stage),
            # What the container's filesystem and network would give; ports 0 so the test never collides.
            "PLACEREC_STORE": str(tmp_path / "data"),
            "PLACEREC_MODEL_DIR": str(model_dir),
            "PLACEREC_HOST": "127.0.0.1",
            "PLACEREC_HTTP_PORT": "0",
            "PLACEREC_GRPC_PORT": "0",
            "PLACEREC_API_KEY_FILE": str(keys),
        }
    )
    process = subprocess.Popen(
        [*server_process.placerec_cli(), *cmd[1:]],
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        env=env,
        text=True,
    )
    try:
        assert process.stdout is not None
        line = process.stdout.readline().strip()
        assert line.startswith("placerec: REST on http://127.0.0.1:"), line
        port = line.rsplit(":", 1)[1]
        for _ in range(300):
            try:
                if httpx.get(f"http://127.0.0.1:{port}/readyz", timeout=2).status_code == 200:
                    break
            except httpx.HTTPError:
                pass
            time.sleep(0.2)
        probe = [sys.executable if health_cmd[0] == "python" else health_cmd[0], *health_cmd[1:]]
        result = subprocess.run(probe, env={**os.environ, "PLACEREC_HTTP_PORT": port}, timeout=30)
        assert result.returncode == 0
    finally:
        process.terminate()
        assert process.wait(timeout=30) == 0
        process.stdout.close()
    # With the server gone the same probe fails, so it does test something.
    failed = subprocess.run(
        probe, env={**os.environ, "PLACEREC_HTTP_PORT": port}, capture_output=True, timeout=30
    )
    assert failed.returncode != 0
