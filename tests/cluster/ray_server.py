"""`placerec serve --engine ray` as a test process (its own session, so a stop takes Ray's processes too)."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import time
from pathlib import Path

import httpx
from server_process import Server, placerec_cli, quiet_env

_REST = re.compile(r"^placerec: REST on (http://\S+)$")


def start_ray_server(
    store: Path,
    model_dir: Path,
    log: Path,
    args: list[str],
    env: dict[str, str] | None = None,
    timeout_s: float = 300.0,
) -> Server:
    """Start `placerec serve --engine ray ARGS` on a free port; return once /readyz answers 200."""
    cmd = [
        *placerec_cli(),
        "serve",
        "--engine",
        "ray",
        "--no-grpc",
        "--store",
        str(store),
        "--model-dir",
        str(model_dir),
        "--host",
        "127.0.0.1",
        "--http-port",
        "0",
        *args,
    ]
    log_file = open(log, "ab")  # noqa: SIM115 (owned by the process for its lifetime)
    process = subprocess.Popen(
        cmd, stdout=subprocess.PIPE, stderr=log_file, env=quiet_env(env), text=True, start_new_session=True
    )
    deadline = time.monotonic() + timeout_s
    assert process.stdout is not None
    url = None
    while url is None:
        line = process.stdout.readline()
        if not line:
            process.wait(timeout=30)
            raise RuntimeError(
                f"serve --engine ray exited with {process.returncode}:\n{log.read_text()[-4000:]}"
            )
        if m := _REST.match(line.strip()):
            url = m.group(1)
        if time.monotonic() > deadline:
            stop_ray_server(Server(process, "", None, log))
            raise RuntimeError("serve --engine ray did not print its address in time")
    server = Server(process, url, None, log)
    while time.monotonic() < deadline:
        try:
            if httpx.get(url + "/readyz", timeout=10).status_code == 200:
                return server
        except httpx.HTTPError:
            pass
        time.sleep(0.5)
    stop_ray_server(server)
    raise RuntimeError("serve --engine ray did not become ready in time")


def stop_ray_server(server: Server, timeout_s: float = 60.0) -> int:
    """SIGTERM (the command removes its Serve app and stops its local Ray), then SIGKILL what is left."""
    if server.process.poll() is None:
        server.process.send_signal(signal.SIGTERM)
        try:
            server.process.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            server.process.kill()
            server.process.wait(timeout=10)
    try:
        os.killpg(server.process.pid, signal.SIGKILL)  # Ray workers left behind in the session, if any
    except ProcessLookupError:
        pass
    return server.process.returncode
