"""A real `placerec serve` process on 127.0.0.1 with free ports, for the end-to-end tests."""

from __future__ import annotations

import os
import re
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import httpx

_REST = re.compile(r"^placerec: REST on (http://\S+)$")
_GRPC = re.compile(r"^placerec: gRPC on (\S+)$")


def placerec_cli() -> list[str]:
    """The console script, or `python -m` of its module when the script is not on PATH."""
    exe = shutil.which("placerec")
    return [exe] if exe else [sys.executable, "-c", "from service.cli.app import main; main()"]


def quiet_env(extra: dict[str, str] | None = None) -> dict[str, str]:
    """The test environment for a child process: one thread per numeric library, plus `extra`."""
    env = dict(os.environ)
    env.update({"OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"})
    for key in [k for k in env if k.startswith("PLACEREC_") and k != "PLACEREC_SHARED_DATA"]:
        del env[key]
    env.update(extra or {})
    return env


@dataclass
class Server:
    """A running server: its process, REST base URL, gRPC address and log file."""

    process: subprocess.Popen
    rest_url: str
    grpc_addr: str | None
    log: Path


def start(
    store: Path,
    model_dir: Path,
    log: Path,
    *,
    env: dict[str, str] | None = None,
    args: list[str] | None = None,
    timeout_s: float = 120.0,
) -> Server:
    """Start `placerec serve` on port 0 and wait until its /readyz answers 200."""
    cmd = [
        *placerec_cli(),
        "serve",
        "--store",
        str(store),
        "--model-dir",
        str(model_dir),
        "--host",
        "127.0.0.1",
        "--http-port",
        "0",
        "--grpc-port",
        "0",
        *(args or []),
    ]
    log_file = open(log, "ab")  # noqa: SIM115 (owned by the process for its lifetime)
    process = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=log_file, env=quiet_env(env), text=True)
    rest_url = grpc_addr = None
    deadline = time.monotonic() + timeout_s
    assert process.stdout is not None
    while rest_url is None or (grpc_addr is None and "--no-grpc" not in (args or [])):
        line = process.stdout.readline()
        if not line:
            process.wait(timeout=10)
            raise RuntimeError(f"placerec serve exited with {process.returncode}:\n{log.read_text()[-3000:]}")
        if m := _REST.match(line.strip()):
            rest_url = m.group(1)
        if m := _GRPC.match(line.strip()):
            grpc_addr = m.group(1)
        if time.monotonic() > deadline:
            process.kill()
            raise RuntimeError("placerec serve did not print its ports in time")
    server = Server(process, rest_url, grpc_addr, log)
    while time.monotonic() < deadline:
        try:
            if httpx.get(rest_url + "/readyz", timeout=5).status_code == 200:
                return server
        except httpx.HTTPError:
            pass
        time.sleep(0.2)
    stop(server)
    raise RuntimeError("placerec serve did not become ready in time")


def stop(server: Server, timeout_s: float = 30.0) -> int:
    """SIGTERM, wait; SIGKILL when it does not stop. Returns the exit status."""
    if server.process.poll() is None:
        server.process.send_signal(signal.SIGTERM)
        try:
            server.process.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            server.process.kill()
            server.process.wait(timeout=10)
    if server.process.stdout is not None:
        server.process.stdout.close()
    return server.process.returncode
