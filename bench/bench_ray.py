"""Plain server vs Ray Serve (1 and 2 replicas), and Ray Data batch vs the plain batch, in one run:

    python bench/bench_ray.py [--duration 20] [--clients 4] [--batch-queries 1000] [--batch-out-of-map M]
        [--out FILE]

Re-executes itself in a loopback-only network namespace (``unshare --net``, root) because Ray registers
its node under the host's interface address. Builds a store with map "desk" (every 20th TUM fr1/rpy
frame from ../shared/data, `placerec ingest --store`, the shipped model) and then, on the same store:

  * serving: `placerec serve` (plain, REST), `placerec serve --engine ray --replicas 1`, then
    `--replicas 2` (`--replica-cpus 1` on a local Ray of all cores); for each, `--clients` concurrent
    clients (one connection each) localize fr1/rpy frames (offset 10 from the map's) in a loop for
    `--duration` s: localize/s, client p50/p99, and the Serve overhead per request: median(client
    latency - the server's own timing_ms.total) minus the same for the plain server, from a sequential
    run of `--sequential` queries;
  * batch: `placerec batch` (plain engine: a server over gRPC, LocalizeStream) vs `placerec batch --engine
    ray --actors 2` over the same `--batch-queries` queries, written once as a folder of REST frame files
    that both read (bench/batch_query_set.py: the in-map frames first, fr1/rpy at stride 1 then fr1/xyz,
    730 in all; then `--batch-out-of-map` frames of other places, by default as many as the count needs
    beyond the 730): queries/s of the command's own summary, wall seconds of the whole command (Ray
    start-up included), localized counts among the in-map and the out-of-map queries, and a sanity check
    of the two outputs: the same number of rows, and the queries both answered whose matches (frame ids,
    in order) or status differ (tests/cluster requires them equal; this only counts).

Prints one JSON object (also `--out`), with the load average before and after: the machine is shared.
"""

from __future__ import annotations

import argparse
import base64
import io
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import httpx
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "bench"))
from batch_query_set import write_query_set  # noqa: E402
from latency_stats import percentiles  # noqa: E402

NAMESPACE = "PLACEREC_LOOPBACK_NAMESPACE"
SEQUENCE = ROOT / ".." / "shared" / "data" / "tum" / "rgbd_dataset_freiburg1_rpy"
_REST = re.compile(r"^placerec: REST on (http://\S+)$")
_GRPC = re.compile(r"^placerec: gRPC on (\S+)$")


def cli() -> list[str]:
    exe = shutil.which("placerec")
    return [exe] if exe else [sys.executable, "-c", "from service.cli.app import main; main()"]


def env() -> dict[str, str]:
    e = {k: v for k, v in os.environ.items() if not k.startswith("PLACEREC_") or k == NAMESPACE}
    e.update({"OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"})
    return e


def start(args: list[str], log: Path, want_grpc: bool = False) -> tuple[subprocess.Popen, str, str | None]:
    process = subprocess.Popen(
        [*cli(), "serve", *args],
        stdout=subprocess.PIPE,
        stderr=open(log, "ab"),  # noqa: SIM115
        env=env(),
        text=True,
        start_new_session=True,
    )
    rest = grpc_addr = None
    while rest is None or (want_grpc and grpc_addr is None):
        line = process.stdout.readline()
        if not line:
            raise RuntimeError(f"serve exited: {log.read_text()[-3000:]}")
        if m := _REST.match(line.strip()):
            rest = m.group(1)
        if m := _GRPC.match(line.strip()):
            grpc_addr = m.group(1)
    deadline = time.monotonic() + 600
    while time.monotonic() < deadline:
        try:
            if httpx.get(rest + "/readyz", timeout=10).status_code == 200:
                return process, rest, grpc_addr
        except httpx.HTTPError:
            pass
        time.sleep(0.5)
    raise RuntimeError("not ready")


def stop(process: subprocess.Popen) -> None:
    process.send_signal(signal.SIGTERM)
    try:
        process.wait(timeout=90)
    except subprocess.TimeoutExpired:
        pass
    try:
        os.killpg(process.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass


def query_bodies(count: int) -> list[dict]:
    """Localize bodies of fr1/rpy frames 10, 30, 50, ... (between the map's), as a client sends them."""
    from PIL import Image

    from model.data.sources import open_source

    source = open_source("tum", SEQUENCE)
    bodies = []
    for i in range(10, len(source), 20)[:count]:
        f = source[i]
        depth, color = io.BytesIO(), io.BytesIO()
        Image.fromarray(f.depth.astype(np.uint16)).save(depth, format="PNG")
        Image.fromarray(f.color).save(color, format="JPEG", quality=90)
        k = f.intrinsics
        bodies.append(
            {
                "depth": base64.b64encode(depth.getvalue()).decode(),
                "depth_scale": float(f.depth_scale),
                "color": base64.b64encode(color.getvalue()).decode(),
                "intrinsics": {"fx": k.fx, "fy": k.fy, "cx": k.cx, "cy": k.cy},
            }
        )
    return bodies


def measure(url: str, bodies: list[dict], clients: int, duration: float, sequential: int) -> dict:
    """Sequential overhead sample, then `clients` concurrent loops for `duration` seconds."""
    with httpx.Client(base_url=url, timeout=120) as http:
        for b in bodies[:2]:  # warm-up
            http.post("/v1/maps/desk/localize", json=b)
        gaps, seq = [], []
        for j in range(sequential):
            t = time.perf_counter()
            r = http.post("/v1/maps/desk/localize", json=bodies[j % len(bodies)])
            ms = (time.perf_counter() - t) * 1000
            r.raise_for_status()
            seq.append(ms)
            gaps.append(ms - r.json()["timing_ms"]["total"])
    latencies: list[float] = []
    replicas: set[str] = set()
    errors = [0]
    stop_at = time.monotonic() + duration
    lock = threading.Lock()

    def loop(k: int) -> None:
        with httpx.Client(base_url=url, timeout=120) as http:
            j = k
            while time.monotonic() < stop_at:
                t = time.perf_counter()
                r = http.post("/v1/maps/desk/localize", json=bodies[j % len(bodies)])
                ms = (time.perf_counter() - t) * 1000
                with lock:
                    if r.status_code == 200:
                        latencies.append(ms)
                        replicas.add(r.headers.get("x-placerec-replica", "plain"))
                    else:
                        errors[0] += 1
                j += clients

    started = time.perf_counter()
    threads = [threading.Thread(target=loop, args=(k,)) for k in range(clients)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    elapsed = time.perf_counter() - started
    return {
        "localize_per_s": round(len(latencies) / elapsed, 2),
        "client_ms": percentiles(latencies),
        "errors": errors[0],
        "replicas_answering": len(replicas),
        "sequential_ms": percentiles(seq),
        "client_minus_server_ms_p50": round(float(np.median(gaps)), 2),
    }


def run_batch(cmd: list[str], out: Path, in_map: int) -> dict:
    t = time.perf_counter()
    done = subprocess.run(
        [*cli(), "batch", *cmd, "--no-progress", "--json"],
        capture_output=True,
        text=True,
        env=env(),
        start_new_session=True,
    )
    wall = time.perf_counter() - t
    if done.returncode not in (0, 1):
        raise RuntimeError(done.stderr[-3000:])
    summary = json.loads(done.stdout.strip().splitlines()[-1])
    lines = read_lines(out)
    return {
        "queries": summary["queries"],
        "localized_in_map": sum(ln.get("status") == "LOCALIZED" for ln in lines if ln["index"] < in_map),
        "localized_out_of_map": sum(ln.get("status") == "LOCALIZED" for ln in lines if ln["index"] >= in_map),
        "queries_per_s": summary["queries_per_s"],
        "pipeline_s": summary["seconds"],
        "command_wall_s": round(wall, 1),
        "errors": summary["errors"],
        "localize_ms_p50": summary["server_ms_p50"],
    }


def read_lines(path: Path) -> list[dict]:
    with path.open(encoding="utf-8") as handle:
        return [json.loads(line) for line in handle if line.strip()]


def agreement(plain: Path, ray: Path) -> dict:
    """Rows of each output, and among the queries both answered, how many differ in matches or status."""
    a = {ln["index"]: ln for ln in read_lines(plain)}
    b = {ln["index"]: ln for ln in read_lines(ray)}
    both = [i for i in a if i in b and "error" not in a[i] and "error" not in b[i]]

    def ids(line: dict) -> list[str]:
        return [m["frame_id"] for m in line.get("matches", [])]

    def brief(line: dict) -> dict:
        return {k: line.get(k) for k in ("status", "reasons", "inliers", "pose_candidate")}

    differ = [i for i in both if ids(a[i]) != ids(b[i]) or a[i]["status"] != b[i]["status"]]
    return {
        "rows_plain": len(a),
        "rows_ray": len(b),
        "same_row_count": len(a) == len(b),
        "both_answered": len(both),
        "match_disagreements": sum(ids(a[i]) != ids(b[i]) for i in both),
        "status_disagreements": sum(a[i]["status"] != b[i]["status"] for i in both),
        "first_disagreements": [
            {"index": i, "frame_id": a[i]["frame_id"], "plain": brief(a[i]), "ray": brief(b[i])}
            for i in differ[:5]
        ],
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=20.0)
    parser.add_argument("--clients", type=int, default=4)
    parser.add_argument("--sequential", type=int, default=20)
    parser.add_argument("--batch-queries", type=int, default=1000)
    parser.add_argument(
        "--batch-out-of-map",
        type=int,
        default=None,
        help="of them, frames of other places (default: beyond 730)",
    )
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()
    if os.environ.get(NAMESPACE) != "1":
        os.environ[NAMESPACE] = "1"
        inner = " ".join(f"'{a}'" for a in [sys.executable, *sys.argv])
        raise SystemExit(
            subprocess.call(["unshare", "--net", "bash", "-c", f"ip link set lo up && exec {inner}"])
        )
    from service.settings import shipped_model_dir

    model = shipped_model_dir()
    work = Path(tempfile.mkdtemp(prefix="bench-ray-"))
    store = work / "store"
    report: dict = {
        "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
        "load_before": os.getloadavg(),
        "cpus": os.cpu_count(),
        "duration_s": args.duration,
        "clients": args.clients,
    }
    subprocess.run(
        [
            *cli(),
            "ingest",
            str(SEQUENCE),
            "--map",
            "desk",
            "--source",
            "tum",
            "--stride",
            "20",
            "--store",
            str(store),
            "--model-dir",
            str(model),
            "--json",
        ],
        check=True,
        capture_output=True,
        env=env(),
    )
    bodies = query_bodies(36)
    t = time.perf_counter()
    queries = write_query_set(work / "queries", args.batch_queries, args.batch_out_of_map)
    report["batch_queries"] = {
        "in_map": queries.in_map,
        "out_of_map": queries.out_of_map,
        "parts": dict(queries.parts),
        "written_s": round(time.perf_counter() - t, 1),
        "mib": round(sum(f.stat().st_size for f in queries.folder.iterdir()) / 2**20, 1),
    }
    common = ["--store", str(store), "--model-dir", str(model), "--host", "127.0.0.1", "--http-port", "0"]
    serving = {}
    process, url, grpc_addr = start([*common, "--grpc-port", "0"], work / "plain.log", want_grpc=True)
    try:
        serving["plain"] = measure(url, bodies, args.clients, args.duration, args.sequential)
        report["batch_plain"] = run_batch(
            [str(queries.folder), "--map", "desk", "--url", grpc_addr, "--out", str(work / "plain.jsonl")],
            work / "plain.jsonl",
            queries.in_map,
        )
    finally:
        stop(process)
    for replicas in (1, 2):
        process, url, _ = start(
            [*common, "--engine", "ray", "--no-grpc", "--replicas", str(replicas), "--replica-cpus", "1"],
            work / f"ray{replicas}.log",
        )
        try:
            serving[f"ray_{replicas}_replica"] = measure(
                url, bodies, args.clients, args.duration, args.sequential
            )
        finally:
            stop(process)
    for name in ("ray_1_replica", "ray_2_replica"):
        serving[name]["serve_overhead_ms_p50"] = round(
            serving[name]["client_minus_server_ms_p50"] - serving["plain"]["client_minus_server_ms_p50"], 2
        )
    report["serving"] = serving
    report["batch_ray"] = run_batch(
        [
            str(queries.folder),
            "--map",
            "desk",
            "--engine",
            "ray",
            "--actors",
            "2",
            "--store",
            str(store),
            "--model-dir",
            str(model),
            "--out",
            str(work / "ray.jsonl"),
        ],
        work / "ray.jsonl",
        queries.in_map,
    )
    report["batch_agreement"] = agreement(work / "plain.jsonl", work / "ray.jsonl")
    report["load_after"] = os.getloadavg()
    text = json.dumps(report, indent=1)
    print(text)
    if args.out:
        args.out.write_text(text + "\n")
    shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
