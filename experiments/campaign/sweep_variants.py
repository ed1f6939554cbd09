"""Latency sweep of input-size candidates for a served variant within encoder + SCC <= 20 ms on one core.

    OMP_NUM_THREADS=1 python experiments/campaign/sweep_variants.py [--repeats 30] [--rounds 3]

Every candidate keeps the cpu variant's network widths (so model/weights/cpu/checkpoint.pt loads into it
unchanged and training starts from it with --init) and shrinks the input: num_points, pyramid levels 1-2
(level 3 stays 100 centres x 20 neighbours for the reranker), voxel_target and the reducers' neighbour
count. Each is exported with random weights (model.export, as bench/bench_encoder_onnx.py does) and
timed through service.runtime.ModelRuntime with one intra-op thread on the first TUM fr1/xyz frame:
encoder + SCC (ModelRuntime.embed of the preprocessed input) and preprocessing (preprocess_frame with the
served table widths, one thread, no helper pool). Candidates are timed in interleaved rounds so they
share the machine's ups and downs; the median of the per-round medians is printed with the load average,
wall clock and this thread's CPU time (ONNX Runtime with one intra-op thread runs on the calling thread;
on a loaded machine the wall clock includes waiting for a core, the CPU time does not).
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import statistics  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from dataclasses import replace  # noqa: E402
from pathlib import Path  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402
import torch  # noqa: E402
from PIL import Image  # noqa: E402

from model.cscpr import CSCPRModel  # noqa: E402
from model.export import export_model_dir  # noqa: E402
from model.geometry.frame import Intrinsics, RGBDFrame  # noqa: E402
from model.geometry.preprocess import preprocess_frame  # noqa: E402
from model.geometry.pyramid import PyramidConfig  # noqa: E402
from model.variants import ModelConfig, get_variant  # noqa: E402
from service.runtime import ModelRuntime, RuntimeConfig  # noqa: E402

TUM_FR1 = Intrinsics(fx=517.3, fy=516.5, cx=318.6, cy=255.3)


def candidates() -> dict[str, ModelConfig]:
    cpu = get_variant("cpu")

    def make(points: int, l1: int, l2: int, voxel: tuple[int, int], k: int) -> ModelConfig:
        pyr = PyramidConfig(sizes=(l1, l2, 100, 40, 20), knn=(min(98, l1 - 1), min(50, l2 - 1), 20, 10, 10))
        pre = replace(cpu.preprocess, num_points=points, voxel_target=voxel, pyramid=pyr)
        enc = replace(cpu.encoder, reducer_neighbours=(k, k, None, None))
        return ModelConfig(f"p{points}_{l1}_{l2}_k{k}", enc, cpu.reranker, pre)

    dense = cpu.preprocess.voxel_target  # the shipped voxel target: normals from the same neighbourhoods

    def narrow(cfg: ModelConfig, k: tuple[int | None, ...]) -> ModelConfig:
        return replace(cfg, name=f"{cfg.name}_r{k[2]}", encoder=replace(cfg.encoder, reducer_neighbours=k))

    return {
        "cpu": cpu,
        "p1500_400_200_k8": make(1500, 400, 200, dense, 8),
        "p1500_400_200_k8_r10": narrow(make(1500, 400, 200, dense, 8), (8, 8, 10, 5)),
        "p1200_300_150_k8_r10": narrow(make(1200, 300, 150, dense, 8), (8, 8, 10, 5)),
        "p1000_300_150_k6_r10": narrow(make(1000, 300, 150, dense, 6), (6, 6, 10, 5)),
    }


def frame() -> RGBDFrame:
    seq = ROOT.parent / "shared" / "data" / "tum" / "rgbd_dataset_freiburg1_xyz_first10"
    depth = np.asarray(Image.open(sorted((seq / "depth").glob("*.png"))[0]))
    colour = np.asarray(Image.open(sorted((seq / "rgb").glob("*"))[0]).convert("RGB"))
    return RGBDFrame("tum", depth, 5000.0, TUM_FR1, colour)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=30)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--only", nargs="*", default=None)
    args = parser.parse_args()
    torch.set_num_threads(1)
    rgbd = frame()
    cands = {k: v for k, v in candidates().items() if not args.only or k in args.only}
    runs = {}
    with tempfile.TemporaryDirectory() as tmp:
        for name, cfg in cands.items():
            torch.manual_seed(0)
            folder = export_model_dir(CSCPRModel(cfg).eval(), Path(tmp) / name, trained=False, verify=False)
            runtime = ModelRuntime.from_dir(folder, RuntimeConfig(intra_op_threads=1))
            widths = cfg.encoder.table_widths(cfg.preprocess.pyramid)
            net = preprocess_frame(rgbd, cfg.preprocess, widths=widths)
            runs[name] = (runtime, net, cfg, widths)
        enc: dict[str, list[float]] = {n: [] for n in runs}
        pre: dict[str, list[float]] = {n: [] for n in runs}
        enc_cpu: dict[str, list[float]] = {n: [] for n in runs}
        pre_cpu: dict[str, list[float]] = {n: [] for n in runs}
        load_before = os.getloadavg()
        for _ in range(args.rounds):
            for name, (runtime, net, cfg, widths) in runs.items():
                for _ in range(3):
                    runtime.embed(net)
                t, c = [], []
                for _ in range(args.repeats):
                    s, sc = time.perf_counter(), time.thread_time()
                    runtime.embed(net)
                    t.append((time.perf_counter() - s) * 1e3)
                    c.append((time.thread_time() - sc) * 1e3)
                enc[name].append(statistics.median(t))
                enc_cpu[name].append(statistics.median(c))
                t, c = [], []
                for _ in range(max(5, args.repeats // 3)):
                    s, sc = time.perf_counter(), time.thread_time()
                    preprocess_frame(rgbd, cfg.preprocess, widths=widths)
                    t.append((time.perf_counter() - s) * 1e3)
                    c.append((time.thread_time() - sc) * 1e3)
                pre[name].append(statistics.median(t))
                pre_cpu[name].append(statistics.median(c))
        print(
            f"load average {load_before[0]:.2f} before, {os.getloadavg()[0]:.2f} after, on {os.cpu_count()} CPUs; {args.rounds} rounds x {args.repeats}"
        )
        for name in runs:
            cfg = runs[name][2]
            print(
                f"{name:<20} encoder+SCC median {statistics.median(enc[name]):6.1f} ms "
                f"(rounds {' '.join(f'{v:.1f}' for v in enc[name])}), thread CPU "
                f"{statistics.median(enc_cpu[name]):6.1f} ms; preprocess median "
                f"{statistics.median(pre[name]):6.1f} ms, thread CPU {statistics.median(pre_cpu[name]):6.1f} ms;"
                f" points {cfg.preprocess.num_points} "
                f"pyramid {cfg.preprocess.pyramid.sizes[:2]} k {cfg.encoder.reducer_neighbours[:2]}"
            )


if __name__ == "__main__":
    main()
