"""ONNX Runtime latency of the encoder graph (encoder + SCC) per frame, through service.runtime.

    python bench/bench_encoder_onnx.py [--variants cpu cpu_fast paper] [--threads 1 2] [--repeats 20] [--models DIR]
    python bench/bench_encoder_onnx.py --model-dir model/weights/cpu_fast --threads 1    # a model folder
    python bench/bench_encoder_onnx.py --model-dir model/weights/cpu_fast --threads 1 --batch 1 4 8   # batching
    python bench/bench_encoder_onnx.py --variants cpu --session-options [--rounds 6]

For each variant: exports a randomly initialised model folder (model.export.export_model_dir; reused
from --models DIR when it holds one; --model-dir times given folders instead), then times
ModelRuntime.embed on the first TUM fr1/xyz frame preprocessed with that model's own PreprocessConfig
(its point count and pyramid; preprocessing excluded; bench/bench_preprocess.py times that) with 1 and 2 intra-op
threads (spinning off, as served). Prints the median and min milliseconds, and for one thread an ONNX
Runtime profile: kernel time by operator type and by encoder stage (the module prefix of the node
names), as milliseconds per frame. Other processes on the machine skew the numbers: the load average
is printed with them.

--session-options times the served session settings against alternatives (2 intra-op threads, 2 inter-op
threads in parallel mode, the batch axis fixed to 1, denormals as zero, no CPU memory arena), one
ONNX Runtime session each, in interleaved rounds so that they share the machine's ups and downs; it
prints the median of the per-round medians and each round's.
"""

from __future__ import annotations

import argparse
import collections
import dataclasses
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


def time_embed(
    runtime: ModelRuntime, frame: object, repeats: int, warmup: int = 3, batch: int = 1
) -> list[float]:
    """Milliseconds per frame of `repeats` embed() calls (embed_batch of `batch` copies when batch > 1)
    after `warmup` untimed ones."""
    times = []
    for i in range(warmup + repeats):
        start = time.perf_counter()
        if batch == 1:
            runtime.embed(frame)  # type: ignore[arg-type]
        else:
            runtime.embed_batch([frame] * batch)  # type: ignore[list-item]
        if i >= warmup:
            times.append((time.perf_counter() - start) * 1e3 / batch)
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


def _session_variants(path: Path) -> dict[str, ort.InferenceSession]:
    """The served SessionOptions (1 thread, sequential, no spinning) and one-change alternatives."""

    def make(change: str) -> ort.InferenceSession:
        threads = 2 if change == "2 intra-op threads" else 1
        options = session_options(RuntimeConfig(intra_op_threads=threads))
        if change == "2 inter-op threads, parallel":
            options.execution_mode = ort.ExecutionMode.ORT_PARALLEL
            options.inter_op_num_threads = 2
        elif change == "batch fixed to 1":
            options.add_free_dimension_override_by_name("batch", 1)
        elif change == "denormals as zero":
            options.add_session_config_entry("session.set_denormal_as_zero", "1")
        elif change == "no CPU memory arena":
            options.enable_cpu_mem_arena = False
        return ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])

    changes = (
        "served",
        "2 intra-op threads",
        "2 inter-op threads, parallel",
        "batch fixed to 1",
        "denormals as zero",
        "no CPU memory arena",
    )
    return {change: make(change) for change in changes}


def compare_sessions(path: Path, feed: dict, rounds: int, repeats: int) -> None:
    """Print the median ms of each session variant: per round the median of `repeats` runs."""
    sessions = _session_variants(path)
    inputs = {i.name: feed[i.name] for i in sessions["served"].get_inputs()}
    for session in sessions.values():
        session.run(None, inputs)  # warm-up
    medians: dict[str, list[float]] = {name: [] for name in sessions}
    for _ in range(rounds):
        for name, session in sessions.items():
            times = []
            for _ in range(repeats):
                start = time.perf_counter()
                session.run(None, inputs)
                times.append((time.perf_counter() - start) * 1e3)
            medians[name].append(statistics.median(times))
    for name, values in medians.items():
        rounds_text = " ".join(f"{v:.1f}" for v in values)
        print(f"  {name:<30} median {statistics.median(values):6.2f} ms   rounds: {rounds_text}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--variants", nargs="+", default=["cpu", "cpu_fast"])
    parser.add_argument("--model-dir", nargs="+", type=Path, default=None, help="Model folders to time.")
    parser.add_argument("--threads", nargs="+", type=int, default=[1, 2])
    parser.add_argument("--repeats", type=int, default=20)
    parser.add_argument(
        "--batch", nargs="+", type=int, default=[1], help="Frames per run (embed_batch; ms per frame)."
    )
    parser.add_argument("--profile-runs", type=int, default=10)
    parser.add_argument("--top", type=int, default=8)
    parser.add_argument("--models", type=Path, default=None, help="Folder to keep the exported models in.")
    parser.add_argument("--session-options", action="store_true", help="Compare session settings instead.")
    parser.add_argument("--rounds", type=int, default=6, help="Interleaved rounds of --session-options.")
    args = parser.parse_args()

    with tempfile.TemporaryDirectory() as tmp:
        root = args.models or Path(tmp)
        print(
            f"onnxruntime {ort.__version__}; load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs"
        )
        folders = args.model_dir or [model_folder(variant, root) for variant in args.variants]
        for folder in folders:
            served = ModelRuntime.from_dir(folder)
            variant = served.model_name if args.model_dir is None else str(folder)
            frame, source = load_input(served.preprocess_config)
            print(f"{variant}: input {source}, {served.preprocess_config.num_points} points")
            # The graph reads the kNN prefixes its encoder uses (ModelRuntime.table_widths).
            feed = collate_arrays(
                [dataclasses.replace(frame, pyramid=frame.pyramid.narrowed(served.table_widths))]
            )
            if args.session_options:
                print(f"{variant}: session settings, {args.rounds} interleaved rounds of {args.repeats} runs")
                compare_sessions(folder / "encoder.onnx", feed, args.rounds, args.repeats)
                continue
            for threads in args.threads:
                for batch in args.batch:
                    runtime = ModelRuntime.from_dir(
                        folder, RuntimeConfig(intra_op_threads=threads, max_batch=max(args.batch))
                    )
                    times = time_embed(runtime, frame, args.repeats, batch=batch)
                    per = "" if batch == 1 else f" batch={batch} per frame"
                    print(
                        f"{variant:<8} threads={threads}{per}  median {statistics.median(times):7.1f} ms  "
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
