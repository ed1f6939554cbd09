"""Localize over gRPC: `python bench/bench_localize_grpc.py [--frames 10000] [--duration 30] [--clients 1,2,4]`.

Builds a map of `--frames` synthetic records (random unit descriptors and centres at the model's shapes,
`--points` stored points each: the search and the CSCC rerank of N candidates cost what they cost on
a real map of that size) in a fresh store, starts `placerec serve` on it (127.0.0.1, free ports), and
queries it with real frames (TUM fr1/xyz from ../shared/data, re-encoded as the client would send them:
depth 16-bit PNG, colour JPEG) over `Localize`, with top_n = `--top-n` (20):

  * latency: `--queries` sequential queries, one client: end-to-end p50/p99 as the client sees it, and the
    server's per-stage breakdown (decode, preprocess, embed, search, rerank, pose, total) p50/p99;
  * throughput: 1, 2, 4 concurrent clients (one channel each, unary Localize in a loop) for `--duration`
    seconds each: queries/s, client p50/p99, errors; and one client streaming over LocalizeStream;
  * transport overhead: client end-to-end minus the server's own total, per query;
  * ingestion: `--ingest-frames` real frames streamed over IngestFrames (`--per-message` per message)
    into another map: frames/s and the server's per-stage milliseconds per frame.

The model is `--model-dir`, else the shipped model, else the `cpu` variant exported with random
weights into a temporary folder (same graphs and shapes, so the same cost). Prints a table and one JSON
object (also written to `--out`). The server runs with `--threads` (1) ONNX threads per inference and
`--workers` (2) recognizer threads, each numeric library limited to one thread.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests" / "service" / "grpc"))

from grpc_harness import start_server, stop_server  # noqa: E402
from latency_stats import percentiles, target_stage_sums  # noqa: E402
from synthetic_map import append_synthetic_frames  # noqa: E402

from proto.placerec.v1 import placerec_pb2 as pb  # noqa: E402
from service.cli.batch_inputs import from_source  # noqa: E402
from service.grpc.client import connect  # noqa: E402
from service.grpc.frame_messages import frame_to_proto  # noqa: E402
from service.settings import shipped_model_dir  # noqa: E402

MAP = "bench"
QUERY_SEQUENCE = ROOT / ".." / "shared" / "data" / "tum" / "rgbd_dataset_freiburg1_xyz_first10"
STAGES = ("decode", "preprocess", "embed", "search", "rerank", "pose", "total")


def model_folder(arg: str | None, tmp: Path, env: dict[str, str]) -> tuple[Path, str]:
    """The model to serve and where it came from."""
    if arg:
        return Path(arg), "given"
    shipped = shipped_model_dir()
    if shipped.is_dir():
        return shipped, f"shipped model ({shipped.name})"
    out = tmp / "cpu-random"
    cmd = [sys.executable, "-m", "service.cli.app", "export", "--variant", "cpu", "--random-init"]
    subprocess.run(
        [*cmd, "--seed", "0", "--out", str(out), "--no-verify"], check=True, env=env, capture_output=True
    )
    return out, "cpu variant, random weights (no shipped model yet)"


def fill_map(store: Path, frames: int, points: int, seed: int = 0, batch: int = 1000) -> float:
    """Append `frames` synthetic records to map MAP (created by the server, so the config is the model's)."""
    from index import MapStore

    started = time.perf_counter()
    with MapStore(store).open_map(MAP) as m:
        append_synthetic_frames(m, frames, points, seed, batch)
    return time.perf_counter() - started


def query_requests(top_n: int) -> list[pb.LocalizeRequest]:
    """Real query frames as LocalizeRequests (encoded once, outside the timed loops)."""
    if not QUERY_SEQUENCE.is_dir():
        raise SystemExit(f"query frames not found at {QUERY_SEQUENCE} (../shared/data)")
    queries = list(from_source("tum", QUERY_SEQUENCE).frames)
    return [pb.LocalizeRequest(map_id=MAP, frame=frame_to_proto(q.frame), top_n=top_n) for q in queries]


def ingest_rate(url: str, count: int, per_message: int) -> dict:
    """Real frames (TUM fr1/xyz, repeated under new ids) streamed over IngestFrames into a fresh map."""
    base = list(from_source("tum", QUERY_SEQUENCE).frames)
    frames = []
    for i in range(count):
        q = base[i % len(base)]
        frames.append(
            frame_to_proto(dataclasses.replace(q.frame, frame_id=f"ingest-{i:05d}", pose=q.known_pose))
        )

    def messages():
        for i in range(0, count, per_message):
            yield pb.IngestFramesRequest(map_id="bench-ingest", frames=frames[i : i + per_message])

    with connect(url) as client:
        client.stub.CreateMap(pb.CreateMapRequest(map_id="bench-ingest"), timeout=60)
        started = time.perf_counter()
        reply = client.stub.IngestFrames(messages(), timeout=600)
        elapsed = time.perf_counter() - started
    return {
        "frames": count,
        "per_message": per_message,
        "stored": reply.stored_count,
        "seconds": round(elapsed, 2),
        "frames_per_s": round(reply.stored_count / elapsed, 2),
        "server_stage_ms_per_frame": {k: round(v / max(1, count), 2) for k, v in reply.timing_ms.items()},
    }


def latency(url: str, requests: list[pb.LocalizeRequest], count: int) -> dict:
    """Sequential Localize calls: client end-to-end and server per-stage timings."""
    wall: list[float] = []
    overhead: list[float] = []
    stages: dict[str, list[float]] = {s: [] for s in STAGES}
    timings: list[dict[str, float]] = []
    statuses: dict[str, int] = {}
    with connect(url) as client:
        for i in range(count):
            t0 = time.perf_counter()
            reply = client.stub.Localize(requests[i % len(requests)], timeout=60)
            wall.append((time.perf_counter() - t0) * 1000.0)
            # What gRPC adds: serialisation, the frame's bytes over loopback, the hop to a worker thread.
            overhead.append(wall[-1] - reply.timing_ms["total"])
            timings.append(dict(reply.timing_ms))
            for stage in STAGES:
                if stage in reply.timing_ms:
                    stages[stage].append(reply.timing_ms[stage])
            name = pb.LocalizeResponse.Status.Name(reply.status)
            statuses[name] = statuses.get(name, 0) + 1
            assert len(reply.matches) > 0
    return {
        "client_ms": percentiles(wall),
        "transport_overhead_ms": percentiles(overhead),
        "request_bytes": int(np.mean([r.ByteSize() for r in requests])),
        "server_stage_ms": {s: percentiles(v) for s, v in stages.items() if v},
        # per request: decode + preprocess + embed + search + rerank, the issue-7 target's quantity
        "target_stages_ms": percentiles(target_stage_sums(timings)),
        "statuses": statuses,
    }


def throughput(url: str, requests: list[pb.LocalizeRequest], clients: int, duration: float) -> dict:
    """`clients` threads, one channel each, calling Localize in a loop for `duration` seconds."""
    lock = threading.Lock()
    wall: list[float] = []
    errors: list[str] = []
    stop_at = time.perf_counter() + duration

    def worker(offset: int) -> None:
        with connect(url) as client:
            i = offset
            while time.perf_counter() < stop_at:
                t0 = time.perf_counter()
                try:
                    client.stub.Localize(requests[i % len(requests)], timeout=60)
                    ms = (time.perf_counter() - t0) * 1000.0
                    with lock:
                        wall.append(ms)
                except Exception as exc:  # noqa: BLE001 - counted and reported
                    with lock:
                        errors.append(repr(exc)[:200])
                i += 1

    started = time.perf_counter()
    threads = [threading.Thread(target=worker, args=(k,)) for k in range(clients)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    elapsed = time.perf_counter() - started
    return {
        "clients": clients,
        "seconds": round(elapsed, 2),
        "queries": len(wall),
        "queries_per_s": round(len(wall) / elapsed, 2),
        "client_ms": percentiles(wall),
        "errors": len(errors),
        "error_samples": errors[:3],
    }


def stream_throughput(url: str, requests: list[pb.LocalizeRequest], duration: float) -> dict:
    """One client streaming queries over LocalizeStream for `duration` seconds."""
    stop_at = time.perf_counter() + duration

    def gen():
        i = 0
        while time.perf_counter() < stop_at:
            request = pb.LocalizeRequest()
            request.CopyFrom(requests[i % len(requests)])
            request.request_id = str(i)
            yield request
            i += 1

    started = time.perf_counter()
    answered = errors = 0
    with connect(url) as client:
        for reply in client.stub.LocalizeStream(gen(), timeout=duration + 120):
            answered += 1
            errors += reply.HasField("error")
    elapsed = time.perf_counter() - started
    return {
        "seconds": round(elapsed, 2),
        "queries": answered,
        "queries_per_s": round(answered / elapsed, 2),
        "errors": errors,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=10_000, help="synthetic frames in the map")
    parser.add_argument("--points", type=int, default=500, help="stored points per synthetic frame")
    parser.add_argument("--top-n", type=int, default=20, help="retrieval candidates reranked (N)")
    parser.add_argument("--queries", type=int, default=50, help="sequential queries for the latency figures")
    parser.add_argument("--duration", type=float, default=30.0, help="seconds per throughput level")
    parser.add_argument("--clients", default="1,2,4", help="concurrency levels")
    parser.add_argument("--model-dir", default=None, help="exported model folder to serve")
    parser.add_argument("--workers", type=int, default=2, help="server recognizer threads")
    parser.add_argument("--threads", type=int, default=1, help="ONNX Runtime intra-op threads per inference")
    parser.add_argument("--ingest-frames", type=int, default=20, help="real frames ingested for frames/s")
    parser.add_argument("--per-message", type=int, default=4, help="frames per IngestFrames message")
    parser.add_argument("--out", default=None, help="also write the JSON result here")
    args = parser.parse_args()
    server_env = {"PLACEREC_INTRA_OP_THREADS": str(args.threads)}

    env = dict(os.environ, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1")
    os.environ.update(OMP_NUM_THREADS="1", MKL_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1")
    with tempfile.TemporaryDirectory(prefix="bench-grpc-") as tmpdir:
        tmp = Path(tmpdir)
        model, model_source = model_folder(args.model_dir, tmp, env)
        store = tmp / "store"
        # 1. The server creates the map (so its config is the model's), then lets go of it.
        server = start_server(store, model, tmp / "server0.log", server_env, workers=args.workers)
        with connect(server.grpc_url) as client:
            client.stub.CreateMap(pb.CreateMapRequest(map_id=MAP), timeout=60)
        stop_server(server)
        # 2. Synthetic records straight into the store; 3. serve them.
        fill_s = fill_map(store, args.frames, args.points)
        requests = query_requests(args.top_n)
        server = start_server(store, model, tmp / "server.log", server_env, workers=args.workers)
        try:
            with connect(server.grpc_url) as client:
                info = client.stub.GetMap(pb.GetMapRequest(map_id=MAP), timeout=60)
                for request in requests[:3]:  # warm-up: FAISS index load, ONNX first runs
                    client.stub.Localize(request, timeout=120)
            result = {
                "model": model_source,
                "model_fingerprint": info.model_fingerprint[:16],
                "map_frames": info.frame_count,
                "fill_seconds": round(fill_s, 1),
                "top_n": args.top_n,
                "cpu_count": os.cpu_count(),
                "load_average_at_start": [round(v, 2) for v in os.getloadavg()],
                "latency": latency(server.grpc_url, requests, args.queries),
                "throughput": [
                    throughput(server.grpc_url, requests, int(c), args.duration)
                    for c in args.clients.split(",")
                ],
                "stream": stream_throughput(server.grpc_url, requests, args.duration),
                "ingest": ingest_rate(server.grpc_url, args.ingest_frames, args.per_message),
            }
            result["load_average_at_end"] = [round(v, 2) for v in os.getloadavg()]
        finally:
            stop_server(server)
    lat = result["latency"]
    print(f"map {result['map_frames']} frames, N={args.top_n}, model: {result['model']}")
    print(f"localize end to end (client): p50 {lat['client_ms']['p50']} ms, p99 {lat['client_ms']['p99']} ms")
    for stage, p in lat["server_stage_ms"].items():
        print(f"  server {stage:<10} p50 {p['p50']:>8} ms  p99 {p['p99']:>8} ms")
    t = lat["target_stages_ms"]
    print(f"  decode+preprocess+embed+search+rerank per request: p50 {t['p50']} ms, p99 {t['p99']} ms")
    for row in result["throughput"]:
        print(
            f"{row['clients']} client(s): {row['queries_per_s']} q/s, p50 {row['client_ms']['p50']} ms, "
            f"p99 {row['client_ms']['p99']} ms, errors {row['errors']}"
        )
    s = result["stream"]
    print(f"LocalizeStream, 1 client: {s['queries_per_s']} q/s, errors {s['errors']}")
    print(f"transport overhead (client - server total): p50 {lat['transport_overhead_ms']['p50']} ms")
    ing = result["ingest"]
    print(f"IngestFrames: {ing['frames_per_s']} frames/s ({ing['stored']}/{ing['frames']} stored)")
    text = json.dumps(result, indent=2)
    print(text)
    if args.out:
        Path(args.out).write_text(text + "\n")


if __name__ == "__main__":
    main()
