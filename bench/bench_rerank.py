"""Reranking latency, one query against N candidates: naive torch, fast torch, fast ONNX (the served path).

    python bench/bench_rerank.py [--variants paper cpu] [--candidates 20] [--threads 1 2]
                                 [--repeats 30] [--naive-repeats 3]

For each variant's reranker (random init, biases and weights perturbed so that no term vanishes) and
each thread count: the median milliseconds of scoring N random-centre candidates with CSCC's naive form
(l_c on all M x M pairs per head) and its fast form in torch (inference_mode), the fast form as the
exported reranker.onnx through service.runtime (ModelRuntime.rerank, spinning off), and naive / fast.
The largest score difference between the three is printed as a check. glibc's malloc thresholds are
raised as in bench_encoder_torch.py (ONNX Runtime has its own arena). The load average is printed: other
processes on the machine skew the numbers.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402
import torch  # noqa: E402
from bench_encoder_torch import tune_malloc  # noqa: E402

from model.cscpr import CSCPRModel  # noqa: E402
from model.export.onnx_export import ExportConfig, export_reranker  # noqa: E402
from model.export.sidecar import RERANKER_FILE  # noqa: E402
from model.fingerprint import model_fingerprint  # noqa: E402
from model.rerankers.cscc import CSCC  # noqa: E402
from model.variants import get_variant  # noqa: E402
from service.runtime import RuntimeConfig  # noqa: E402
from service.runtime.model_files import read_graph  # noqa: E402
from service.runtime.sessions import open_session  # noqa: E402


def median_ms(fn: Callable[[], object], repeats: int) -> float:
    """Median wall milliseconds of fn over repeats calls, after one warm-up call."""
    fn()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times) * 1e3


def bench_model(variant: str) -> CSCPRModel:
    """The variant with every reranker parameter perturbed (non-zero biases exercise l_c(0))."""
    torch.manual_seed(0)
    model = CSCPRModel(get_variant(variant)).eval()
    with torch.no_grad():
        for p in model.reranker.parameters():
            p.add_(torch.randn_like(p) * 0.02)
    return model


def bench_variant(variant: str, folder: Path, args: argparse.Namespace) -> None:
    """Print one line per thread count for variant's reranker (exported into folder)."""
    model = bench_model(variant)
    cscc = model.reranker.pair
    assert isinstance(cscc, CSCC), f"{variant}: not a CSCC reranker"
    rcfg = model.cfg.reranker
    gen = torch.Generator().manual_seed(1)
    query = torch.randn(1, rcfg.num_centres, rcfg.centre_dim, generator=gen)
    candidates = torch.randn(1, args.candidates, rcfg.num_centres, rcfg.centre_dim, generator=gen)
    folder.mkdir(parents=True, exist_ok=True)
    fingerprint = model_fingerprint(model.cfg, model.state_dict())
    path = export_reranker(
        model, folder / RERANKER_FILE, fingerprint, {"variant": variant}, False, ExportConfig(folder)
    )
    feed = {"query_centres": query[0].numpy(), "candidate_centres": candidates[0].numpy()}

    def naive() -> torch.Tensor:
        return torch.sigmoid(cscc.l_f(cscc.naive_features(query, candidates))).squeeze(-1)

    def fast() -> torch.Tensor:
        return cscc(query, candidates)

    print(
        f"{variant}: heads {rcfg.heads} x head_dim {rcfg.head_dim}, max_matches {rcfg.max_matches}, "
        f"hidden {rcfg.cscc_hidden}/{rcfg.score_hidden}, masked_pairs {rcfg.masked_pairs}"
    )
    for threads in args.threads:
        torch.set_num_threads(threads)
        graph = read_graph(path, "reranker", verify_sha256=True)
        session, _, _ = open_session(graph, RuntimeConfig(intra_op_threads=threads))

        def onnx(session: object = session) -> np.ndarray:
            return session.run(None, feed)[0]  # type: ignore[attr-defined]

        with torch.inference_mode():
            ref, got = naive()[0].numpy(), fast()[0].numpy()
            t_naive = median_ms(naive, args.naive_repeats)
            t_fast = median_ms(fast, args.repeats)
        t_onnx = median_ms(onnx, args.repeats)
        err = max(float(np.abs(got - ref).max()), float(np.abs(onnx() - ref).max()))
        print(
            f"  threads={threads}  naive torch {t_naive:8.2f} ms  fast torch {t_fast:7.2f} ms  "
            f"fast ONNX {t_onnx:6.2f} ms  naive/fast torch {t_naive / t_fast:5.1f}x  "
            f"naive/fast ONNX {t_naive / t_onnx:6.1f}x  max |diff| {err:.1e}  (load {os.getloadavg()[0]:.1f})"
        )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--variants", nargs="+", default=["paper", "cpu"])
    parser.add_argument("--candidates", type=int, default=20)
    parser.add_argument("--threads", nargs="+", type=int, default=[1, 2])
    parser.add_argument("--repeats", type=int, default=30)
    parser.add_argument("--naive-repeats", type=int, default=3)
    args = parser.parse_args()

    tuned = tune_malloc()
    print(
        f"CSCC, 1 query x N={args.candidates} candidates; torch {torch.__version__}; malloc tuning "
        f"{'on' if tuned else 'off'}; load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs"
    )
    with tempfile.TemporaryDirectory() as tmp:
        for variant in args.variants:
            bench_variant(variant, Path(tmp) / variant, args)


if __name__ == "__main__":
    main()
