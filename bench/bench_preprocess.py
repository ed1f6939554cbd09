"""Per-stage latency of frame preprocessing on one core.

    python bench/bench_preprocess.py [--repeats N] [--code CHECKOUT] [--libraries]

Loads the first frame of TUM fr1/xyz from the shared data (PLACEREC_SHARED_DATA or ../shared/data)
when it is there, else renders a synthetic 640x480 room corner with a box, and prints the median
milliseconds of each stage and of the whole preprocess_frame call: wall clock and this thread's CPU
time (on a loaded machine the wall clock includes time spent waiting for a core; CPU time does not).

--code CHECKOUT times the model.geometry of another checkout (e.g. a `git worktree` of an older
commit) with this same script, so that before/after figures come from identical stages and frame.

The last rows time preprocess_frame as the service runs it, with a one-thread helper pool (the normals
on the helper, the pyramid on the calling thread); its CPU time is the calling thread's only. The
"served widths" rows build the kNN tables only as wide as the shipped cpu model reads them
(EncoderConfig.table_widths: 16 of the 98 level-0 neighbours), as the service does.

When the compiled kernels (model/geometry/_fastgeom.c, _fastcloud.c) are built, every stage is timed twice in the
same run, with them and with the numpy path (fastgeom.numpy_only()), and the two outputs are compared.

--libraries times, on the frame's own point sets at the served sizes, each kernel beside what a
maintained library offers for the same job (one thread each): the kNN searches by our kernel, scipy's
cKDTree (build + query, workers=1), faiss IndexFlatL2 (add + search, float32) and our numpy path
(cKDTree candidates re-sorted by (distance, index)); FPS and PCA normals by our kernel and by numpy.
"""

from __future__ import annotations

import os

# One core, as the latency target says; must be set before numpy loads its BLAS.
for _var in (
    "OMP_NUM_THREADS",
    "OPENBLAS_NUM_THREADS",
    "MKL_NUM_THREADS",
    "BLIS_NUM_THREADS",
    "NUMEXPR_NUM_THREADS",
    "VECLIB_MAXIMUM_THREADS",
):
    os.environ[_var] = "1"

import statistics  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from collections.abc import Callable  # noqa: E402
from concurrent.futures import ThreadPoolExecutor  # noqa: E402
from functools import partial  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402


def _code_root(argv: list[str]) -> Path:
    """The checkout whose model package is timed: --code CHECKOUT, else the one holding this script."""
    if "--code" in argv[:-1]:
        return Path(argv[argv.index("--code") + 1]).resolve()
    return Path(__file__).resolve().parents[1]


sys.path.insert(0, str(_code_root(sys.argv[1:])))

from model.geometry.frame import Intrinsics, RGBDFrame  # noqa: E402
from model.geometry.normals import estimate_normals  # noqa: E402
from model.geometry.preprocess import (  # noqa: E402
    PreprocessConfig,
    choose_voxel_size,
    pixel_stride,
    preprocess_frame,
)
from model.geometry.pyramid import build_pyramid  # noqa: E402
from model.geometry.rgbd import depth_to_points  # noqa: E402
from model.geometry.voxel import fixed_count_indices, voxel_downsample  # noqa: E402

TUM_FR1 = Intrinsics(fx=517.3, fy=516.5, cx=318.6, cy=255.3)


def load_frame() -> tuple[RGBDFrame, str]:
    """The first TUM fr1/xyz frame, or a synthetic one when the shared data are absent."""
    root = Path(
        os.environ.get("PLACEREC_SHARED_DATA", Path(__file__).resolve().parents[1] / ".." / "shared" / "data")
    )
    seq = root / "tum" / "rgbd_dataset_freiburg1_xyz_first10"
    depths = sorted((seq / "depth").glob("*.png"))
    colours = sorted((seq / "rgb").glob("*"))
    if depths and colours:
        from PIL import Image

        depth = np.asarray(Image.open(depths[0]))
        colour = np.asarray(Image.open(colours[0]).convert("RGB"))
        return RGBDFrame("tum", depth, 5000.0, TUM_FR1, colour), f"TUM fr1/xyz {depths[0].name}"
    return synthetic_frame(), "synthetic room corner + box (shared data not found)"


def synthetic_frame(height: int = 480, width: int = 640) -> RGBDFrame:
    """A camera looking into a room corner (floor, two walls) with a box on the floor; depth in mm."""
    v, u = np.mgrid[0:height, 0:width].astype(np.float64)
    rays = np.stack([(u - TUM_FR1.cx) / TUM_FR1.fx, (v - TUM_FR1.cy) / TUM_FR1.fy, np.ones_like(u)], axis=-1)
    # Planes n.x = d in camera coordinates; depth = nearest positive hit.
    planes = [
        ((0.0, -1.0, 0.0), -1.2),
        ((0.0, 0.0, 1.0), 4.0),
        ((1.0, 0.0, 0.3), 2.5),
        ((-1.0, 0.0, 0.4), 2.0),
    ]
    t = np.full((height, width), np.inf)
    for normal, dist in planes:
        denom = rays @ np.asarray(normal)
        with np.errstate(divide="ignore", invalid="ignore"):
            hit = dist / denom
        t = np.where((hit > 0) & (hit < t), hit, t)
    box_lo, box_hi = np.array([-0.3, 0.6, 1.8]), np.array([0.3, 1.2, 2.4])
    with np.errstate(divide="ignore", invalid="ignore"):
        t1, t2 = (box_lo - 0.0) / rays, (box_hi - 0.0) / rays
    near = np.minimum(t1, t2).max(axis=-1)
    far = np.maximum(t1, t2).min(axis=-1)
    t = np.where((near <= far) & (near > 0) & (near < t), near, t)
    depth = np.where(np.isfinite(t), t * 1000.0, 0).astype(np.uint16)
    colour = np.stack([(u * 0.4) % 256, (v * 0.5) % 256, ((u + v) * 0.3) % 256], axis=-1).astype(np.uint8)
    return RGBDFrame("synthetic", depth, 1000.0, TUM_FR1, colour)


def timings_ms(fn: Callable[[], object], repeats: int) -> tuple[float, float, float]:
    """(median wall, min wall, median thread CPU) milliseconds of fn() after one warm-up call."""
    fn()
    wall, cpu = [], []
    for _ in range(repeats):
        start, start_cpu = time.perf_counter(), time.thread_time()
        fn()
        cpu.append((time.thread_time() - start_cpu) * 1e3)
        wall.append((time.perf_counter() - start) * 1e3)
    return statistics.median(wall), min(wall), statistics.median(cpu)


def _fastgeom_module():
    """model.geometry.fastgeom of the timed checkout, or None for code from before it existed."""
    try:
        from model.geometry import fastgeom
    except ImportError:
        return None
    return fastgeom


def _same_input(a, b) -> bool:
    """The identity test's notion of equal between the two paths: points, FPS levels and kNN tables
    equal (both paths break ties by index), normals within 1e-5."""
    same = np.array_equal(a.points[:, [0, 1, 2, 6, 7, 8]], b.points[:, [0, 1, 2, 6, 7, 8]])
    same &= np.allclose(a.normals, b.normals, rtol=0, atol=1e-5)
    for x, y in zip((*a.levels, *a.edges, *a.self_edges), (*b.levels, *b.edges, *b.self_edges), strict=True):
        same &= np.array_equal(x, y)
    return bool(same)


def library_comparison(level0: np.ndarray, vox_xyz: np.ndarray, drawn: np.ndarray, repeats: int) -> None:
    """Median wall ms (one thread) of each kernel and its library alternatives on the frame's point sets."""
    import faiss
    from scipy.spatial import cKDTree

    from model.geometry import fastgeom
    from model.geometry.knn import nearest
    from model.geometry.sampling import farthest_point_sampling

    faiss.omp_set_num_threads(1)
    cfg = PreprocessConfig()
    level0 = np.ascontiguousarray(level0, dtype=np.float64)
    vox = np.ascontiguousarray(vox_xyz, dtype=np.float64)
    level1 = level0[farthest_point_sampling(level0, cfg.pyramid.sizes[0])]
    served = _served_widths()
    k_edges = served.edges[0] if served is not None else cfg.pyramid.knn[0]

    def tree(query: np.ndarray, reference: np.ndarray, k: int):
        return cKDTree(reference).query(query, k=k, workers=1)

    def flat(query: np.ndarray, reference: np.ndarray, k: int):
        index = faiss.IndexFlatL2(3)
        index.add(reference.astype(np.float32))
        return index.search(query.astype(np.float32), k)

    def numpy_path(query: np.ndarray, reference: np.ndarray, k: int):
        with fastgeom.numpy_only():
            return nearest(query, reference, k)

    searches = [
        (f"kNN edges0 800 in 3000, k {k_edges + 1}", level1, level0, k_edges + 1),
        (f"kNN edges0 800 in 3000, k {cfg.pyramid.knn[0] + 1}", level1, level0, cfg.pyramid.knn[0] + 1),
        (f"kNN self0 800 in 800, k {cfg.pyramid.knn[0] + 1}", level1, level1, cfg.pyramid.knn[0] + 1),
        (f"kNN normals {drawn.size} in {vox.shape[0]}, k {cfg.normal_k}", vox[drawn], vox, cfg.normal_k),
    ]
    enabled = fastgeom.enabled()
    print(f"libraries vs our kernels, {repeats} repeats, 1 thread, median wall ms (thread CPU ms)")
    print(f"  {'job':38s} {'ours (C)':>14s} {'cKDTree':>14s} {'faiss Flat':>14s} {'numpy path':>14s}")

    def cell(fn: Callable[[], object]) -> str:
        median, _, cpu = timings_ms(fn, repeats)
        return f"{median:7.2f} ({cpu:5.2f})"

    for name, *job in searches:
        ours = cell(partial(fastgeom.knn, *job)) if enabled else "not built"
        libs = " ".join(f"{cell(partial(fn, *job)):>14s}" for fn in (tree, flat, numpy_path))
        print(f"  {name:38s} {ours:>14s} {libs}")

    def numpy_fps(points: np.ndarray, n: int):
        with fastgeom.numpy_only():
            return farthest_point_sampling(points, n)

    def numpy_normals():
        with fastgeom.numpy_only():
            return estimate_normals(vox, k=cfg.normal_k, at=drawn)

    others = [
        ("FPS 800 of 3000", lambda: fastgeom.fps(level0, 800), lambda: numpy_fps(level0, 800)),
        ("FPS 300 of 800", lambda: fastgeom.fps(level1, 300), lambda: numpy_fps(level1, 300)),
        (
            f"normals at {drawn.size} (kNN + PCA)",
            lambda: estimate_normals(vox, k=cfg.normal_k, at=drawn),
            numpy_normals,
        ),
    ]
    for name, fast, slow in others:
        ours = cell(fast) if enabled else "not built"
        print(f"  {name:38s} {ours:>14s} {'-':>14s} {'-':>14s} {cell(slow):>14s}")


def parse_args(argv: list[str]) -> tuple[int, bool]:
    """(repeats, libraries) from [--repeats N] [--code CHECKOUT] [--libraries] (--code is read before
    the imports)."""
    # Three options; a parser library would be more code than the script needs.
    repeats, libraries = 30, False
    rest = list(argv)
    while rest:
        if rest[0] == "--libraries":
            libraries, rest = True, rest[1:]
            continue
        if len(rest) >= 2 and rest[0] == "--repeats" and rest[1].isdigit():
            repeats = int(rest[1])
        elif len(rest) >= 2 and rest[0] == "--code":
            pass
        else:
            raise SystemExit(
                "usage: python bench/bench_preprocess.py [--repeats N] [--code CHECKOUT] [--libraries]"
            )
        rest = rest[2:]
    return repeats, libraries


def _served_widths() -> object | None:
    """The kNN table widths the served cpu model reads (EncoderConfig.table_widths), or None for a
    checkout from before tables were narrowed."""
    from model.encoders.config import EncoderConfig
    from model.variants import get_variant

    if not hasattr(EncoderConfig, "table_widths"):
        return None
    cfg = get_variant("cpu")
    return cfg.encoder.table_widths(cfg.preprocess.pyramid)


def main(argv: list[str] | None = None) -> None:
    """Run the benchmark and print one line per stage."""
    argv = sys.argv[1:] if argv is None else argv
    repeats, libraries = parse_args(argv)
    cfg = PreprocessConfig()
    frame, source = load_frame()
    height, width = frame.shape
    stride = pixel_stride(height, width, cfg.max_pixels)

    def backproject():
        return depth_to_points(
            frame.depth,
            frame.depth_scale,
            frame.intrinsics,
            frame.color,
            min_range=cfg.min_range,
            max_range=cfg.max_range,
            stride=stride,
        )

    cloud = backproject()
    voxel = choose_voxel_size(cloud.xyz, cfg)
    vox_xyz, vox_rgb = voxel_downsample(cloud.xyz, cloud.rgb, voxel)
    idx = fixed_count_indices(vox_xyz.shape[0], cfg.num_points, np.random.default_rng(cfg.seed))
    level0 = vox_xyz[idx]
    if libraries:
        print(f"frame: {source}, {vox_xyz.shape[0]} distinct voxel points -> {cfg.num_points}")
        library_comparison(level0, vox_xyz, np.unique(idx), repeats)
        print(f"load average: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
        return
    stages = {
        "backproject": backproject,
        "voxel (size search + downsample)": lambda: voxel_downsample(
            cloud.xyz, cloud.rgb, choose_voxel_size(cloud.xyz, cfg)
        ),
        "count (fix to 3000)": lambda: fixed_count_indices(
            vox_xyz.shape[0], cfg.num_points, np.random.default_rng(cfg.seed)
        ),
        "normals (at the drawn points)": lambda: estimate_normals(vox_xyz, k=cfg.normal_k, at=np.unique(idx)),
        "FPS pyramid + kNN": lambda: build_pyramid(level0, cfg.pyramid),
        "total preprocess_frame": lambda: preprocess_frame(frame, cfg),
    }
    served = _served_widths()
    if served is not None:
        stages["FPS pyramid + kNN, served widths"] = lambda: build_pyramid(level0, cfg.pyramid, served)
    print(
        f"frame: {source}, {width}x{height}, stride {stride} -> {cloud.xyz.shape[0]} points, "
        f"voxel {voxel:.4f} m -> {vox_xyz.shape[0]} distinct -> {cfg.num_points}"
    )
    print(f"code: {Path(sys.modules[preprocess_frame.__module__].__file__).parents[2]}")
    fastgeom = _fastgeom_module()
    compiled = fastgeom is not None and fastgeom.enabled()
    if hasattr(fastgeom, "kernels_in_use"):
        print(f"compiled kernels in use: {fastgeom.kernels_in_use()}")
    else:
        print(f"compiled kernels (model.geometry._fastgeom): {'yes' if compiled else 'no, numpy only'}")
    if compiled and hasattr(fastgeom, "cloud_enabled") and not hasattr(fastgeom, "kernels_in_use"):
        print(
            f"compiled back-projection (model.geometry._fastcloud): {'yes' if fastgeom.cloud_enabled() else 'no'}"
        )
    print(f"{repeats} repeats, 1 thread: median wall ms (min wall), median thread CPU ms")
    for name, fn in stages.items():
        median, fastest, cpu = timings_ms(fn, repeats)
        line = f"  {name:34s} {median:7.2f} ({fastest:6.2f})  cpu {cpu:7.2f}"
        if compiled:
            with fastgeom.numpy_only():
                np_median, np_fastest, np_cpu = timings_ms(fn, repeats)
            line += f"   | numpy {np_median:7.2f} ({np_fastest:6.2f})  cpu {np_cpu:7.2f}"
        print(line)
    # The service's form: a one-thread helper pool takes the normals while this thread builds the pyramid.
    with ThreadPoolExecutor(1) as helper:
        median, fastest, cpu = timings_ms(lambda: preprocess_frame(frame, cfg, executor=helper), repeats)
        print(f"  {'total, with a 1-thread helper pool':34s} {median:7.2f} ({fastest:6.2f})  cpu {cpu:7.2f}")
        helped = preprocess_frame(frame, cfg, executor=helper)
        if served is not None:
            median, fastest, cpu = timings_ms(
                lambda: preprocess_frame(frame, cfg, executor=helper, widths=served), repeats
            )
            print(
                f"  {'total, helper pool, served widths':34s} {median:7.2f} ({fastest:6.2f})  cpu {cpu:7.2f}"
            )
            narrow = preprocess_frame(frame, cfg, widths=served)
            same = all(
                np.array_equal(a, b)
                for a, b in zip(
                    (*helped.pyramid.narrowed(served).edges, *helped.pyramid.narrowed(served).self_edges),
                    (*narrow.edges, *narrow.self_edges),
                    strict=True,
                )
            )
            print(f"served-width tables are the full tables' first columns: {same}")
    print(f"with and without the helper pool identical: {_same_input(helped, preprocess_frame(frame, cfg))}")
    if compiled:
        with fastgeom.numpy_only():
            reference = preprocess_frame(frame, cfg)
        print(f"compiled and numpy outputs identical: {_same_input(preprocess_frame(frame, cfg), reference)}")
    print(f"load average: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")


if __name__ == "__main__":
    main()
