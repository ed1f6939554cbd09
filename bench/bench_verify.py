"""Keypoint extraction and verification cost on one core: `python bench/bench_verify.py [--queries 40]`.

The issue-14 targets: keypoint extraction at ingest <= 10 ms per VGA frame, verification + refinement
of 5 candidates <= 15 ms median per query. Real TUM frames (fr1/rpy and fr3/teddy from ../shared/data):
map = every 6th frame, queries = the frames 3 later; each query is verified against the 5 map frames
nearest its ground-truth pose (the candidates a good ranking gives; which ones barely changes the cost,
which grows with their keypoint matches). The settings are the shipped model's (localization.json).

Printed: per sequence, the median (and p90) wall-clock milliseconds and the calling thread's CPU
milliseconds of `frame_keypoints` (ORB detection at the configured scale + lifting) and of
`verify_candidates` (matching, RANSAC, ICP) with its stage medians, the keypoints per frame, and the
share of queries verified within 5 cm / 5 degrees. One thread everywhere (set before numpy loads).
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from model.data.sources import open_source  # noqa: E402
from model.geometry.preprocess import PreprocessConfig, preprocess_frame  # noqa: E402
from model.geometry.registration.keypoint_pose import KeypointCandidate, verify_candidates  # noqa: E402
from model.geometry.registration.keypoints import frame_keypoints  # noqa: E402
from model.geometry.registration.rigid import pose_error, rotation_angle_deg  # noqa: E402
from model.localization import read_localization  # noqa: E402
from service.settings import shipped_model_dir  # noqa: E402

DATA = Path(os.environ.get("PLACEREC_SHARED_DATA", ROOT / ".." / "shared" / "data"))
SEQUENCES = {
    "fr1/rpy": DATA / "tum" / "rgbd_dataset_freiburg1_rpy",
    "fr3/teddy": DATA / "tum" / "rgbd_dataset_freiburg3_teddy_first200",
}


def _timed(fn):  # type: ignore[no-untyped-def]
    wall, cpu = time.perf_counter(), time.thread_time()
    out = fn()
    return out, (time.perf_counter() - wall) * 1e3, (time.thread_time() - cpu) * 1e3


def _stats(values: list[float]) -> dict[str, float]:
    return {"p50": round(float(np.median(values)), 2), "p90": round(float(np.percentile(values, 90)), 2)}


def bench_sequence(path: Path, queries: int, model_dir: Path) -> dict:
    loc = read_localization(model_dir)
    src = open_source("tum", path)
    map_idx = list(range(0, len(src), 6))
    q_idx = [i + 3 for i in map_idx if i + 3 < len(src)][:queries]
    pre = PreprocessConfig()
    cache: dict[int, tuple] = {}
    extract_wall: list[float] = []
    extract_cpu: list[float] = []

    def frame(i: int) -> tuple:
        if i not in cache:
            f = src[i]
            kp, wall, cpu = _timed(lambda f=f: frame_keypoints(f, loc.keypoints))
            extract_wall.append(wall)
            extract_cpu.append(cpu)
            cache[i] = (f, kp, preprocess_frame(f, pre))
        return cache[i]

    poses = {i: src[i].pose for i in map_idx}
    verify_wall: list[float] = []
    verify_cpu: list[float] = []
    stages: dict[str, list[float]] = {}
    good = 0
    for qi in q_idx:
        f, kp, net = frame(qi)

        def distance(j: int, f=f) -> float:
            rel = np.linalg.inv(poses[j]) @ f.pose
            return float(np.linalg.norm(rel[:3, 3]) + 0.02 * rotation_angle_deg(rel[:3, :3]))

        nearest = sorted(map_idx, key=distance)[: loc.verification.candidates]
        cands = []
        for j in nearest:
            cf, ck, cn = frame(j)
            cands.append(KeypointCandidate(str(j), ck.xyz, ck.descriptors, cn.xyz, cn.normals, cf.pose))
        v, wall, cpu = _timed(
            lambda kp=kp, net=net, cands=cands: verify_candidates(
                kp.xyz, kp.descriptors, net.xyz, net.normals, cands, loc.verification
            )
        )
        verify_wall.append(wall)
        verify_cpu.append(cpu)
        for k, ms in v.timing_ms.items():
            stages.setdefault(k, []).append(ms)
        if v.pose is not None:
            t, r = pose_error(v.pose, f.pose)
            good += t <= 0.05 and r <= 5.0
    return {
        "queries": len(q_idx),
        "keypoints_per_frame_p50": float(np.median([len(c[1]) for c in cache.values()])),
        "extract_ms_wall": _stats(extract_wall),
        "extract_ms_cpu": _stats(extract_cpu),
        "verify_ms_wall": _stats(verify_wall),
        "verify_ms_cpu": _stats(verify_cpu),
        "verify_stage_ms_p50": {k: round(float(np.median(v)), 2) for k, v in stages.items()},
        "verified_within_5cm_5deg": round(good / max(len(q_idx), 1), 3),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--queries", type=int, default=40, help="Queries per sequence.")
    parser.add_argument("--model-dir", type=Path, default=shipped_model_dir())
    args = parser.parse_args()
    import cv2

    cv2.setNumThreads(1)
    out = {"benchmark": "keypoint extraction and verification, one thread", "load_before": os.getloadavg()[0]}
    for name, path in SEQUENCES.items():
        if not path.is_dir():
            raise SystemExit(f"{path} not found (../shared/data or PLACEREC_SHARED_DATA)")
        out[name] = bench_sequence(path, args.queries, args.model_dir)
    out["load_after"] = os.getloadavg()[0]
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
