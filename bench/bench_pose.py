"""Latency of 6-DoF pose estimation for one query against its top candidate, on one thread.

    python bench/bench_pose.py [--repeats N]

The problem is the serving one: 100 SCC centres per frame (float16 features, 256 wide) matched by
cosine similarity (half of the pairs wrong), RANSAC on the pairs, point-to-plane ICP of ~3000 float32
query points (800 used) against ~3000 stored float32 points with normals. The scene is the synthetic
room corner of model.geometry.registration.synthetic (known answer, so the errors are printed too).
Printed for the whole estimate_pose call, with the candidate's k-d tree built inside and with it cached
(ICPTarget): the median CPU time of the calling thread (what the call costs on a core of its own) and
the wall-clock median / p10 / p90 / min (what it took on this machine, with whatever else was running);
then the wall-clock median of each stage and the load average, which says how far the wall clock was
stretched by other processes.
When ../shared/data (or PLACEREC_SHARED_DATA) holds TUM fr1/xyz, ICP alone on real frames 0 -> 5 is
timed as well (initialised 5 cm / 3 degrees off the ground truth).
"""

from __future__ import annotations

import os

# One thread, as the latency target says; must be set before numpy loads its BLAS.
for _var in (
    "OMP_NUM_THREADS",
    "OPENBLAS_NUM_THREADS",
    "MKL_NUM_THREADS",
    "BLIS_NUM_THREADS",
    "NUMEXPR_NUM_THREADS",
    "VECLIB_MAXIMUM_THREADS",
):
    os.environ[_var] = "1"

import sys  # noqa: E402
import time  # noqa: E402
from collections.abc import Callable  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from model.geometry.pose import make_pose, rigid_inverse  # noqa: E402
from model.geometry.registration import ICPTarget, PoseConfig, estimate_pose, icp, pose_error  # noqa: E402
from model.geometry.registration.synthetic import make_pair, random_motion  # noqa: E402


def _times(fn: Callable[[], object], repeats: int) -> tuple[np.ndarray, np.ndarray]:
    """(wall-clock ms [repeats], CPU ms of this thread [repeats]) of fn() after three warm-up calls.

    With one thread, the CPU time is what the call costs when it has a core to itself: on a shared,
    oversubscribed machine the wall clock also counts the time other processes held the core.
    """
    for _ in range(3):
        fn()
    wall = np.empty(repeats)
    cpu = np.empty(repeats)
    for i in range(repeats):
        start, start_cpu = time.perf_counter(), time.thread_time()
        fn()
        wall[i] = (time.perf_counter() - start) * 1e3
        cpu[i] = (time.thread_time() - start_cpu) * 1e3
    return wall, cpu


def _line(name: str, times: tuple[np.ndarray, np.ndarray]) -> str:
    wall, cpu = times
    p10, p50, p90 = np.percentile(wall, [10, 50, 90])
    return (
        f"{name:<42} CPU median {np.median(cpu):6.2f} ms (p90 {np.percentile(cpu, 90):6.2f}) | "
        f"wall median {p50:6.2f} ms, p10 {p10:6.2f}, p90 {p90:6.2f}, min {wall.min():6.2f}"
    )


def _real_icp(repeats: int) -> None:
    """ICP timing and error on TUM fr1/xyz frames 0 -> 5, when the shared data are present."""
    env = os.environ.get("PLACEREC_SHARED_DATA")
    root = Path(env) if env else Path(__file__).resolve().parents[1] / ".." / "shared" / "data"
    path = root / "tum" / "rgbd_dataset_freiburg1_xyz_first10"
    if not path.is_dir():
        print(f"(no real data at {path}; skipping the real-frame ICP line)")
        return
    from model.data.sources import open_source
    from model.geometry.preprocess import preprocess_frame

    source = open_source("tum", path, load_color=False)
    cand_frame, query_frame = source[0], source[5]
    cand, query = preprocess_frame(cand_frame), preprocess_frame(query_frame)
    truth = rigid_inverse(cand_frame.pose) @ query_frame.pose
    off = make_pose(random_motion(3.0, 0.05, np.random.default_rng(1))[:3, :3], np.zeros(3))
    off[:3, 3] = random_motion(3.0, 0.05, np.random.default_rng(1))[:3, 3]
    initial = off @ truth
    target = ICPTarget(cand.xyz, cand.normals)
    cfg = PoseConfig().icp
    result = icp(query.xyz, target, initial, cfg, query_normals=query.normals)
    t_err, r_err = pose_error(result.transform, truth)
    ms = _times(lambda: icp(query.xyz, target, initial, cfg, query_normals=query.normals), repeats)
    print(_line("ICP only, TUM fr1/xyz 0->5 (cached tree)", ms))
    print(
        f"    error vs ground truth {t_err * 100:.2f} cm / {r_err:.2f} deg, fitness {result.fitness:.2f}, "
        f"rmse {result.rmse * 1000:.1f} mm, {result.iterations} iterations"
    )


def main(repeats: int = 200) -> None:
    pair = make_pair(
        num_points=3000, num_centres=100, outlier_ratio=0.5, point_noise=0.003, centre_noise=0.02
    )
    cfg = PoseConfig()
    est = estimate_pose(pair.query, pair.candidate, cfg)
    t_err, r_err = pose_error(est.query_to_candidate, pair.query_to_candidate)
    print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores; 1 thread; {repeats} repeats")
    print(
        f"estimate: {est.correspondences} pairs, {est.inliers} inliers, {est.ransac_iterations} hypotheses, "
        f"{est.icp_iterations} ICP iterations, fitness {est.fitness:.2f}, rmse {est.rmse * 1000:.1f} mm, "
        f"confidence {est.confidence:.3f}; error {t_err * 1000:.2f} mm / {r_err:.3f} deg"
    )
    whole = _times(lambda: estimate_pose(pair.query, pair.candidate, cfg), repeats)
    print(_line("estimate_pose (k-d tree built per call)", whole))
    target = ICPTarget(pair.candidate.points, pair.candidate.normals)
    cached = _times(lambda: estimate_pose(pair.query, pair.candidate, cfg, target=target), repeats)
    print(_line("estimate_pose (cached ICPTarget)", cached))
    stages: dict[str, list[float]] = {}
    for _ in range(repeats):
        for name, ms in estimate_pose(pair.query, pair.candidate, cfg).timing_ms.items():
            stages.setdefault(name, []).append(ms)
    print("stage medians: " + ", ".join(f"{k} {np.median(v):.2f} ms" for k, v in stages.items()))
    _real_icp(repeats)


if __name__ == "__main__":
    count = 200
    if "--repeats" in sys.argv:
        count = int(sys.argv[sys.argv.index("--repeats") + 1])
    main(count)
