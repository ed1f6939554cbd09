"""Map store benchmark: `python bench/bench_index.py [--frames 10000] [--points 3000] [--root DIR]`.

Builds a map of synthetic frames at CSCPR's shapes (256-d unit descriptors, 100 x 256 float16 centres,
`--points` points per frame) in batches of 64 and prints, as medians:
  * ingest frames/s (each batch durable and acknowledged: Lance commit, checksums, fsyncs, write
    read-back, manifest) and the per-batch latency;
  * open time with full checksum verification / lazy verification, each with the index cache and with
    the index rebuilt from the records; for exact and HNSW indexes;
  * search p50/p99 for top_n=20 on one thread (exact, HNSW, and HNSW recall@20 against exact);
  * fetch_centres(20) p50 (with and without per-row digest checks; before and after `compact()`
    merged the one-fragment-per-batch layout), get_frame p50;
  * size on disk.
Opens run in this process with a warm OS page cache (dropping it needs root), each on a new MapStore.
"""

from __future__ import annotations

import argparse
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from index import FrameRecord, IndexConfig, Intrinsics, MapConfig, MapStore, OpenOptions  # noqa: E402

FINGERPRINT = "bench-model"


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
            frame_id=f"frame-{start + i:06d}",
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


def percentile_ms(samples: list[float], q: float) -> float:
    """The q-th percentile of `samples` (seconds) in milliseconds."""
    return float(np.percentile(np.asarray(samples) * 1e3, q))


def timed_open(
    root: Path, name: str, options: OpenOptions, repeats: int, drop_cache: bool
) -> tuple[float, str]:
    """Median seconds to open the map (and the index source of the last open)."""
    times, source = [], ""
    for _ in range(repeats):
        if drop_cache:
            shutil.rmtree(root / name / "index", ignore_errors=True)
        start = time.perf_counter()
        m = MapStore(root).open_map(name, options)
        times.append(time.perf_counter() - start)
        source = m.open_report.index_source
    return statistics.median(times), source


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=10_000)
    parser.add_argument("--batch", type=int, default=64)
    parser.add_argument("--points", type=int, default=3000)
    parser.add_argument("--queries", type=int, default=1000)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--root", type=Path, default=None, help="store folder (default: a temporary one)")
    args = parser.parse_args()

    root = args.root or Path(tempfile.mkdtemp(prefix="bench-index-"))
    rng = np.random.default_rng(0)
    config = MapConfig(model_fingerprint=FINGERPRINT, max_points=max(args.points, 1))
    store = MapStore(root)
    store.create_map("bench", config)
    m = store.open_map("bench")

    batch_s: list[float] = []
    for start in range(0, args.frames, args.batch):
        batch = synthetic_batch(rng, start, min(args.batch, args.frames - start), args.points)
        t0 = time.perf_counter()
        m.add_frames(batch)
        batch_s.append(time.perf_counter() - t0)
    m.close()
    info = store.describe("bench")
    print(
        f"map: {info.frame_count} frames, {len(batch_s)} versions, {args.points} points/frame, store {root}"
    )
    print(
        f"ingest: {args.frames / sum(batch_s):.0f} frames/s (batches of {args.batch}); "
        f"batch latency p50 {percentile_ms(batch_s, 50):.1f} ms, p99 {percentile_ms(batch_s, 99):.1f} ms"
    )
    print(
        f"size on disk: {info.size_bytes / 2**20:.1f} MiB ({info.size_bytes / info.frame_count / 1024:.1f} KiB/frame)"
    )

    flat = OpenOptions(write_index_cache=False)
    lazy = OpenOptions(verify="lazy", write_index_cache=False)
    hnsw_cfg = IndexConfig(hnsw_threshold=0)
    for label, options, drop in [
        ("full verify + cached index", flat, False),
        ("full verify + index rebuilt", flat, True),
        ("lazy verify + cached index", lazy, False),
        ("lazy verify + index rebuilt", lazy, True),
    ]:
        if not drop:
            MapStore(root).open_map("bench").close()  # make sure the exact-index cache exists
        seconds, source = timed_open(root, "bench", options, args.repeats, drop)
        print(f"open (exact), {label}: {seconds * 1e3:.0f} ms [{source}]")
    m = MapStore(root).open_map("bench", flat)
    report = m.open_report
    print(
        f"  checksum verification: {report.bytes_verified / 2**20:.0f} MiB in {report.verify_s * 1e3:.0f} ms "
        f"({report.bytes_verified / 2**30 / max(report.verify_s, 1e-9):.2f} GiB/s)"
    )

    hnsw_build = OpenOptions(write_index_cache=True, index=hnsw_cfg)
    shutil.rmtree(root / "bench" / "index", ignore_errors=True)
    t0 = time.perf_counter()
    h = MapStore(root).open_map("bench", hnsw_build)
    print(
        f"open (HNSW), full verify + index built: {(time.perf_counter() - t0) * 1e3:.0f} ms [{h.open_report.index_source}]"
    )
    h.close()
    seconds, source = timed_open(
        root, "bench", OpenOptions(write_index_cache=False, index=hnsw_cfg), args.repeats, False
    )
    print(f"open (HNSW), full verify + cached index: {seconds * 1e3:.0f} ms [{source}]")
    h = MapStore(root).open_map("bench", OpenOptions(write_index_cache=False, index=hnsw_cfg))

    queries = rng.standard_normal((args.queries, 256), dtype=np.float32)
    queries /= np.linalg.norm(queries, axis=1, keepdims=True)
    for label, mp in (("exact", m), ("HNSW", h)):
        lat = []
        for q in queries:
            t0 = time.perf_counter()
            mp.search(q, 20)
            lat.append(time.perf_counter() - t0)
        print(
            f"search top_n=20 ({label}, 1 thread): p50 {percentile_ms(lat, 50):.3f} ms, p99 {percentile_ms(lat, 99):.3f} ms"
        )
    recall = np.mean(
        [
            len({x.frame_id for x in h.search(q, 20)} & {x.frame_id for x in m.search(q, 20)}) / 20
            for q in queries[:200]
        ]
    )
    print(f"HNSW recall@20 vs exact: {recall:.3f}")

    ids = m.frame_ids()
    unchecked = MapStore(root).open_map(
        "bench", OpenOptions(write_index_cache=False, verify_rows_on_read=False)
    )
    for label, mp in (("row digests checked", m), ("row digests not checked", unchecked)):
        lat = []
        for _ in range(200):
            sample = [ids[i] for i in rng.choice(len(ids), 20, replace=False)]
            t0 = time.perf_counter()
            mp.fetch_centres(sample)
            lat.append(time.perf_counter() - t0)
        print(
            f"fetch_centres(20), {label}: p50 {percentile_ms(lat, 50):.2f} ms, p99 {percentile_ms(lat, 99):.2f} ms"
        )
    t0 = time.perf_counter()
    compacted = MapStore(root).open_map("bench", OpenOptions(write_index_cache=False))
    compacted.compact()
    print(
        f"compact ({len(batch_s)} fragments -> {len(compacted.snapshot().dataset.get_fragments())}): "
        f"{time.perf_counter() - t0:.1f} s"
    )
    lat = []
    for _ in range(200):
        sample = [ids[i] for i in rng.choice(len(ids), 20, replace=False)]
        t0 = time.perf_counter()
        compacted.fetch_centres(sample)
        lat.append(time.perf_counter() - t0)
    print(
        f"fetch_centres(20) after compaction, row digests checked: p50 {percentile_ms(lat, 50):.2f} ms, "
        f"p99 {percentile_ms(lat, 99):.2f} ms"
    )
    lat = []
    for _ in range(100):
        fid = ids[int(rng.integers(len(ids)))]
        t0 = time.perf_counter()
        compacted.get_frame(fid)
        lat.append(time.perf_counter() - t0)
    print(f"get_frame: p50 {percentile_ms(lat, 50):.2f} ms")
    if args.root is None:
        shutil.rmtree(root, ignore_errors=True)


if __name__ == "__main__":
    main()
