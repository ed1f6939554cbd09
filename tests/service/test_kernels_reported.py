"""/readyz, the startup log and `placerec version` say which compiled kernels of model.geometry run.

All three read model.geometry.fastgeom.kernels_in_use(); PLACEREC_NO_KERNELS=1 switches the kernels off
(the numpy path, as on a machine where they were never built).
"""

from __future__ import annotations

import importlib.util
import subprocess
from pathlib import Path

import httpx
import pytest
import server_process
from server_process import placerec_cli, quiet_env

from model.geometry.fastgeom import kernels_in_use

NONE_IN_USE = {"_fastgeom": False, "_fastcloud": False}


def _built() -> dict[str, bool]:
    """Which extensions a fresh process without PLACEREC_NO_KERNELS loads: those that are built."""
    return {name: importlib.util.find_spec(f"model.geometry.{name}") is not None for name in NONE_IN_USE}


def _version(extra: dict[str, str] | None = None) -> list[str]:
    out = subprocess.run(
        [*placerec_cli(), "version"],
        capture_output=True,
        text=True,
        check=True,
        env=quiet_env(extra),
        timeout=120,
    )
    return out.stdout.splitlines()


def test_version_names_the_compiled_kernels_in_use() -> None:
    built = [name for name, ok in _built().items() if ok]
    lines = _version()
    assert len(lines) == 2 and lines[0].count(".") >= 1
    assert lines[1].startswith(f"compiled kernels: {', '.join(built) or 'none'}")
    assert _version({"PLACEREC_NO_KERNELS": "1"})[1] == (
        "compiled kernels: none (numpy path for _fastgeom, _fastcloud)"
    )


def test_readyz_reports_the_kernels_of_the_process(client) -> None:
    ready = client.get("/readyz").json()
    assert ready["compiled_kernels"] == kernels_in_use()


@pytest.mark.slow
def test_a_server_without_kernels_says_so_in_readyz_and_its_log(model_dir: Path, tmp_path: Path) -> None:
    log = tmp_path / "serve.log"
    server = server_process.start(
        tmp_path / "store", model_dir, log, env={"PLACEREC_NO_KERNELS": "1"}, args=["--no-grpc"]
    )
    try:
        ready = httpx.get(server.rest_url + "/readyz", timeout=30).json()
    finally:
        server_process.stop(server)
    assert ready["compiled_kernels"] == NONE_IN_USE
    assert f"compiled kernels in use: {NONE_IN_USE}" in log.read_text()
