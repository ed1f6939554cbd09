"""ONNX Runtime latency of the encoder graph (encoder + SCC) per frame, through service.runtime.

    python bench/bench_encoder_onnx.py [--variants paper cpu] [--threads 1 2] [--repeats 20] [--models DIR]

For each variant: exports a randomly initialised model folder (model.export.export_model_dir; reused
from --models DIR when it holds one), then times ModelRuntime.embed on the first TUM fr1/xyz frame's
network input (preprocessing excluded; bench/bench_preprocess.py times that) with 1 and 2 intra-op
threads (spinning off, as served). Prints the median and min milliseconds, and for one thread an ONNX
Runtime profile: kernel time by operator type and by encoder stage (the module prefix of the node
names), as milliseconds per frame. Other processes on the machine skew the numbers: the load average
is printed with them.
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import onnxruntime as ort  # noqa: E402
from bench_encoder_torch import load_input  # noqa: E402

from model.geometry.network_feed import collate_arrays  # noqa: E402
from service.runtime import ModelRuntime, RuntimeConfig  # noqa: E402
from service.runtime.sessions import session_options  # noqa: E402


def model_folder(variant: str, root: Path) -> Path:
    """root/variant as an exported random-init model folder (exported now unless already there)."""
    import torch

    from model.cscpr import CSCPRModel
    from model.export import export_model_dir
    from model.variants import get_variant

    torch.manual_seed(0)
    model = CSCPRModel(get_variant(variant)).eval()
    # export_model_dir skips graphs whose sidecar already names this model (same seed -> same weights).
    return export_model_dir(model, root / variant, trained=False, verify=False)


def time_embed(runtime: ModelRuntime, frame: object, repeats: int, warmup: int = 3) -> list[float]:
    """Milliseconds of `repeats` embed() calls after `warmup` untimed ones."""
    times = []
    for i in range(warmup + repeats):
        start = time.perf_counter()
        runtime.embed(frame)  # type: ignore[arg-type]
        if i >= warmup:
            times.append((time.perf_counter() - start) * 1e3)
    return times


def profile(path: Path, feed: dict, runs: int) -> tuple[collections.Counter, collections.Counter, float]:
    """ONNX Runtime kernel microseconds per run by op type and by stage, over `runs` single-thread runs
    (a warm-up run is not profiled: it goes to a session without profiling first, which warms the page
    cache and the allocator alike)."""
    options = session_options(RuntimeConfig(intra_op_threads=1))
    options.enable_profiling = True
    with tempfile.TemporaryDirectory() as tmp:
        options.profile_file_prefix = str(Path(tmp) / "encoder")
        session = ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])
        inputs = {i.name: feed[i.name] for i in session.get_inputs()}
        for _ in range(runs):
            session.run(None, inputs)
        events = json.loads(Path(session.end_profiling()).read_text())
    by_op: collections.Counter = collections.Counter()
    by_stage: collections.Counter = collections.Counter()
    total = 0.0
    for event in events:
        if event.get("cat") != "Node" or not event["name"].endswith("_kernel_time"):
            continue
        name = event["name"].removesuffix("_kernel_time").removeprefix("fused ").strip("/")
        parts = name.split("/")
        depth = 3 if parts[0] == "encoder" else 2
        by_op[event["args"]["op_name"]] += event["dur"] / runs
        by_stage["/".join(parts[:depth])] += event["dur"] / runs
        total += event["dur"] / runs
    return by_op, by_stage, total


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--variants", nargs="+", default=["paper", "cpu"])
    parser.add_argument("--threads", nargs="+", type=int, default=[1, 2])
    parser.add_argument("--repeats", type=int, default=20)
    parser.add_argument("--profile-runs", type=int, default=10)
    parser.add_argument("--top", type=int, default=8)
    parser.add_argument("--models", type=Path, default=None, help="Folder to keep the exported models in.")
    args = parser.parse_args()

    frame, source = load_input()
    feed = collate_arrays([frame])
    with tempfile.TemporaryDirectory() as tmp:
        root = args.models or Path(tmp)
        print(
            f"input: {source}; onnxruntime {ort.__version__}; load average {os.getloadavg()[0]:.2f} "
            f"on {os.cpu_count()} CPUs"
        )
        for variant in args.variants:
            folder = model_folder(variant, root)
            for threads in args.threads:
                runtime = ModelRuntime.from_dir(folder, RuntimeConfig(intra_op_threads=threads))
                times = time_embed(runtime, frame, args.repeats)
                print(
                    f"{variant:<8} threads={threads}  median {statistics.median(times):7.1f} ms  "
                    f"min {min(times):7.1f} ms  (load {os.getloadavg()[0]:.1f})"
                )
            by_op, by_stage, total = profile(folder / "encoder.onnx", feed, args.profile_runs)
            per = 1e-3  # microseconds -> milliseconds
            print(f"  profile, 1 thread: kernels {total * per:.1f} ms per frame")
            print("    by op:    " + ", ".join(f"{k} {v * per:.1f}" for k, v in by_op.most_common(args.top)))
            print(
                "    by stage: " + ", ".join(f"{k} {v * per:.1f}" for k, v in by_stage.most_common(args.top))
            )


if __name__ == "__main__":
    main()
