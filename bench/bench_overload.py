"""Overload on loopback: `python bench/bench_overload.py [--seconds 20] [--factor 4] [--model-dir DIR]`.

Starts a real `placerec serve` (127.0.0.1, free ports, `--workers` recognizer threads, the default
admission limits unless `--queue-limit` is given), ingests `--map-frames` real TUM fr1/rpy frames (every
6th) and queries it with real TUM fr1/xyz frames encoded as a client sends them (bodies prepared before
the clock starts):

  1. sustainable rate: `--workers` clients, each localizing in a loop for `--calibrate` seconds;
  2. overload: an open loop offering `--factor` times that rate for `--seconds` seconds (requests are
     sent on schedule whether or not earlier ones were answered), while a probe GETs /healthz every
     20 ms on its own connection and the server's RSS is sampled every 0.2 s.

Prints the figures as JSON: the counts of 200 / 503 / other statuses and of requests without an
answer (transport errors, client timeouts of `--timeout` s), /healthz p50/p99/max, the server's peak
RSS (VmHWM) and RSS before the load, and whether the targets hold (/healthz p99 <= 50 ms, every
request answered, no 5xx but 503). The model is `--model-dir`, else the shipped cpu model, else the
`cpu` variant exported with random weights (same graphs and cost; scores mean nothing).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import sys
import tempfile
import threading
import time
from collections import Counter
from pathlib import Path

import httpx
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "bench"))
sys.path.insert(0, str(ROOT / "tests" / "service"))

import server_process  # noqa: E402
from bench_localize import (  # noqa: E402
    MAP,
    MAP_SEQUENCE,
    QUERY_SEQUENCE,
    ingest_map_sequence,
    model_folder,
    source_frames,  # noqa: E402
)
from wire_frames import frame_body, query_of  # noqa: E402

HEADERS = {"content-type": "application/json"}


def proc_kb(pid: int, field: str) -> int:
    """A `/proc/PID/status` memory field (VmRSS, VmHWM) in kB."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith(field + ":"):
            return int(line.split()[1])
    raise KeyError(field)


def sustainable_rate(url: str, bodies: list[bytes], clients: int, seconds: float) -> float:
    """Localize answers per second with `clients` closed-loop clients."""
    done = [0] * clients
    end = time.perf_counter() + seconds

    def loop(k: int) -> None:
        with httpx.Client(base_url=url, timeout=120) as http:
            i = k
            while time.perf_counter() < end:
                reply = http.post(
                    f"/v1/maps/{MAP}/localize", content=bodies[i % len(bodies)], headers=HEADERS
                )
                if reply.status_code != 200:
                    raise RuntimeError(f"calibration got HTTP {reply.status_code}: {reply.text[:200]}")
                done[k] += 1
                i += clients

    start = time.perf_counter()
    threads = [threading.Thread(target=loop, args=(k,)) for k in range(clients)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    return sum(done) / (time.perf_counter() - start)


async def open_loop(url: str, bodies: list[bytes], rate: float, seconds: float, timeout: float) -> Counter:
    """Send `rate` localize requests per second for `seconds`, on schedule; count the outcomes."""
    outcomes: Counter = Counter()
    limits = httpx.Limits(max_connections=None, max_keepalive_connections=None)
    async with httpx.AsyncClient(base_url=url, timeout=timeout, limits=limits) as http:

        async def one(body: bytes) -> None:
            try:
                reply = await http.post(f"/v1/maps/{MAP}/localize", content=body, headers=HEADERS)
                outcomes[str(reply.status_code)] += 1
            except httpx.HTTPError as error:
                outcomes[f"no answer ({type(error).__name__})"] += 1

        tasks = []
        start = time.perf_counter()
        n = int(rate * seconds)
        for i in range(n):
            delay = start + i / rate - time.perf_counter()
            if delay > 0:
                await asyncio.sleep(delay)
            tasks.append(asyncio.create_task(one(bodies[i % len(bodies)])))
        await asyncio.gather(*tasks)
    return outcomes


def probe_healthz(url: str, stop: threading.Event, out: list[float]) -> None:
    """GET /healthz every 20 ms on one keep-alive connection; latencies in ms ('inf' for a failure)."""
    with httpx.Client(base_url=url, timeout=10) as http:
        while not stop.is_set():
            start = time.perf_counter()
            try:
                ok = http.get("/healthz").status_code == 200
            except httpx.HTTPError:
                ok = False
            out.append((time.perf_counter() - start) * 1000.0 if ok else float("inf"))
            stop.wait(0.02)


def sample_rss(pid: int, stop: threading.Event, out: list[int]) -> None:
    while not stop.is_set():
        out.append(proc_kb(pid, "VmRSS"))
        stop.wait(0.2)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seconds", type=float, default=20.0, help="Length of the overload run.")
    parser.add_argument("--factor", type=float, default=4.0, help="Offered load / sustainable rate.")
    parser.add_argument("--calibrate", type=float, default=10.0, help="Seconds of the sustainable-rate run.")
    parser.add_argument("--workers", type=int, default=2, help="Recognizer worker threads of the server.")
    parser.add_argument(
        "--queue-limit", type=int, default=None, help="PLACEREC_WORK_QUEUE_LIMIT (default: the server's)."
    )
    parser.add_argument("--map-frames", type=int, default=40, help="Real TUM fr1/rpy frames in the map.")
    parser.add_argument("--timeout", type=float, default=60.0, help="Client timeout per request, s.")
    parser.add_argument("--model-dir", default=None)
    args = parser.parse_args()

    with tempfile.TemporaryDirectory(prefix="bench-overload-") as tmp_name:
        tmp = Path(tmp_name)
        model, model_source = model_folder(args.model_dir, tmp)
        bodies = [
            json.dumps(query_of(frame_body(f))).encode() for f in source_frames(*QUERY_SEQUENCE, count=10)
        ]
        env = {} if args.queue_limit is None else {"PLACEREC_WORK_QUEUE_LIMIT": str(args.queue_limit)}
        server = server_process.start(
            tmp / "store",
            model,
            tmp / "server.log",
            env=env,
            args=["--no-grpc", "--workers", str(args.workers)],
        )
        try:
            httpx.post(server.rest_url + "/v1/maps", json={"map_id": MAP}, timeout=60).raise_for_status()
            stored = ingest_map_sequence(server.rest_url, source_frames(*MAP_SEQUENCE, args.map_frames, 6))
            pid = server.process.pid
            rate = sustainable_rate(server.rest_url, bodies, args.workers, args.calibrate)
            rss_before = proc_kb(pid, "VmRSS")
            stop = threading.Event()
            health: list[float] = []
            rss: list[int] = []
            helpers = [
                threading.Thread(target=probe_healthz, args=(server.rest_url, stop, health)),
                threading.Thread(target=sample_rss, args=(pid, stop, rss)),
            ]
            for t in helpers:
                t.start()
            offered = rate * args.factor
            started = time.perf_counter()
            outcomes = asyncio.run(open_loop(server.rest_url, bodies, offered, args.seconds, args.timeout))
            elapsed = time.perf_counter() - started
            stop.set()
            for t in helpers:
                t.join()
            peak_kb = proc_kb(pid, "VmHWM")
        finally:
            server_process.stop(server)
    h = np.asarray(health)
    other = {k: v for k, v in outcomes.items() if k not in ("200", "503")}
    p99 = float(np.percentile(h, 99))
    result = {
        "benchmark": "overload over REST (loopback)",
        "date": time.strftime("%Y-%m-%d"),
        "cpus": os.cpu_count(),
        "load_average": os.getloadavg(),
        "model": model_source,
        "map_frames": stored,
        "workers": args.workers,
        "queue_limit": args.queue_limit or "default",
        "sustainable_localize_per_s": round(rate, 2),
        "offered_localize_per_s": round(offered, 2),
        "overload_seconds": round(elapsed, 1),
        "requests": sum(outcomes.values()),
        "status_200": outcomes.get("200", 0),
        "status_503": outcomes.get("503", 0),
        "other": other,
        "healthz_probes": int(h.size),
        "healthz_ms": {
            "p50": round(float(np.percentile(h, 50)), 1),
            "p99": round(p99, 1),
            "max": round(float(h.max()), 1),
        },
        "server_rss_mb": {
            "before_load": round(rss_before / 1024),
            "max_sampled_during": round(max(rss) / 1024),
            "peak_vmhwm": round(peak_kb / 1024),
        },
        "targets": {
            "healthz_p99_le_50ms": p99 <= 50.0,
            "every_request_answered": not any(k.startswith("no answer") for k in other),
            "no_5xx_but_503": not any(k.isdigit() and k.startswith("5") for k in other),
        },
    }
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
