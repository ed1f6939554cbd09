"""CSCC latency in torch (CPU): naive vs fast, one query against N candidates.

    python bench/bench_rerank_torch.py [--candidates 20] [--repeats 30] [--naive-repeats 3]

Prints, for 1 and 2 intra-op threads, the median milliseconds of ``score`` (CSCC only: the centres are
inputs, as at query time, when SCC ran at ingestion) for the naive form (l_c on all 10 000 pairs per
head), the fast form with each of its two first-layer variants, and naive / fast. The paper-size
reranker (init weights, random biases), batch 1 query, random centres, eval mode, inference_mode.
Wall-clock medians, plus the process CPU time (for one thread it is less sensitive to other load on a
shared machine; the load average is printed first).

Large activations make glibc malloc map and unmap memory on every call (page faults dominate the fast
form at N=20 on some VMs). ONNX Runtime keeps its own arena, so for numbers closer to what it sees, run
with e.g. ``MALLOC_MMAP_THRESHOLD_=4294967296 MALLOC_TRIM_THRESHOLD_=17179869184``.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from model.rerankers import RerankerConfig, build_reranker  # noqa: E402
from model.rerankers.cscc import CSCC  # noqa: E402


def medians(fn: Callable[[], object], repeats: int) -> tuple[float, float]:
    """(wall, process CPU) median milliseconds of fn over repeats calls, after one warm-up call."""
    fn()
    wall, cpu = [], []
    for _ in range(repeats):
        w0, c0 = time.perf_counter(), time.process_time()
        fn()
        wall.append(time.perf_counter() - w0)
        cpu.append(time.process_time() - c0)
    return statistics.median(wall) * 1e3, statistics.median(cpu) * 1e3


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--candidates", type=int, default=20)
    parser.add_argument("--repeats", type=int, default=30)
    parser.add_argument("--naive-repeats", type=int, default=3)
    parser.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    args = parser.parse_args()

    torch.manual_seed(0)
    reranker = build_reranker(RerankerConfig()).eval()
    with torch.no_grad():  # non-zero biases, so the naive/fast check below covers the l_c(0) term
        for module in reranker.modules():
            if isinstance(module, torch.nn.Linear):
                module.bias.normal_(0.0, 0.1)
    cscc = reranker.pair
    assert isinstance(cscc, CSCC)
    d = reranker.centre_dim
    query = torch.randn(1, 100, d)
    candidates = torch.randn(1, args.candidates, 100, d)

    def score(impl: str) -> Callable[[], torch.Tensor]:
        if impl == "naive":
            return lambda: torch.sigmoid(cscc.l_f(cscc.naive_features(query, candidates)))
        return lambda: torch.sigmoid(cscc.l_f(cscc.fast_features(query, candidates, impl)))  # type: ignore[arg-type]

    print(
        f"CSCC score, 1 query x N={args.candidates} candidates, paper size, torch {torch.__version__}, "
        f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs"
    )
    with torch.inference_mode():
        ref = score("naive")()
        for impl in ("split", "pairs"):
            err = (score(impl)() - ref).abs().max().item()
            print(f"  fast[{impl}] vs naive: max |score difference| = {err:.2e}")
        for threads in args.threads:
            torch.set_num_threads(threads)
            naive_wall, naive_cpu = medians(score("naive"), args.naive_repeats)
            print(f"threads={threads}")
            print(f"  naive          {naive_wall:9.2f} ms   (cpu {naive_cpu:9.2f} ms)")
            for impl in ("split", "pairs"):
                wall, cpu = medians(score(impl), args.repeats)
                print(
                    f"  fast[{impl:5s}]   {wall:9.2f} ms   (cpu {cpu:9.2f} ms)   "
                    f"naive/fast = {naive_wall / wall:6.1f}x"
                )


if __name__ == "__main__":
    main()
