"""Helpers of the gRPC tests: the shared server's configuration, and starting/stopping `placerec serve`."""

from __future__ import annotations

import os
import queue
import re
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

ADMIN = "admin-key-0123"
READER = "reader-key-4567"
WRITER = "writer-key-89ab"  # may write maps whose name starts with "w-"
FOREIGN_MAP = "foreign"
MAX_BODY_BYTES = 8 * 1024 * 1024
MAX_FRAMES_PER_REQUEST = 8

_GRPC_LINE = re.compile(r"placerec: gRPC on (\S+):(\d+)")
_REST_LINE = re.compile(r"placerec: REST on (http://\S+)")


def quiet_env() -> dict[str, str]:
    """The environment for child processes: one thread per numeric library (2 shared cores)."""
    env = dict(os.environ)
    env.update(OMP_NUM_THREADS="1", MKL_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1")
    return env


def placerec_cli() -> list[str]:
    """The console script as a command (the interpreter's own, so the test's environment is used)."""
    return [sys.executable, "-m", "service.cli.app"]


def write_foreign_map(store: Path) -> None:
    """A map whose records another model encoded: the service must refuse to serve it."""
    from index import MapConfig, MapStore

    MapStore(store).create_map(
        FOREIGN_MAP,
        MapConfig(model_fingerprint="another-model", descriptor_dim=256, num_centres=100, centre_dim=16),
    )


@dataclass
class ServerProcess:
    """A running `placerec serve`: its gRPC address, REST base URL, and the file its log goes to."""

    proc: subprocess.Popen
    grpc_url: str
    rest_url: str
    log_path: Path

    def log_text(self) -> str:
        return self.log_path.read_text(encoding="utf-8", errors="replace")

    def wait_for_log(self, pattern: str, timeout: float = 20.0) -> str:
        """Wait until the server log has a line matching ``pattern``; returns that line."""
        regex = re.compile(pattern)
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            for line in self.log_text().splitlines():
                if regex.search(line):
                    return line
            time.sleep(0.1)
        raise AssertionError(f"no server log line matches {pattern!r}:\n{self.log_text()[-3000:]}")


def start_server(
    store: Path, model: Path, log_path: Path, extra_env: dict[str, str], workers: int = 2
) -> ServerProcess:
    """Start `placerec serve` on free ports and wait until it prints both addresses."""
    env = quiet_env() | extra_env
    log = log_path.open("w", encoding="utf-8")
    cmd = [*placerec_cli(), "serve", "--store", str(store), "--host", "127.0.0.1", "--http-port", "0"]
    cmd += ["--grpc-port", "0", "--model-dir", str(model), "--workers", str(workers)]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=log, text=True, env=env)
    lines: queue.Queue[str | None] = queue.Queue()

    def pump() -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            lines.put(line)
        lines.put(None)

    threading.Thread(target=pump, daemon=True).start()
    grpc_url = rest_url = None
    deadline = time.monotonic() + 180
    while (grpc_url is None or rest_url is None) and time.monotonic() < deadline:
        try:
            line = lines.get(timeout=1.0)
        except queue.Empty:
            continue
        if line is None:
            break
        if m := _GRPC_LINE.search(line):
            grpc_url = f"{m.group(1)}:{m.group(2)}"
        if m := _REST_LINE.search(line):
            rest_url = m.group(1)
    if grpc_url is None or rest_url is None:
        proc.kill()
        proc.wait()
        raise RuntimeError(f"placerec serve did not start:\n{log_path.read_text()[-3000:]}")
    return ServerProcess(proc, grpc_url, rest_url, log_path)


def stop_server(server: ServerProcess) -> None:
    """SIGTERM (graceful stop), then kill if it lingers."""
    server.proc.send_signal(signal.SIGTERM)
    try:
        server.proc.wait(timeout=30)
    except subprocess.TimeoutExpired:
        server.proc.kill()
        server.proc.wait()


def corner_depth_png(width: int = 80, height: int = 60, shift: float = 0.0) -> bytes:
    """A 16-bit PNG (millimetres) of a room corner seen by a camera with `intrinsics_for(width, height)`:
    a floor 1 m below, a wall 3 m ahead and a side wall 1.5 m left (shifted sideways by `shift` metres)."""
    import io

    import numpy as np
    from PIL import Image

    fx, fy, cx, cy = intrinsics_for(width, height)
    u, v = np.meshgrid(np.arange(width), np.arange(height))
    rays = np.stack([(u - cx) / fx, (v - cy) / fy, np.ones_like(u, dtype=float)], axis=-1)
    depth = np.full((height, width), np.inf)
    for axis, offset in ((1, 1.0), (2, 3.0), (0, -1.5 - shift)):
        with np.errstate(divide="ignore", invalid="ignore"):
            t = offset / rays[..., axis]
        t[(t <= 0) | ~np.isfinite(t)] = np.inf
        depth = np.minimum(depth, t)
    depth_mm = np.clip(np.where(np.isfinite(depth), depth * 1000.0, 0), 0, 65535).astype(np.uint16)
    buffer = io.BytesIO()
    Image.fromarray(depth_mm).save(buffer, format="PNG")
    return buffer.getvalue()


def intrinsics_for(width: int, height: int) -> tuple[float, float, float, float]:
    """Pinhole intrinsics with a 60-degree-ish field of view for an image of that size."""
    return (width * 0.9, width * 0.9, (width - 1) / 2.0, (height - 1) / 2.0)


def identity_pose(x: float = 0.0) -> list[float]:
    """A camera->map pose translated by x metres (16 numbers, row-major)."""
    return [1.0, 0.0, 0.0, x, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0]


def corner_frame(frame_id: str = "", shift: float = 0.0, pose: bool = True):
    """A valid placerec.v1.Frame (depth only, 80 x 60) of the corner scene."""
    from proto.placerec.v1 import placerec_pb2 as pb

    fx, fy, cx, cy = intrinsics_for(80, 60)
    return pb.Frame(
        frame_id=frame_id,
        depth=corner_depth_png(shift=shift),
        depth_scale=1000.0,
        intrinsics=pb.Intrinsics(fx=fx, fy=fy, cx=cx, cy=cy),
        pose=identity_pose(shift) if pose else [],
    )
