"""The viewer's reads: `python bench/bench_viewer.py [--frames 10000] [--repeats 20] [--browser]`.

Builds a map of `--frames` synthetic records (`--points` stored points each, as bench_localize.py does:
the trajectory and cloud reads cost what they cost on a real map of that size), starts `placerec serve`
on it (127.0.0.1, free ports) and times, from a client on the same machine:

  * GET /v1/maps/{id}/trajectory?limit=10000 (the whole map in one page) and ?limit=1000 (one page),
  * GET /v1/maps/{id}/cloud?max_points=50000 (what the viewer asks for),

each first once right after the server opened the map (no viewer frames file; the store's files may
still be in the page cache), after one request into the viewer's routes that reads nothing, timed
apart (FastAPI's set-up of those routes on their first request); then `--repeats` times ("warm": the
per-version caches), then once after each of `--commits` commits (a frame deleted: a new version,
the case of a served map that is being edited), then once after the server is restarted (it loads
the frames file the first wrote); p50 / p99 in ms. The two reads are also timed in process (no HTTP)
on a freshly opened map and after each commit, wall and CPU time: on a shared machine the CPU time
says what the reads cost without the other work; with them, how many frames' points the cloud read
again after each commit. The load average is printed with them.

`--browser` also ingests TUM fr3/teddy (its 190 frames with ground truth, less frame 101) over REST
into another server and opens it in headless Chromium `--loads` times: the page's own "drawn in"
figure (trajectory + cloud fetched, decoded and drawn), in ms; `--screenshots DIR` then saves the
README's PNGs (the map from above, frame 101 localized from the page, /docs). The model is the shipped cpu model (as bench_localize.py chooses).
Prints one JSON object (also written to `--out`).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import httpx

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))
sys.path.insert(0, str(ROOT / "tests" / "service"))

import server_process  # noqa: E402
from bench_localize import MAP, build_map, model_folder  # noqa: E402
from latency_stats import percentiles  # noqa: E402

TEDDY = ROOT / ".." / "shared" / "data" / "tum" / "rgbd_dataset_freiburg3_teddy_first200"
QUERY = 101  # held out of the --browser map, localized for the screenshots
READS = {
    "trajectory_10000": f"/v1/maps/{MAP}/trajectory?limit=10000",
    "trajectory_1000": f"/v1/maps/{MAP}/trajectory?limit=1000",
    "cloud_50000": f"/v1/maps/{MAP}/cloud?max_points=50000",
}


def timed_get(http: httpx.Client, path: str) -> tuple[float, int]:
    """(client ms, body bytes) of one GET; raises on a non-200."""
    start = time.perf_counter()
    response = http.get(path)
    ms = (time.perf_counter() - start) * 1000.0
    if response.status_code != 200:
        raise RuntimeError(f"{path}: HTTP {response.status_code}: {response.text[:200]}")
    return ms, len(response.content)


def first_viewer_route(http: httpx.Client) -> float:
    """Client ms of a first request into the viewer's routes that reads nothing (a map that is not
    there: 404). FastAPI (0.137 and later) builds an included router's routes (their parameters'
    validators) on the first request routed into it, ~50-200 ms on this host: a once-per-process
    cost of the framework, timed here apart from the reads."""
    start = time.perf_counter()
    status = http.get(f"/v1/maps/{MAP}-absent/trajectory?limit=1").status_code
    if status != 404:
        raise RuntimeError(f"the absent map answered HTTP {status}")
    return round((time.perf_counter() - start) * 1000.0, 1)


def in_process(store: Path, commits: int) -> dict:
    """The reads in process (no HTTP) on a freshly opened map, then after each of `commits` commits:
    wall and CPU milliseconds (CPU time of the process, all threads: what the reads cost on a machine
    that other work is not slowing down)."""
    from index import MapStore
    from service.map_overview import cloud_of, page_json, trajectory_of

    def run(view) -> dict[str, tuple[float, float]]:
        out = {}
        for name, read in (
            ("trajectory_1000", lambda: page_json(MAP, trajectory_of(view), 0, 1000)),
            ("trajectory_10000", lambda: page_json(MAP, trajectory_of(view), 0, 10_000)),
            ("cloud_50000", lambda: cloud_of(view, 50_000).to_bytes()),
        ):
            wall, cpu = time.perf_counter(), time.process_time()
            read()
            out[name] = ((time.perf_counter() - wall) * 1000, (time.process_time() - cpu) * 1000)
        sampled.append(set(cloud_of(view, 50_000).sampled))
        return out

    sampled: list[set[str]] = []

    with MapStore(store).open_map(MAP) as m:
        view = m.snapshot()
        ids = view.frame_ids()
        view.fetch_geometry(ids[-1:])  # the storage library's first-read set-up, not ours
        first = run(view)
        after: list[dict[str, tuple[float, float]]] = []
        for k in range(commits):
            m.delete_frames([ids[-2 - k]])
            after.append(run(m.snapshot()))
    out: dict = {
        name: {
            "first_read_ms": round(first[name][0], 1),
            "after_commit_wall": percentiles([a[name][0] for a in after]),
            "after_commit_cpu": percentiles([a[name][1] for a in after]),
        }
        for name in first
    }
    # Frames whose points the cloud read again after each commit (those it did not sample before).
    out["cloud_50000"]["frames_read_after_commit"] = [
        len(sampled[i] - sampled[i - 1]) for i in range(1, len(sampled))
    ]
    return out


def frames_file(store: Path) -> Path:
    """The viewer's frames file of the bench map (service.map_overview_file)."""
    from index import MapStore
    from index.pose_rows import derived_file
    from service.map_overview import FRAMES_FILE

    with MapStore(store).open_map(MAP) as m:
        return derived_file(m.snapshot(), FRAMES_FILE)


def endpoints(store: Path, model: Path, repeats: int, commits: int, tmp: Path) -> dict:
    """Client timings of the reads through a real server: the first after start (no viewer frames file:
    a map this store's servers never showed), warm, the first after each of `commits` commits (a frame
    deleted before each read: a new version, nothing cached), and the first after a restart (the
    frames file the first server wrote)."""
    frames_file(store).unlink(missing_ok=True)  # in_process() wrote one
    server = server_process.start(store, model, tmp / "server.log", args=["--no-grpc"])
    out: dict[str, dict] = {}
    try:
        with httpx.Client(base_url=server.rest_url, timeout=120) as http:
            timed_get(http, f"/v1/maps/{MAP}")  # the connection and the first request's set-up
            out["viewer_routes_first_request_ms"] = {"start": first_viewer_route(http)}
            for name, path in READS.items():
                first_ms, size = timed_get(http, path)
                warm = [timed_get(http, path)[0] for _ in range(repeats)]
                out[name] = {
                    "first_after_start_ms": round(first_ms, 1),
                    "warm": percentiles(warm),
                    "bytes": size,
                }
            after: dict[str, list[float]] = {name: [] for name in READS}
            deleted = 0
            for _ in range(commits):
                for name, path in READS.items():
                    http.delete(f"/v1/maps/{MAP}/frames/synthetic-{deleted:06d}").raise_for_status()
                    deleted += 1
                    after[name].append(timed_get(http, path)[0])
            for name, values in after.items():
                out[name]["first_after_commit"] = percentiles(values)
    finally:
        server_process.stop(server)
    written = frames_file(store)
    out["frames_file_bytes"] = written.stat().st_size if written.exists() else None
    server = server_process.start(store, model, tmp / "server.log", args=["--no-grpc"])
    try:
        with httpx.Client(base_url=server.rest_url, timeout=120) as http:
            timed_get(http, f"/v1/maps/{MAP}")
            out["viewer_routes_first_request_ms"]["restart"] = first_viewer_route(http)
            for name, path in READS.items():
                out[name]["first_after_restart_ms"] = round(timed_get(http, path)[0], 1)
    finally:
        server_process.stop(server)
    return out


def browser_render(model: Path, loads: int, tmp: Path, screenshots: Path | None) -> dict:
    """The page's "drawn in" figure for the real teddy map (frame QUERY held out), in headless Chromium;
    with `screenshots`, PNGs of the map from above, of QUERY localized from the page, and of /docs."""
    import numpy as np
    from cdp_browser import INSTALL_HINT, Browser, chromium_path
    from wire_frames import b64, jpeg

    from model.data.sources import open_source

    executable = chromium_path()
    if executable is None:
        raise SystemExit(f"Chromium not found: {INSTALL_HINT}")
    teddy = open_source("tum", TEDDY)
    server = server_process.start(tmp / "teddy-store", model, tmp / "teddy.log", args=["--no-grpc"])
    try:
        with httpx.Client(base_url=server.rest_url, timeout=300) as http:
            http.post("/v1/maps", json={"map_id": "teddy"}).raise_for_status()
            bodies = []
            for i, frame in enumerate(teddy):
                if i == QUERY:
                    continue
                k = frame.intrinsics
                bodies.append(
                    {
                        "frame_id": frame.frame_id,
                        "depth": b64((TEDDY / frame.frame_id).read_bytes()),
                        "depth_scale": float(frame.depth_scale),
                        "color": jpeg(frame.color),
                        "intrinsics": {"fx": k.fx, "fy": k.fy, "cx": k.cx, "cy": k.cy},
                        "pose": np.asarray(frame.pose).reshape(-1).tolist(),
                        "timestamp": frame.timestamp,
                    }
                )
            for start in range(0, len(bodies), 32):
                http.post(
                    "/v1/maps/teddy/frames", json={"frames": bodies[start : start + 32]}
                ).raise_for_status()
        browser = Browser.launch(executable)
        try:
            page = browser.page
            drawn = []
            for _ in range(loads):
                page.navigate(server.rest_url + "/viewer")
                page.wait_for("document.querySelectorAll('#maps tbody tr').length > 0")
                page.evaluate("document.querySelector('#maps tbody tr').click()")
                page.wait_for("document.body.dataset.state === 'ready'")
                drawn.append(float(page.evaluate("document.getElementById('load-ms').textContent")))
                frames = int(page.evaluate("document.getElementById('frame-count').textContent"))
                points = int(page.evaluate("document.getElementById('point-count').textContent"))
            if screenshots is not None:
                save_screenshots(page, server.rest_url, teddy[QUERY], screenshots, tmp)
        finally:
            browser.close()
    finally:
        server_process.stop(server)
    return {"frames": frames, "points": points, "drawn_ms": drawn}


def save_screenshots(page, url: str, query, folder: Path, tmp: Path) -> None:
    """viewer_map.png (the open map from above), viewer_localized.png (QUERY localized from the page,
    3D view), docs.png (/docs)."""
    import base64

    from PIL import Image
    from wire_frames import jpeg

    folder.mkdir(parents=True, exist_ok=True)
    Image.fromarray(page.screenshot()).save(folder / "viewer_map.png", optimize=True)
    colour, depth = tmp / "query_colour.jpg", tmp / "query_depth.png"
    colour.write_bytes(base64.b64decode(jpeg(query.color)))
    depth.write_bytes((TEDDY / query.frame_id).read_bytes())
    page.set_files("#loc-files", [colour, depth])
    page.wait_for("document.getElementById('loc-picked').textContent.includes('query_depth.png')")
    page.evaluate(
        "(s => { s.value = '535.4,539.2,320.1,247.6,5000'; s.dispatchEvent(new Event('change')); })"
        "(document.getElementById('preset'))"
    )
    page.evaluate("document.getElementById('loc-run').click()")
    page.wait_for("document.body.dataset.localize === 'done'", timeout_s=60)
    page.evaluate("document.getElementById('orbit-view').click()")
    Image.fromarray(page.screenshot()).save(folder / "viewer_localized.png", optimize=True)
    page.navigate(url + "/docs")
    page.wait_for("document.querySelectorAll('.opblock').length > 5")
    Image.fromarray(page.screenshot()).save(folder / "docs.png", optimize=True)


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--frames", type=int, default=10_000, help="Synthetic frames in the map.")
    parser.add_argument("--points", type=int, default=3000, help="Stored points per synthetic frame.")
    parser.add_argument("--repeats", type=int, default=20, help="Warm requests per read.")
    parser.add_argument("--commits", type=int, default=5, help="Commits, each followed by the reads.")
    parser.add_argument("--browser", action="store_true", help="Also time the page on the real teddy map.")
    parser.add_argument("--loads", type=int, default=3, help="Page loads of the --browser run.")
    parser.add_argument("--screenshots", type=Path, default=None, help="With --browser: save PNGs here.")
    parser.add_argument("--model-dir", default=None)
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="bench-viewer-") as name:
        tmp = Path(name)
        model, model_source = model_folder(args.model_dir, tmp)
        store = tmp / "store"
        build_s = build_map(store, model, args.frames, args.points)
        result = {
            "frames": args.frames,
            "points_per_frame": args.points,
            "model": model_source,
            "build_s": round(build_s, 1),
            "load_average_before": [round(x, 2) for x in os.getloadavg()],
            "in_process": in_process(store, args.commits),
            "http": endpoints(store, model, args.repeats, args.commits, tmp),
        }
        result["load_average_after_http"] = [round(x, 2) for x in os.getloadavg()]
        if args.browser:
            result["browser_teddy"] = browser_render(model, args.loads, tmp, args.screenshots)
    text = json.dumps(result, indent=2)
    print(text)
    if args.out:
        args.out.write_text(text + "\n")


if __name__ == "__main__":
    main()
