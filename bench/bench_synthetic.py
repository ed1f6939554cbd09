"""Synthetic RGB-D generation speed on one core: `python bench/bench_synthetic.py [--frames N] [--scenes S]`.

Prints, for 320 x 240 frames (or --width/--height): the median milliseconds and frames/s of rendering
(structure, furniture, shading), of the sensor noise model and of a whole frame as SyntheticSource
yields it, over --frames frames of each of --scenes scenes; and the one-off cost per scene of building
it (floor plan, furniture, lights) and planning its camera tour. Wall-clock and process CPU time are
both given, since a loaded machine inflates the first.
"""

from __future__ import annotations

import os

# One core; must be set before numpy loads its BLAS.
for _var in (
    "OMP_NUM_THREADS",
    "OPENBLAS_NUM_THREADS",
    "MKL_NUM_THREADS",
    "BLIS_NUM_THREADS",
    "NUMEXPR_NUM_THREADS",
    "VECLIB_MAXIMUM_THREADS",
):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import statistics  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from model.data.synthetic import SyntheticConfig, synthetic_scenes  # noqa: E402
from model.data.synthetic.noise import noise_pool, noisy_color, noisy_depth_mm  # noqa: E402
from model.data.synthetic.textures import material_library  # noqa: E402


def _timed(fn, clock=time.perf_counter):  # type: ignore[no-untyped-def]
    start = clock()
    out = fn()
    return out, (clock() - start) * 1000.0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=40, help="frames timed per scene")
    parser.add_argument("--scenes", type=int, default=6)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--width", type=int, default=320)
    parser.add_argument("--height", type=int, default=240)
    args = parser.parse_args()

    _, library_ms = _timed(lambda: material_library(args.seed))
    cfg = SyntheticConfig(seed=args.seed, width=args.width, height=args.height, frames=max(args.frames, 2))
    sources = synthetic_scenes(args.scenes, args.seed, cfg)
    build, plan = [], []
    render_wall, render_cpu, noise_wall, frame_wall, frame_cpu = [], [], [], [], []
    for source in sources:
        _, ms = _timed(lambda s=source: s.scene)
        build.append(ms)
        _, ms = _timed(lambda s=source: s.trajectory)
        plan.append(ms)
        renderer = source.renderer
        renderer.render(source.poses[0])  # warm caches
        pool = noise_pool(args.seed, args.width * args.height)
        for i in range(len(source)):
            pose = source.poses[i]
            result, ms = _timed(lambda p=pose, r=renderer: r.render(p))
            render_wall.append(ms)
            _, ms = _timed(lambda p=pose, r=renderer: r.render(p), time.process_time)
            render_cpu.append(ms)
            rng = np.random.default_rng(i)
            _, ms = _timed(
                lambda r=result, g=rng, q=pool: (
                    noisy_depth_mm(r.depth, r.cos_incidence, g, q, cfg.depth_noise),
                    noisy_color(r.color, g, q, cfg.depth_noise),
                )
            )
            noise_wall.append(ms)
            _, ms = _timed(lambda s=source, k=i: s[k])
            frame_wall.append(ms)
            _, ms = _timed(lambda s=source, k=i: s[k], time.process_time)
            frame_cpu.append(ms)

    def line(name: str, values: list[float]) -> str:
        median = statistics.median(values)
        return f"  {name:<42} {median:8.2f} ms   {1000.0 / median:8.1f} /s"

    kinds = ", ".join(
        f"{s.name} ({s.scene.layout.kind}, {s.variant_kind}, {s.scene.prims.count} primitives)"
        for s in sources
    )
    print(
        f"synthetic RGB-D, {args.width}x{args.height}, one core, median over {len(frame_wall)} frames of {len(sources)} scenes"
    )
    print(f"  scenes: {kinds}")
    print(line("render (wall clock)", render_wall))
    print(line("render (process cpu)", render_cpu))
    print(line("sensor noise (wall clock)", noise_wall))
    print(line("whole frame, SyntheticSource[i] (wall)", frame_wall))
    print(line("whole frame, SyntheticSource[i] (cpu)", frame_cpu))
    print(f"  frames/s (whole frame, wall clock): {1000.0 / statistics.median(frame_wall):.1f}")
    print("per scene (one-off):")
    print(f"  material library (per seed, cached) {library_ms:8.1f} ms")
    print(line("build scene (plan, furniture, lights)", build).replace(" /s", " scenes/s"))
    print(line("plan camera tour", plan).replace(" /s", " tours/s"))


if __name__ == "__main__":
    main()
