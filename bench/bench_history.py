"""History benchmark: `python bench/bench_history.py [--commits 3000] [--frames 200] [--mode replace]`.

Makes one map of `--frames` tiny synthetic records (16-d descriptors, 8 x 16 centres, 64 points: the
cost measured is the store's per-commit work, not the data volume), then makes `--commits` commits of
one frame each through the index API, as an AR client streaming frames one by one would:
  * replace (default): each re-sends one of the map's frames with new content, so the live map keeps
    its size and everything the store grows by is history;
  * append: each adds a new frame (the live map grows by one frame per commit).
It prints the commit time (median, p90) of the first and last 100 commits and, at every
`--checkpoint` commits, the median of the last 100, the map folder's size on disk, its file count and
the number of versions the manifest keeps. `--no-compaction` turns the scheduled compaction off
(`HistoryPolicy.compact_every=0`): what the store did before history was bounded. `--grace-s` sets
how long the files of dropped versions stay for readers elsewhere (the default policy's 60 s means
the disk levels off only after the first minute of commits).

Measured on the shared 2-core development VM (load average ~8 from other work, so single medians
move by +-30%), 200 frames, replace mode:
  --commits 3000                  first 100 median 148 ms, last 100 180 ms; 8-12.5 MB, 1000-1700 files,
                                  18-70 versions kept at the checkpoints 500..3000 (596 s)
  --commits 3000 --grace-s 0      first 100 median 140 ms, last 100 140 ms; 2.0-3.0 MB, 126-334 files
                                  (504 s)
  --commits 1000 --no-compaction  first 100 median 190 ms, last 100 646 ms; 8.6 MB at 250 commits ->
                                  36 MB at 1000 (3209 files, 1002 versions), growing linearly (690 s)
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from index import FrameRecord, HistoryPolicy, Intrinsics, MapConfig, MapStore, OpenOptions  # noqa: E402

CONFIG = MapConfig(
    model_fingerprint="bench-history", descriptor_dim=16, num_centres=8, centre_dim=16, max_points=64
)
K = Intrinsics(525.0, 525.0, 319.5, 239.5, 640, 480)


def record(frame_id: str, rng: np.random.Generator) -> FrameRecord:
    """A small valid record with random content."""
    desc = rng.standard_normal(CONFIG.descriptor_dim).astype(np.float32)
    return FrameRecord(
        frame_id=frame_id,
        pose=np.eye(4),
        intrinsics=K,
        model_fingerprint=CONFIG.model_fingerprint,
        descriptor=desc / np.linalg.norm(desc),
        centres=rng.standard_normal((CONFIG.num_centres, CONFIG.centre_dim)).astype(np.float16),
        centre_xyz=rng.uniform(-3, 3, (CONFIG.num_centres, 3)).astype(np.float32),
        points=rng.uniform(-1, 1, (CONFIG.max_points, 9)).astype(np.float16),
    )


def folder_stats(path: Path) -> tuple[int, int]:
    """(bytes allocated on disk, file count) under `path`."""
    size = files = 0
    for root, _, names in os.walk(path):
        for name in names:
            try:
                st = os.stat(os.path.join(root, name))
            except FileNotFoundError:
                continue
            size += st.st_blocks * 512
            files += 1
    return size, files


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--commits", type=int, default=3000)
    parser.add_argument("--frames", type=int, default=200, help="frames of the map before the commits")
    parser.add_argument("--mode", choices=["replace", "append"], default="replace")
    parser.add_argument("--checkpoint", type=int, default=500)
    parser.add_argument("--no-compaction", action="store_true", help="scheduled compaction off")
    parser.add_argument(
        "--grace-s", type=float, default=None, help="HistoryPolicy.grace_s (default: the policy's)"
    )
    parser.add_argument("--dir", type=Path, default=None, help="where to put the store (default: a temp dir)")
    args = parser.parse_args()

    policy = HistoryPolicy(compact_every=0) if args.no_compaction else HistoryPolicy()
    if args.grace_s is not None:
        policy = dataclasses.replace(policy, grace_s=args.grace_s)
    root = Path(tempfile.mkdtemp(prefix="bench-history-", dir=args.dir))
    try:
        store = MapStore(root / "store", options=OpenOptions(history=policy))
        store.create_map("m", CONFIG)
        folder = store.root / "m"
        rng = np.random.default_rng(0)
        m = store.open_map("m")
        m.add_frames([record(f"f{i:05d}", rng) for i in range(args.frames)])
        print(
            f"map of {args.frames} frames; {args.commits} one-frame commits ({args.mode}); policy "
            f"keep_versions={policy.keep_versions} compact_every={policy.compact_every} "
            f"grace_s={policy.grace_s:g} fragment_rows={policy.fragment_rows}"
        )
        print(
            f"{'commits':>8} {'median ms (last 100)':>21} {'p90 ms':>7} {'size KiB':>9} {'files':>6} {'versions':>8}"
        )
        times = []
        start = time.perf_counter()
        for i in range(args.commits):
            fid = f"f{i % args.frames:05d}" if args.mode == "replace" else f"n{i:06d}"
            rec = record(fid, rng)
            t0 = time.perf_counter()
            m.add_frames([rec])
            times.append(time.perf_counter() - t0)
            if (i + 1) % args.checkpoint == 0 or i + 1 == args.commits:
                last = np.asarray(times[-100:]) * 1000.0
                size, files = folder_stats(folder)
                print(
                    f"{i + 1:>8} {np.median(last):>21.1f} {np.percentile(last, 90):>7.1f} "
                    f"{size / 1024:>9.0f} {files:>6} {len(m.versions()):>8}",
                    flush=True,
                )
        elapsed = time.perf_counter() - start
        first, last = np.asarray(times[:100]) * 1000.0, np.asarray(times[-100:]) * 1000.0
        print(
            f"commit time: first 100 median {np.median(first):.1f} ms (p90 {np.percentile(first, 90):.1f}), "
            f"last 100 median {np.median(last):.1f} ms (p90 {np.percentile(last, 90):.1f}); "
            f"{args.commits} commits in {elapsed:.0f} s; frames at the end {m.frame_count}"
        )
        m.close()
    finally:
        shutil.rmtree(root, ignore_errors=True)


if __name__ == "__main__":
    main()
