"""Localize over REST: `python bench/bench_localize.py [--frames 10000] [--duration 30] [--clients 1,2,4]`.

Builds a map of `--frames` synthetic records (random unit descriptors and centres at the model's shapes,
`--points` stored points and 600 random keypoints each, written straight into the store: search and
the CSCC rerank of N candidates cost what they cost on a real map of that size), starts `placerec serve`
on it (127.0.0.1, free ports, `--workers` recognizer threads, `--threads` ONNX threads per inference
(1), each request's decode and preprocessing on two threads unless `--sequential-stages`), ingests
`--map-frames` real TUM fr1/rpy frames (every 6th) over REST (the candidates retrieval finds, so the
keypoint verification does its real work; `localized_share` says how often it succeeds) and queries it over REST with
real frames (TUM fr1/xyz from ../shared/data, encoded as a client sends them: depth 16-bit PNG, colour
JPEG, base64 JSON), top_n = `--top-n` (20):

  * latency: `--queries` sequential queries from one client: end-to-end p50/p99 as the client sees it
    (JSON encoding excluded: bodies are prepared before the clock starts), and the server's per-stage
    breakdown (decode, preprocess, embed, search, rerank, fetch, pose, overlap, total) p50/p99;
  * throughput: 1, 2, 4 concurrent clients (one HTTP connection each, localize in a loop) for
    `--duration` seconds each: queries/s, client p50/p99, errors;
  * ingestion: `--ingest-frames` real frames (ICL-NUIM living room) POSTed `--batch` per request into
    another map: frames/s and the server's milliseconds per frame and stage.

The model is `--model-dir`, else the shipped model, else the `cpu` variant exported with random
weights into a temporary folder (same graphs and shapes, hence the same cost; the scores mean nothing).
Prints one JSON object (also written to `--out`).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import httpx
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests" / "service"))

import server_process  # noqa: E402
from latency_stats import percentiles, target_stage_sums  # noqa: E402
from synthetic_map import append_synthetic_frames  # noqa: E402
from wire_frames import frame_body, query_of  # noqa: E402

from service.settings import shipped_model_dir  # noqa: E402

MAP = "bench"
DATA = ROOT / ".." / "shared" / "data"
QUERY_SEQUENCE = ("tum", DATA / "tum" / "rgbd_dataset_freiburg1_xyz_first10")
INGEST_SEQUENCE = ("redwood", DATA / "icl_nuim" / "livingroom1_clean_micro")
MAP_SEQUENCE = ("tum", DATA / "tum" / "rgbd_dataset_freiburg1_rpy")
STAGES = (
    "decode",
    "preprocess",
    "embed",
    "search",
    "rerank",
    "fetch",
    "keypoints",
    "fetch_keypoints",
    "pose",
    "overlap",
    "total",
)


def model_folder(arg: str | None, tmp: Path) -> tuple[Path, str]:
    """The model to serve and where it came from."""
    if arg:
        return Path(arg), "given"
    shipped = shipped_model_dir()
    if (shipped / "encoder.onnx").is_file():
        return shipped, f"shipped model ({shipped.name})"
    out = tmp / "cpu-random"
    cmd = [*server_process.placerec_cli(), "export", "--variant", "cpu", "--random-init", "--seed", "0"]
    subprocess.run([*cmd, "--out", str(out)], check=True, env=server_process.quiet_env(), capture_output=True)
    return out, "cpu variant, random weights (no shipped model yet)"


def build_map(store: Path, model: Path, frames: int, points: int, seed: int = 0, batch: int = 1000) -> float:
    """Create map MAP for the model's fingerprint and shapes and fill it with `frames` synthetic records."""
    from index import MapConfig, MapStore
    from service.runtime import ModelRuntime

    runtime = ModelRuntime.from_dir(model)
    cfg = MapConfig(
        model_fingerprint=runtime.fingerprint,
        descriptor_dim=runtime.descriptor_dim,
        num_centres=runtime.num_centres,
        centre_dim=runtime.centre_dim,
        max_points=runtime.preprocess_config.num_points,
        keypoint_bytes=32,
        max_keypoints=runtime.localization.keypoints.max_keypoints,
    )
    started = time.perf_counter()
    mapstore = MapStore(store)
    mapstore.create_map(MAP, cfg)
    with mapstore.open_map(MAP) as m:
        append_synthetic_frames(m, frames, points, seed, batch)
        m.compact()
    return time.perf_counter() - started


def source_frames(layout: str, path: Path, count: int, stride: int = 1) -> list:
    """The first `count` frames (every `stride`-th) of a dataset folder, decoded."""
    from model.data.sources import open_source

    if not path.is_dir():
        raise SystemExit(f"frames not found at {path} (../shared/data)")
    source = open_source(layout, path)
    return [source[i] for i in range(0, min(len(source), count * stride), stride)][:count]


def localize_once(http: httpx.Client, body: bytes) -> tuple[float, dict]:
    """One localize request: (client milliseconds, response JSON); raises on a non-200."""
    start = time.perf_counter()
    response = http.post(
        f"/v1/maps/{MAP}/localize", content=body, headers={"content-type": "application/json"}
    )
    ms = (time.perf_counter() - start) * 1000.0
    if response.status_code != 200:
        raise RuntimeError(f"HTTP {response.status_code}: {response.text[:200]}")
    return ms, response.json()


def latency(url: str, bodies: list[bytes], count: int) -> dict:
    """Sequential queries: client and per-stage server percentiles."""
    client: list[float] = []
    stages: dict[str, list[float]] = {s: [] for s in STAGES}
    timings: list[dict[str, float]] = []
    localized = 0
    with httpx.Client(base_url=url, timeout=120) as http:
        for body in bodies[:2]:  # warm-up: first requests pay for connection set-up and caches
            localize_once(http, body)
        for i in range(count):
            ms, out = localize_once(http, bodies[i % len(bodies)])
            client.append(ms)
            timings.append(out["timing_ms"])
            localized += out["status"] == "LOCALIZED"
            for stage in STAGES:
                if stage in out["timing_ms"]:
                    stages[stage].append(out["timing_ms"][stage])
    return {
        # The whole request as a keep-alive client sees it (the issue-14 target: p50 <= 60 ms).
        "client_ms": percentiles(client),
        "localized_share": round(localized / max(count, 1), 3),
        "server_stage_ms": {s: percentiles(v) for s, v in stages.items()},
        # per request: decode + preprocess + embed + search + rerank, the issue-7 target's quantity
        "target_stages_ms": percentiles(target_stage_sums(timings)),
        "transport_overhead_ms_p50": round(
            float(np.percentile(client, 50) - np.percentile(stages["total"], 50)), 2
        ),
    }


def throughput(url: str, bodies: list[bytes], clients: int, duration: float) -> dict:
    """`clients` threads, each with its own connection, localizing in a loop for `duration` seconds."""
    latencies: list[float] = []
    errors: list[str] = []
    lock = threading.Lock()
    barrier = threading.Barrier(clients + 1)
    stop_at = [0.0]

    def worker(index: int) -> None:
        mine: list[float] = []
        with httpx.Client(base_url=url, timeout=120) as http:
            localize_once(http, bodies[index % len(bodies)])
            barrier.wait()
            i = index
            while time.perf_counter() < stop_at[0]:
                try:
                    ms, _ = localize_once(http, bodies[i % len(bodies)])
                    mine.append(ms)
                except (RuntimeError, httpx.HTTPError) as exc:
                    with lock:
                        errors.append(str(exc))
                i += 1
        with lock:
            latencies.extend(mine)

    threads = [threading.Thread(target=worker, args=(c,)) for c in range(clients)]
    for t in threads:
        t.start()
    stop_at[0] = time.perf_counter() + 1e9
    barrier.wait()
    start = time.perf_counter()
    stop_at[0] = start + duration
    for t in threads:
        t.join()
    elapsed = time.perf_counter() - start
    return {
        "clients": clients,
        "seconds": round(elapsed, 2),
        "queries": len(latencies),
        "queries_per_s": round(len(latencies) / elapsed, 2),
        "client_ms": percentiles(latencies),
        "errors": len(errors),
        "first_error": errors[0] if errors else None,
    }


def ingest_rate(url: str, frames: list, batch: int) -> dict:
    """POST real frames `batch` per request into a fresh map: frames/s and server ms per frame/stage."""
    bodies = [frame_body(f) for f in frames]
    stage_ms: dict[str, float] = {}
    with httpx.Client(base_url=url, timeout=300) as http:
        http.post("/v1/maps", json={"map_id": "ingest"}).raise_for_status()
        start = time.perf_counter()
        stored = 0
        for i in range(0, len(bodies), batch):
            out = http.post("/v1/maps/ingest/frames", json={"frames": bodies[i : i + batch]})
            out.raise_for_status()
            stored += out.json()["stored"]
            for stage, ms in out.json()["timing_ms"].items():
                stage_ms[stage] = stage_ms.get(stage, 0.0) + ms
        elapsed = time.perf_counter() - start
    return {
        "frames": len(bodies),
        "stored": stored,
        "per_request": batch,
        "seconds": round(elapsed, 2),
        "frames_per_s": round(stored / elapsed, 2),
        "server_ms_per_frame": {k: round(v / max(stored, 1), 2) for k, v in stage_ms.items()},
    }


def ingest_map_sequence(url: str, frames: list, batch: int = 8) -> int:
    """The real map frames (with keypoints) that the queries are verified against, over REST."""
    stored = 0
    with httpx.Client(base_url=url, timeout=300) as http:
        for i in range(0, len(frames), batch):
            out = http.post(
                f"/v1/maps/{MAP}/frames", json={"frames": [frame_body(f) for f in frames[i : i + batch]]}
            )
            out.raise_for_status()
            stored += out.json()["stored"]
    return stored


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--frames", type=int, default=10_000, help="Synthetic frames in the map.")
    parser.add_argument("--points", type=int, default=3000, help="Stored points per synthetic frame.")
    parser.add_argument(
        "--map-frames",
        type=int,
        default=120,
        help="Real TUM fr1/rpy frames (every 6th) ingested beside them.",
    )
    parser.add_argument("--top-n", type=int, default=20)
    parser.add_argument("--queries", type=int, default=100, help="Sequential queries of the latency run.")
    parser.add_argument("--duration", type=float, default=30.0, help="Seconds per throughput run.")
    parser.add_argument("--clients", default="1,2,4", help="Concurrent clients of the throughput runs.")
    parser.add_argument("--ingest-frames", type=int, default=32)
    parser.add_argument("--batch", type=int, default=8, help="Frames per ingest request.")
    parser.add_argument("--workers", type=int, default=2, help="Recognizer worker threads of the server.")
    parser.add_argument("--no-pose", action="store_true", help="Queries with return_pose=false.")
    parser.add_argument("--threads", type=int, default=1, help="ONNX Runtime intra-op threads per inference.")
    parser.add_argument(
        "--sequential-stages",
        action="store_true",
        help="Serve with parallel_stages off (each request's decode and preprocessing on one thread).",
    )
    parser.add_argument("--model-dir", default=None)
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()

    with tempfile.TemporaryDirectory(prefix="bench-localize-") as tmp_name:
        tmp = Path(tmp_name)
        model, model_source = model_folder(args.model_dir, tmp)
        fill_s = build_map(tmp / "store", model, args.frames, args.points)
        queries = source_frames(*QUERY_SEQUENCE, count=10)
        bodies = [
            json.dumps(
                {**query_of(frame_body(f)), "top_n": args.top_n, "return_pose": not args.no_pose}
            ).encode()
            for f in queries
        ]
        started = time.perf_counter()
        server = server_process.start(
            tmp / "store",
            model,
            tmp / "server.log",
            env={"PLACEREC_PARALLEL_STAGES": "false" if args.sequential_stages else "true"},
            args=["--workers", str(args.workers), "--threads", str(args.threads)],
        )
        ready_s = time.perf_counter() - started
        try:
            # Real frames of the queries' room (TUM fr1/rpy, every 6th): the candidates that retrieval
            # finds among the synthetic ones, so verification does its real work.
            real = ingest_map_sequence(server.rest_url, source_frames(*MAP_SEQUENCE, args.map_frames, 6))
            load_before = os.getloadavg()
            result = {
                "benchmark": "localize over REST",
                "cpus": os.cpu_count(),
                "model": model_source,
                "map_frames": args.frames,
                "real_map_frames": real,
                "map_fill_s": round(fill_s, 2),
                "server_ready_s": round(ready_s, 2),
                "top_n": args.top_n,
                "intra_op_threads": args.threads,
                "parallel_stages": not args.sequential_stages,
                "return_pose": not args.no_pose,
                "workers": args.workers,
                "latency": latency(server.rest_url, bodies, args.queries),
                "throughput": [
                    throughput(server.rest_url, bodies, int(c), args.duration)
                    for c in args.clients.split(",")
                ],
                "ingest": ingest_rate(
                    server.rest_url, source_frames(*INGEST_SEQUENCE, args.ingest_frames, 3), args.batch
                ),
            }
            # Other work on the machine inflates every figure: say how loaded it was.
            result["load_average_1min"] = {
                "before": round(load_before[0], 2),
                "after": round(os.getloadavg()[0], 2),
            }
        finally:
            server_process.stop(server)
    text = json.dumps(result, indent=2)
    print(text)
    if args.out is not None:
        args.out.write_text(text + "\n")


if __name__ == "__main__":
    main()
