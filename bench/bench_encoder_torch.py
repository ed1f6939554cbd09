"""Torch CPU latency of the PoCo encoder per frame: `python bench/bench_encoder_torch.py [options]`.

Batch 1, eval mode, torch.inference_mode, median (and min) milliseconds of the encoder forward for each
variant and thread count (torch.set_num_threads). The input is the first TUM fr1/xyz frame from the
shared data (PLACEREC_SHARED_DATA or ../shared/data) when present, else a synthetic room.

glibc returns freed blocks over 128 KiB to the kernel, so every forward page-faults its large
[M x K x C] neighbourhood tensors afresh (~25 % of the paper model's time on this machine). By default
the bench raises the mmap and trim thresholds (mallopt) like a long-running trainer or server would;
--no-malloc-tuning measures the process as started. Other processes on the machine skew the numbers:
the load average is printed with them.

    --variants paper cpu   --threads 1 2   --repeats 30   --warmup 3   --no-malloc-tuning
"""

from __future__ import annotations

import argparse
import ctypes
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from model.batch import collate  # noqa: E402
from model.encoders.poco import PoCoEncoder  # noqa: E402
from model.geometry.frame import Intrinsics, RGBDFrame  # noqa: E402
from model.geometry.preprocess import NetworkInput, PreprocessConfig, preprocess_frame, preprocess_points  # noqa: E402
from model.networks.complexity import encoder_table  # noqa: E402
from model.variants import get_variant  # noqa: E402

TUM_FR1 = Intrinsics(fx=517.3, fy=516.5, cx=318.6, cy=255.3)
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3


def tune_malloc() -> bool:
    """Keep freed large blocks in the heap (glibc); False where that is not glibc."""
    try:
        libc = ctypes.CDLL("libc.so.6")
    except OSError:
        return False
    return bool(libc.mallopt(_M_MMAP_THRESHOLD, 1 << 30) and libc.mallopt(_M_TRIM_THRESHOLD, 1 << 30))


def load_input(preprocess: PreprocessConfig | None = None) -> tuple[NetworkInput, str]:
    """The first TUM fr1/xyz frame preprocessed (with `preprocess`, default the cpu variant's input), or a
    synthetic room when the shared data are absent."""
    preprocess = preprocess or PreprocessConfig()
    default = Path(__file__).resolve().parents[1] / ".." / "shared" / "data"
    seq = Path(os.environ.get("PLACEREC_SHARED_DATA", default)) / "tum" / "rgbd_dataset_freiburg1_xyz_first10"
    depths, colours = sorted((seq / "depth").glob("*.png")), sorted((seq / "rgb").glob("*"))
    if depths and colours:
        from PIL import Image

        depth = np.asarray(Image.open(depths[0]))
        colour = np.asarray(Image.open(colours[0]).convert("RGB"))
        frame = RGBDFrame("tum", depth, 5000.0, TUM_FR1, colour)
        return preprocess_frame(frame, preprocess), f"TUM fr1/xyz {depths[0].name}"
    rng = np.random.default_rng(0)
    u, v = rng.uniform(-2, 2, 40_000), rng.uniform(-1.5, 1.2, 40_000)
    xyz = np.stack([u, v, 3.0 + 0.4 * np.sin(2 * u) + 0.3 * np.cos(3 * v)], axis=1)
    net = preprocess_points(xyz, rng.uniform(0, 1, xyz.shape), preprocess)
    return net, "synthetic surface (shared data not found)"


def time_forward(
    encoder: PoCoEncoder, batch: dict[str, torch.Tensor], repeats: int, warmup: int
) -> list[float]:
    """Milliseconds of `repeats` forwards after `warmup` untimed ones."""
    times = []
    with torch.inference_mode():
        for i in range(warmup + repeats):
            start = time.perf_counter()
            encoder.forward_batch(batch)
            if i >= warmup:
                times.append((time.perf_counter() - start) * 1000.0)
    return times


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--variants", nargs="+", default=["paper", "cpu"])
    parser.add_argument("--threads", nargs="+", type=int, default=[1, 2])
    parser.add_argument("--repeats", type=int, default=30)
    parser.add_argument("--warmup", type=int, default=3)
    parser.add_argument("--no-malloc-tuning", action="store_true")
    args = parser.parse_args()

    tuned = False if args.no_malloc_tuning else tune_malloc()
    frame, source = load_input()
    batch = collate([frame])
    print(f"input: {source}; torch {torch.__version__}; malloc tuning {'on' if tuned else 'off'}")
    print(f"{'variant':<16}{'params M':>9}{'GMAC spec':>10}{'GMAC impl':>10}{'threads':>8}"
          f"{'median ms':>10}{'min ms':>8}{'load':>6}")  # fmt: skip
    for name in args.variants:
        torch.manual_seed(0)
        encoder = PoCoEncoder(get_variant(name).encoder).eval()
        total = encoder_table(encoder)[-1]
        for threads in args.threads:
            torch.set_num_threads(threads)
            times = time_forward(encoder, batch, args.repeats, args.warmup)
            print(f"{name:<16}{total.params / 1e6:>9.2f}{total.macs_spec / 1e9:>10.3f}"
                  f"{total.macs_implemented / 1e9:>10.3f}{threads:>8}{statistics.median(times):>10.1f}"
                  f"{min(times):>8.1f}{os.getloadavg()[0]:>6.1f}")  # fmt: skip


if __name__ == "__main__":
    main()
