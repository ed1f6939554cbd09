"""Map store benchmark: `python bench/bench_index.py [--sizes 1000,10000,100000] [--points 3000]`.

Grows one map of synthetic frames at CSCPR's shapes (256-d unit descriptors, 100 x 256 float16 centres,
`--points` points per frame) through `--sizes`, in batches of `--batch`, and at each size prints:
  * ingest frames/s of the records alone (no network: each batch validated, committed to Lance,
    checksummed, fsynced, read back, acknowledged by our manifest) and the per-batch latency;
  * bytes per frame on disk (whole map folder; the records alone) and in RAM (resident-set growth of
    a fresh process that opens the map and serves one search + fetch, exact and HNSW indexes);
  * open time of the map (fresh `MapStore`, warm OS page cache: dropping it needs root): lazy and full
    verification, with the index from its cache and rebuilt from the records;
  * search latency p50/p99 at top_n=20 on one OpenMP thread, exact (IndexFlatIP) and HNSW, and HNSW
    recall@1 / recall@20 against exact (queries: stored descriptors plus noise, cosine ~0.9 to their
    source, as a revisit would be);
  * search + fetch_centres of the 20 candidates p50/p99 (target <= 2 ms at 10k frames), and
    fetch_geometry of the best candidate.
Targets on the 2-core development machine: search + fetch(20) at 10k <= 2 ms p50; open 100k <= 2 s.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from index import FrameRecord, IndexConfig, Intrinsics, MapConfig, MapStore, OpenOptions  # noqa: E402

FINGERPRINT = "bench-model"
NAME = "bench"
HNSW = IndexConfig(hnsw_threshold=0)
EXACT = IndexConfig(hnsw_threshold=1 << 62)


def synthetic_batch(rng: np.random.Generator, start: int, n: int, points: int) -> list[FrameRecord]:
    """`n` random frames (unit descriptors, random centres and points)."""
    desc = rng.standard_normal((n, 256), dtype=np.float32)
    desc /= np.linalg.norm(desc, axis=1, keepdims=True)
    centres = rng.standard_normal((n, 100, 256), dtype=np.float32).astype(np.float16)
    xyz = rng.uniform(-3, 3, (n, 100, 3)).astype(np.float32)
    pts = rng.uniform(-1, 1, (n, points, 9)).astype(np.float16)
    k = Intrinsics(525.0, 525.0, 319.5, 239.5, 640, 480)
    return [
        FrameRecord(
            frame_id=f"frame-{start + i:07d}",
            pose=np.eye(4),
            intrinsics=k,
            model_fingerprint=FINGERPRINT,
            descriptor=desc[i],
            centres=centres[i],
            centre_xyz=xyz[i],
            points=pts[i],
            timestamp=float(start + i),
        )
        for i in range(n)
    ]


def ms(samples: list[float], q: float) -> float:
    """The q-th percentile of `samples` (seconds) in milliseconds."""
    return float(np.percentile(np.asarray(samples) * 1e3, q))


def tree_bytes(path: Path) -> int:
    """Bytes of every file under `path`, as allocated on disk (a sparse file counts what it holds)."""
    total = 0
    for root, _, names in os.walk(path):
        for name in names:
            total += os.stat(os.path.join(root, name)).st_blocks * 512
    return total


def rss_bytes() -> int:
    """Resident set of this process."""
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) * 1024
    raise RuntimeError("no VmRSS")


def probe_rss(root: Path, kind: str) -> None:
    """(Child process) print the RSS growth of opening the map and serving one search + fetch."""
    index = HNSW if kind == "hnsw" else EXACT
    rng = np.random.default_rng(7)
    q = rng.standard_normal(256).astype(np.float32)
    q /= np.linalg.norm(q)
    MapStore(root)  # imports and store set-up before the baseline
    before = rss_bytes()
    m = MapStore(root).open_map(NAME, OpenOptions(verify="lazy", write_index_cache=False, index=index))
    m.fetch_centres([h.frame_id for h in m.search(q, 20)])
    print(json.dumps({"rss_bytes": rss_bytes() - before, "frames": m.frame_count, "kind": m.index_kind}))


def rss_per_frame(root: Path, kind: str) -> tuple[float, int]:
    """RAM bytes per frame of a fresh process serving the map with index `kind`, and the total."""
    out = subprocess.run(
        [sys.executable, __file__, "--probe-rss", str(root), kind],
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    data = json.loads(out.strip().splitlines()[-1])
    return data["rss_bytes"] / data["frames"], data["rss_bytes"]


def timed_open(root: Path, options: OpenOptions, drop_cache: bool, repeats: int) -> tuple[float, str]:
    """Median seconds to open the map on a fresh `MapStore`, and the index source of the last open."""
    times, source = [], ""
    for _ in range(repeats):
        if drop_cache:
            for path in (root / NAME / "index").glob("*.faiss"):
                path.unlink()
        start = time.perf_counter()
        m = MapStore(root).open_map(NAME, options)
        times.append(time.perf_counter() - start)
        source = m.open_report.index_source
        m.close()
    return float(np.median(times)), source


def make_queries(m, rng: np.random.Generator, n: int) -> np.ndarray:
    """Stored descriptors of random frames plus noise (cosine ~0.9 to their source), unit-normalised."""
    ids = m.frame_ids()
    picks = [ids[int(i)] for i in rng.integers(0, len(ids), n)]
    base = np.stack([r.descriptor for r in m.get_frames(picks)]).astype(np.float32)
    noise = rng.standard_normal(base.shape).astype(np.float32)
    noise /= np.linalg.norm(noise, axis=1, keepdims=True)
    q = base + 0.48 * noise
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def measure(root: Path, size: int, ingest: dict, args: argparse.Namespace) -> dict:
    """Every figure at the map's current size (see the module docstring)."""
    rng = np.random.default_rng(size)
    repeats = 1 if size >= 50_000 else args.repeats
    out: dict = {"frames": size, **ingest}
    out["disk_bytes_per_frame"] = tree_bytes(root / NAME) / size
    out["records_bytes_per_frame"] = tree_bytes(root / NAME / "records.lance") / size

    # Make the caches exist (exact and HNSW), then time opens.
    t0 = time.perf_counter()
    MapStore(root).open_map(NAME, OpenOptions(index=EXACT)).close()
    out["exact_cache_write_open_s"] = time.perf_counter() - t0
    for path in (root / NAME / "index").glob("*-hnsw.faiss"):
        path.unlink()
    t0 = time.perf_counter()
    MapStore(root).open_map(NAME, OpenOptions(verify="lazy", index=HNSW)).close()
    out["hnsw_build_open_s"] = time.perf_counter() - t0
    for label, options, drop in [
        ("open_lazy_cached_s", OpenOptions(verify="lazy", write_index_cache=False, index=EXACT), False),
        ("open_full_cached_s", OpenOptions(verify="full", write_index_cache=False, index=EXACT), False),
        ("open_lazy_hnsw_cached_s", OpenOptions(verify="lazy", write_index_cache=False, index=HNSW), False),
    ]:
        out[label], source = timed_open(root, options, drop, repeats)
        assert source == "cache", (label, source)
    t0 = time.perf_counter()
    bg = MapStore(root).open_map(NAME, OpenOptions(verify="background", write_index_cache=False, index=EXACT))
    out["open_background_cached_s"] = time.perf_counter() - t0
    assert bg.wait_verified(timeout_s=3600)
    out["background_verified_after_s"] = time.perf_counter() - t0
    bg.close()
    out["open_lazy_exact_rebuilt_s"], source = timed_open(
        root, OpenOptions(verify="lazy", write_index_cache=False, index=EXACT), True, 1
    )
    assert source == "rebuilt", source
    MapStore(root).open_map(NAME, OpenOptions(index=EXACT)).close()  # the exact cache back

    for kind in ("exact", "hnsw"):
        per_frame, total = rss_per_frame(root, kind)
        out[f"ram_bytes_per_frame_{kind}"] = per_frame
        out[f"ram_bytes_{kind}"] = total

    exact = MapStore(root).open_map(NAME, OpenOptions(verify="lazy", write_index_cache=False, index=EXACT))
    hnsw = MapStore(root).open_map(NAME, OpenOptions(verify="lazy", write_index_cache=False, index=HNSW))
    assert exact.index_kind == "flat" and hnsw.index_kind == "hnsw", (exact.index_kind, hnsw.index_kind)
    queries = make_queries(exact, rng, args.queries)
    for kind, m in (("exact", exact), ("hnsw", hnsw)):
        lat = []
        for q in queries:
            t0 = time.perf_counter()
            m.search(q, 20)
            lat.append(time.perf_counter() - t0)
        out[f"search_{kind}_p50_ms"], out[f"search_{kind}_p99_ms"] = ms(lat, 50), ms(lat, 99)
    r1, r20 = [], []
    for q in queries[: min(len(queries), 500)]:
        truth = [h.frame_id for h in exact.search(q, 20)]
        got = [h.frame_id for h in hnsw.search(q, 20)]
        r1.append(got[:1] == truth[:1])
        r20.append(len(set(got) & set(truth)) / len(truth))
    out["hnsw_recall_at_1"], out["hnsw_recall_at_20"] = float(np.mean(r1)), float(np.mean(r20))
    # Harder: queries unrelated to any stored frame (uniform on the sphere), where the top 20 are close.
    hard = rng.standard_normal((200, 256)).astype(np.float32)
    hard /= np.linalg.norm(hard, axis=1, keepdims=True)
    out["hnsw_recall_at_20_random_queries"] = float(
        np.mean(
            [
                len({h.frame_id for h in hnsw.search(q, 20)} & {h.frame_id for h in exact.search(q, 20)}) / 20
                for q in hard
            ]
        )
    )

    for kind, m in (("exact", exact), ("hnsw", hnsw)):
        for q in queries[:50]:  # first reads of each row fill the centres slab; time the steady state
            m.fetch_centres([h.frame_id for h in m.search(q, 20)])
        lat, geo = [], []
        for q in queries:
            t0 = time.perf_counter()
            ids = [h.frame_id for h in m.search(q, 20)]
            m.fetch_centres(ids)
            lat.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            m.fetch_geometry(ids[:1])
            geo.append(time.perf_counter() - t0)
        out[f"search_fetch20_{kind}_p50_ms"], out[f"search_fetch20_{kind}_p99_ms"] = ms(lat, 50), ms(lat, 99)
        out[f"fetch_geometry1_{kind}_p50_ms"] = ms(geo, 50)
    cold = MapStore(root).open_map(
        NAME, OpenOptions(verify="lazy", write_index_cache=False, index=EXACT, centres_slab=False)
    )
    lat = []
    for q in queries[:200]:
        t0 = time.perf_counter()
        cold.fetch_centres([h.frame_id for h in cold.search(q, 20)])
        lat.append(time.perf_counter() - t0)
    out["search_fetch20_lance_take_p50_ms"] = ms(lat, 50)
    for m in (exact, hnsw, cold):
        m.close()
    return out


def print_row(r: dict, prev: dict | None) -> None:
    """One size's figures, human-readable (RAM per frame as the growth since the previous size)."""
    n = r["frames"]
    print(f"--- {n} frames ---")
    if prev is not None:
        for kind in ("exact", "hnsw"):
            r[f"ram_marginal_bytes_per_frame_{kind}"] = (
                r[f"ram_bytes_{kind}"] - prev[f"ram_bytes_{kind}"]
            ) / (n - prev["frames"])
    if r.get("ingest_fps") is not None:
        print(
            f"ingest (records only): {r['ingest_fps']:.0f} frames/s; batch of {r['batch']} p50 "
            f"{r['batch_p50_ms']:.0f} ms, p99 {r['batch_p99_ms']:.0f} ms"
        )
    print(
        f"disk: {r['disk_bytes_per_frame'] / 1024:.1f} KiB/frame (records {r['records_bytes_per_frame'] / 1024:.1f}"
        f" KiB); RAM: exact {r['ram_bytes_per_frame_exact']:.0f} B/frame "
        f"({r['ram_bytes_exact'] / 2**20:.0f} MiB), HNSW {r['ram_bytes_per_frame_hnsw']:.0f} B/frame "
        f"({r['ram_bytes_hnsw'] / 2**20:.0f} MiB)"
        + (
            f"; growth since the previous size: exact {r['ram_marginal_bytes_per_frame_exact']:.0f} B/frame, "
            f"HNSW {r['ram_marginal_bytes_per_frame_hnsw']:.0f} B/frame"
            if prev is not None
            else ""
        )
    )
    print(
        f"open: lazy+cache {r['open_lazy_cached_s'] * 1e3:.0f} ms, full+cache {r['open_full_cached_s'] * 1e3:.0f} ms, "
        f"background+cache {r['open_background_cached_s'] * 1e3:.0f} ms (fully verified after "
        f"{r['background_verified_after_s']:.1f} s), "
        f"lazy+HNSW cache {r['open_lazy_hnsw_cached_s'] * 1e3:.0f} ms, lazy+exact rebuilt "
        f"{r['open_lazy_exact_rebuilt_s'] * 1e3:.0f} ms; HNSW build (open) {r['hnsw_build_open_s']:.1f} s"
    )
    print(
        f"search top20 exact p50 {r['search_exact_p50_ms']:.3f} / p99 {r['search_exact_p99_ms']:.3f} ms; "
        f"HNSW p50 {r['search_hnsw_p50_ms']:.3f} / p99 {r['search_hnsw_p99_ms']:.3f} ms; "
        f"HNSW recall@1 {r['hnsw_recall_at_1']:.3f}, recall@20 {r['hnsw_recall_at_20']:.3f} "
        f"(random queries: recall@20 {r['hnsw_recall_at_20_random_queries']:.3f})"
    )
    print(
        f"search+fetch_centres(20): exact p50 {r['search_fetch20_exact_p50_ms']:.2f} / p99 "
        f"{r['search_fetch20_exact_p99_ms']:.2f} ms, HNSW p50 {r['search_fetch20_hnsw_p50_ms']:.2f} / p99 "
        f"{r['search_fetch20_hnsw_p99_ms']:.2f} ms (from Lance without the slab: p50 "
        f"{r['search_fetch20_lance_take_p50_ms']:.2f} ms); fetch_geometry(1) p50 "
        f"{r['fetch_geometry1_exact_p50_ms']:.2f} ms"
    )
    sys.stdout.flush()


def main() -> None:
    if sys.argv[1:2] == ["--probe-rss"]:
        probe_rss(Path(sys.argv[2]), sys.argv[3])
        return
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", default="1000,10000,100000", help="comma-separated map sizes, ascending")
    parser.add_argument("--batch", type=int, default=64)
    parser.add_argument("--points", type=int, default=3000)
    parser.add_argument("--queries", type=int, default=1000)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument(
        "--root", type=Path, default=None, help="store folder, kept (default: a temporary one, removed)"
    )
    parser.add_argument("--json", type=Path, default=None, help="also write the figures here")
    args = parser.parse_args()
    sizes = sorted(int(s) for s in args.sizes.split(","))

    root = args.root or Path(tempfile.mkdtemp(prefix="bench-index-"))
    rng = np.random.default_rng(0)
    store = MapStore(root)
    if NAME in store.list_maps():  # --root of an earlier run: grow (or just re-measure) that map
        count = store.describe(NAME).frame_count
    else:
        store.create_map(NAME, MapConfig(model_fingerprint=FINGERPRINT, max_points=max(args.points, 1)))
        count = 0
    print(f"store {root}; {args.points} points/frame, batches of {args.batch}; cpu count {os.cpu_count()}")
    results: list[dict] = []
    try:
        for size in sizes:
            batch_s: list[float] = []
            batch_n: list[int] = []
            with store.open_map(NAME, OpenOptions(index=EXACT)) as m:
                if count > size:
                    raise SystemExit(f"the map at --root already holds {count} > {size} frames")
                while count < size:
                    batch = synthetic_batch(rng, count, min(args.batch, size - count), args.points)
                    t0 = time.perf_counter()
                    m.add_frames(batch)
                    batch_s.append(time.perf_counter() - t0)
                    batch_n.append(len(batch))
                    count += len(batch)
            ingest = (
                {
                    "ingest_fps": sum(batch_n) / sum(batch_s),
                    "batch": args.batch,
                    "batch_p50_ms": ms(batch_s, 50),
                    "batch_p99_ms": ms(batch_s, 99),
                }
                if batch_s
                else {}
            )
            results.append(measure(root, size, ingest, args))
            print_row(results[-1], results[-2] if len(results) > 1 else None)
            if args.json:
                args.json.write_text(json.dumps(results, indent=1))
    finally:
        if args.root is None:
            shutil.rmtree(root, ignore_errors=True)


if __name__ == "__main__":
    main()
