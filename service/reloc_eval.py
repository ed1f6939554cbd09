"""Relocalization of the served pipeline on real sequences: `placerec eval --pose --scene ...`.

What a map server does, measured end to end with the exported model (ONNX, no torch) and a temporary
store: each scene's map frames are ingested with their ground-truth poses, its queries are localized,
and the answers are compared with the ground truth.

Protocol (a scene ``NAME=SOURCE:PATH``): the map is every ``map_every``-th frame (default 6) and the
queries are the frames ``query_offset`` (3) after each map frame, so no query is a map frame. A scene
``NAME=SOURCE:MAP_PATH+SOURCE:QUERY_PATH`` maps one recording and queries another of the same place
(every ``query_every``-th frame; e.g. TUM fr1/xyz against fr1/rpy, which share their world frame).
Only queries that overlap some map frame by more than ``min_overlap`` (30 %) of their ground-truth
voxels count (model.geometry.overlap.coverage, 5 cm world voxels). Out-of-map queries: every scene's
map is also queried with up to ``max_out_of_map`` queries of every scene of another place (scenes that
map the same sequence are one place) and of the ``--negatives`` sequences; they must never be LOCALIZED.

Methods, side by side on the same queries and candidates:
  served       keypoint verification + ICP refinement (the service's default)
  no_icp       keypoint verification, RANSAC pose, decided on inliers alone
  centres      the geometry-only SCC-centre pose (maps without keypoints, queries without colour)
  oracle       keypoint verification + ICP against the ground-truth best map frame only
Per scene and method: the fraction of all (counted) queries LOCALIZED within 5 cm / 5 deg and within
10 cm / 10 deg, LOCALIZED with a wrong pose (> 25 cm or > 10 deg), poses within 10 cm / 10 deg whatever
the decision, median errors, the out-of-map LOCALIZED rate and the median time per stage.

Calibration (``--calibrate-on NAME``): the served evidence (keypoint inliers, ICP fitness) of those
scenes' in-map and out-of-map queries chooses the operating point (model.localization
choose_operating_point: the most correct LOCALIZED answers with at most 1 % wrong and no out-of-map
query accepted) and fits the confidence model; ``--write-calibration`` writes it into the model
folder's localization.json. The other scenes are then evaluated with it (held out from the
calibration).
"""

from __future__ import annotations

import dataclasses
import json
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from model.data.sources import open_source
from model.geometry.frame import RGBDFrame
from model.geometry.overlap import coverage, frame_voxels
from model.geometry.registration.keypoint_pose import KeypointCandidate
from model.geometry.registration.keypoints import frame_keypoints
from model.geometry.registration.rigid import pose_error
from model.geometry.rgbd import depth_to_points
from model.localization import (
    KeypointDecision,
    LocalizationConfig,
    choose_operating_point,
    fit_confidence_model,
    write_localization,
)
from service.cli.batch_inputs import encode_color_jpeg, encode_depth_png
from service.decode import decode_frame
from service.frames import FrameInput
from service.recognizer import Recognizer, pose_step_for
from service.settings import Settings

METHODS = ("served", "no_icp", "centres", "oracle")
WITHIN = ((0.05, 5.0), (0.10, 10.0))
WRONG = (0.25, 10.0)


class SceneSpecError(ValueError):
    """A --scene / --negatives value that cannot be read."""


@dataclass(frozen=True)
class SceneSpec:
    """One held-out scene: where its map and queries come from (see the module docstring)."""

    name: str
    map_source: tuple[str, str]
    query_source: tuple[str, str] | None = None
    # This scene's own map_every / query_offset (None: the protocol's), e.g. for a keyframe sequence.
    map_every: int | None = None
    query_offset: int | None = None

    @staticmethod
    def parse_source(text: str) -> tuple[str, str]:
        kind, sep, path = text.partition(":")
        if not sep or not kind or not path:
            raise SceneSpecError(
                f"{text!r}: expected SOURCE:PATH (e.g. tum:/data/rgbd_dataset_freiburg3_teddy)"
            )
        return kind, path

    @classmethod
    def parse(cls, text: str) -> SceneSpec:
        """``NAME[@EVERY,OFFSET]=SOURCE:PATH`` or ``NAME=SOURCE:MAP_PATH+SOURCE:QUERY_PATH``."""
        head, sep, rest = text.partition("=")
        name, _, split = head.partition("@")
        if not sep or not name:
            raise SceneSpecError(f"{text!r}: expected NAME[@EVERY,OFFSET]=SOURCE:PATH[+SOURCE:QUERY_PATH]")
        every = offset = None
        if split:
            try:
                every, offset = (int(v) for v in split.split(","))
            except ValueError:
                raise SceneSpecError(f"{text!r}: @EVERY,OFFSET must be two integers, e.g. @2,1") from None
            if every < 2 or not 0 < offset < every:
                raise SceneSpecError(f"{text!r}: need EVERY >= 2 and 0 < OFFSET < EVERY")
        parts = rest.split("+")
        if len(parts) > 2:
            raise SceneSpecError(f"{text!r}: at most one '+' (map + query sequences)")
        query = cls.parse_source(parts[1]) if len(parts) == 2 else None
        return cls(name, cls.parse_source(parts[0]), query, every, offset)


@dataclass(frozen=True)
class Protocol:
    """The split of a scene into map and queries, and what counts (module docstring)."""

    map_every: int = 6
    query_offset: int = 3
    query_every: int = 1
    min_overlap: float = 0.3
    max_out_of_map: int = 20
    overlap_stride: int = 4

    def __post_init__(self) -> None:
        if self.map_every < 2 or not 0 < self.query_offset < self.map_every or self.query_every < 1:
            raise SceneSpecError("need map_every >= 2, 0 < query_offset < map_every and query_every >= 1")


def frame_input(frame: RGBDFrame, with_pose: bool) -> FrameInput:
    k = frame.intrinsics
    return FrameInput(
        frame_id=frame.frame_id.replace("/", "_"),
        color=None if frame.color is None else encode_color_jpeg(frame.color),
        depth=encode_depth_png(frame.depth),
        depth_scale=float(frame.depth_scale),
        intrinsics=(k.fx, k.fy, k.cx, k.cy),
        pose=tuple(float(v) for v in np.asarray(frame.pose).reshape(16)) if with_pose else None,
        timestamp=frame.timestamp,
    )


def build_map(rec: Recognizer, name: str, frames: list[RGBDFrame]) -> None:
    """Create map `name` and ingest `frames` with their ground-truth poses; every frame must be stored."""
    rec.create_map(name)
    for i in range(0, len(frames), 16):
        batch = [frame_input(f, with_pose=True) for f in frames[i : i + 16]]
        result = rec.ingest(name, batch)
        if result.stored != len(batch):
            bad = [o for o in result.outcomes if not o.stored]
            raise SceneSpecError(f"{name}: map frames rejected: {bad[:3]}")


def scene_voxels(frame: RGBDFrame, stride: int) -> np.ndarray:
    pts = depth_to_points(frame.depth, frame.depth_scale, frame.intrinsics, stride=stride)
    return frame_voxels(pts.xyz, frame.pose)


@dataclass
class _Scene:
    spec: SceneSpec
    map_frames: list[RGBDFrame]
    queries: list[RGBDFrame]
    best: list[str]  # the ground-truth best map frame id of each counted query
    best_overlap: list[float]
    skipped: int = 0


def _load_scene(spec: SceneSpec, proto: Protocol) -> _Scene:
    src = open_source(*spec.map_source)
    every = spec.map_every or proto.map_every
    offset = spec.query_offset or proto.query_offset
    map_idx = list(range(0, len(src), every))
    map_frames = [src[i] for i in map_idx]
    if spec.query_source is None:
        qsrc, q_idx = src, [i + offset for i in map_idx if i + offset < len(src)]
    else:
        qsrc = open_source(*spec.query_source)
        q_idx = list(range(0, len(qsrc), proto.query_every))
    map_vox = [scene_voxels(f, proto.overlap_stride) for f in map_frames]
    scene = _Scene(spec, map_frames, [], [], [])
    for i in q_idx:
        frame = qsrc[i]
        vox = scene_voxels(frame, proto.overlap_stride)
        covs = [coverage(vox, m) if len(vox) else 0.0 for m in map_vox]
        j = int(np.argmax(covs))
        if covs[j] <= proto.min_overlap:
            scene.skipped += 1
            continue
        scene.queries.append(frame)
        scene.best.append(map_frames[j].frame_id.replace("/", "_"))
        scene.best_overlap.append(float(covs[j]))
    return scene


@dataclass
class Answer:
    """One method's answer to one query (errors: inf without a pose)."""

    scene: str
    map: str
    query: str
    method: str
    in_map: bool
    localized: bool
    t_err: float
    r_err: float
    inliers: int
    inlier_ratio: float
    fitness: float
    confidence: float
    timing_ms: dict[str, float] = field(default_factory=dict)


def _answer(scene: str, map_id: str, query: RGBDFrame, method: str, in_map: bool, result: Any) -> Answer:
    t_err, r_err = (float("inf"), float("inf"))
    if result.pose is not None and query.pose is not None:
        t_err, r_err = pose_error(np.asarray(result.pose).reshape(4, 4), query.pose)
    ev = result.evidence
    return Answer(
        scene=scene,
        map=map_id,
        query=query.frame_id,
        method=method,
        in_map=in_map,
        localized=result.status == "LOCALIZED",
        t_err=float(t_err),
        r_err=float(r_err),
        inliers=0 if ev is None else int(ev.inliers),
        inlier_ratio=0.0 if ev is None else float(ev.inlier_ratio),
        fitness=float("nan") if ev is None or ev.icp_fitness is None else float(ev.icp_fitness),
        confidence=float(result.pose_confidence or 0.0),
        timing_ms=dict(result.timing_ms),
    )


class _Oracle:
    """The served verification against one given map frame (the ground-truth best)."""

    def __init__(self, recognizer: Recognizer) -> None:
        self.rec = recognizer

    def localize(self, map_id: str, frame: FrameInput, best: str) -> Any:
        from service.results import LocalizeResult, PoseEvidence

        rec = self.rec
        decoded = decode_frame(frame, rec.config.limits)
        net = rec._network_input(decoded)
        keypoints = frame_keypoints(decoded, rec.runtime.localization.keypoints)  # type: ignore[arg-type]
        view = rec._map(map_id).snapshot()
        geo = view.fetch_geometry([best])
        stored = view.fetch_keypoints([best])[0]
        cand = KeypointCandidate(
            best,
            stored.xyz,
            stored.descriptors,
            geo.points[0][:, 0:3].astype(np.float32),
            geo.points[0][:, 3:6].astype(np.float32),
            geo.poses[0],
        )
        out = rec.pose_step.verify(keypoints, net, [cand])
        return LocalizeResult(
            status="LOCALIZED" if out.accepted else "NOT_LOCALIZED",
            matches=[],
            map_version=view.version,
            timing_ms=out.timing_ms,
            pose=out.pose,
            pose_confidence=out.confidence if out.pose is not None else None,
            evidence=PoseEvidence(
                "keypoints",
                out.candidate,
                1,
                out.matches,
                out.inliers,
                out.inlier_ratio,
                None if np.isnan(out.fitness) else out.fitness,
            ),
        )


def _variant(base: Recognizer, settings: Settings, method: str, loc: LocalizationConfig) -> Recognizer:
    """A recognizer on the same runtime and store that answers with `method`'s pose."""
    step = pose_step_for(base.runtime, settings)
    step = replace(step, keypoint_decision=loc.keypoint_decision, confidence=loc.confidence)
    config = base.config
    if method == "no_icp":
        step = replace(
            step,
            verification=replace(step.verification, refine=False),
            keypoint_decision=KeypointDecision(
                min_inliers=int(loc.calibration.get("no_icp_min_inliers", loc.keypoint_decision.min_inliers)),
                min_fitness=None,
            ),
        )
    elif method == "centres":
        config = replace(config, keypoints=False)
    return Recognizer(base.runtime, base.store, config, base.metrics, step)


def summarize(answers: list[Answer]) -> dict[str, Any]:
    """Per scene and method: the figures of the module docstring."""
    out: dict[str, Any] = {}
    keys = sorted({(a.scene, a.method) for a in answers})
    for scene, method in keys:
        rows = [a for a in answers if a.scene == scene and a.method == method]
        inm = [a for a in rows if a.in_map]
        outm = [a for a in rows if not a.in_map]
        n = max(len(inm), 1)

        def within(a: Answer, t: float, r: float) -> bool:
            return a.t_err <= t and a.r_err <= r

        posed = [a for a in inm if np.isfinite(a.t_err)]
        stages = sorted({k for a in inm for k in a.timing_ms})
        entry = {
            "queries": len(inm),
            "localized": sum(a.localized for a in inm) / n,
            "localized_within_5cm_5deg": sum(a.localized and within(a, *WITHIN[0]) for a in inm) / n,
            "localized_within_10cm_10deg": sum(a.localized and within(a, *WITHIN[1]) for a in inm) / n,
            "localized_wrong": sum(a.localized and not within(a, *WRONG) for a in inm) / n,
            "pose_within_10cm_10deg": sum(within(a, *WITHIN[1]) for a in inm) / n,
            "median_t_err_m": float(np.median([a.t_err for a in posed])) if posed else None,
            "median_r_err_deg": float(np.median([a.r_err for a in posed])) if posed else None,
            "out_of_map_queries": len(outm),
            "out_of_map_localized": (sum(a.localized for a in outm) / len(outm)) if outm else None,
            "median_ms": {k: float(np.median([a.timing_ms.get(k, 0.0) for a in inm])) for k in stages},
            # How pose_confidence reads: its mean over the LOCALIZED answers vs their share within 10 cm / 10 deg.
            "mean_confidence_localized": float(np.mean([a.confidence for a in inm if a.localized]))
            if any(a.localized for a in inm)
            else None,
            "accuracy_localized": float(np.mean([within(a, *WITHIN[1]) for a in inm if a.localized]))
            if any(a.localized for a in inm)
            else None,
        }
        out.setdefault(scene, {})[method] = entry
    return out


def calibrate(
    answers: list[Answer], base: LocalizationConfig, provenance: dict[str, Any]
) -> LocalizationConfig:
    """The operating point and confidence model from the served answers of the calibration scenes."""
    rows = [a for a in answers if a.method == "served"]
    inliers = np.array([a.inliers for a in rows], dtype=np.float64)
    fitness = np.array([a.fitness for a in rows], dtype=np.float64)
    ratio = np.array([a.inlier_ratio for a in rows], dtype=np.float64)
    in_map = np.array([a.in_map for a in rows])
    good = np.array([a.t_err <= WITHIN[1][0] and a.r_err <= WITHIN[1][1] for a in rows]) & in_map
    wrong = np.array(
        [np.isfinite(a.t_err) and not (a.t_err <= WRONG[0] and a.r_err <= WRONG[1]) for a in rows]
    )
    wrong &= in_map
    decision, stats = choose_operating_point(inliers, fitness, good, wrong, ~in_map)
    no_icp, no_icp_stats = choose_operating_point(
        inliers, np.zeros_like(fitness), good, wrong, ~in_map, fitness_grid=(0.0,)
    )
    posed = np.isfinite(fitness) | (inliers > 0)
    confidence = fit_confidence_model(inliers[posed], ratio[posed], fitness[posed], good[posed])
    calibration = {
        **provenance,
        "operating_point": stats,
        "no_icp_min_inliers": no_icp.min_inliers,
        "no_icp_operating_point": no_icp_stats,
        "confidence_means": "P(pose within 10 cm / 10 deg | inliers, inlier ratio, ICP fitness), logistic",
        "calibration_queries": int(in_map.sum()),
        "calibration_out_of_map_queries": int((~in_map).sum()),
    }
    return replace(
        base,
        keypoint_decision=replace(
            base.keypoint_decision, min_inliers=decision.min_inliers, min_fitness=decision.min_fitness
        ),
        confidence=confidence,
        calibration=calibration,
    )


def _place(spec: SceneSpec) -> str:
    return str(Path(spec.map_source[1]).resolve())


def _localize_all(
    scenes: dict[str, _Scene],
    recognizers: dict[str, Any],
    negatives: list[RGBDFrame],
    proto: Protocol,
    progress: Callable[[str], None],
) -> list[Answer]:
    answers: list[Answer] = []
    for name, scene in scenes.items():
        for method, rec in recognizers.items():
            for q, best in zip(scene.queries, scene.best, strict=True):
                frame = frame_input(q, with_pose=False)
                result = rec.localize(name, frame, best) if method == "oracle" else rec.localize(name, frame)
                answers.append(_answer(name, name, q, method, True, result))
            if method == "oracle":
                continue
            # Scenes that map the same sequence are the same place (e.g. fr1/xyz queried against fr1/rpy).
            others = [
                f
                for o, s in scenes.items()
                if o != name and _place(s.spec) != _place(scene.spec)
                for f in s.queries[: proto.max_out_of_map]
            ]
            for q in others + negatives:
                result = rec.localize(name, frame_input(q, with_pose=False))
                answers.append(_answer(name, name, q, method, False, result))
        progress(f"{name}: {len(scene.queries)} queries ({scene.skipped} below the overlap threshold)")
    return answers


def evaluate_relocalization(
    model_dir: Path,
    scenes: list[SceneSpec],
    out: Path,
    *,
    calibrate_on: list[str] | None = None,
    negatives: list[tuple[str, str]] | None = None,
    proto: Protocol | None = None,
    write_calibration: bool = False,
    command: str = "",
    progress: Callable[[str], None] = print,
) -> dict[str, Any]:
    """Run the protocol; write report.json (+ pose_cdf.png when matplotlib is there); return the report."""
    proto = Protocol() if proto is None else proto
    calibrate_on = list(calibrate_on or [])
    names = [s.name for s in scenes]
    if len(set(names)) != len(names):
        raise SceneSpecError("scene names must be unique")
    unknown = sorted(set(calibrate_on) - set(names))
    if unknown:
        raise SceneSpecError(f"--calibrate-on names no --scene: {', '.join(unknown)}")
    out.mkdir(parents=True, exist_ok=True)
    started = time.perf_counter()
    loaded = {s.name: _load_scene(s, proto) for s in scenes}
    neg_frames: list[RGBDFrame] = []
    for kind, path in negatives or []:
        src = open_source(kind, path)
        step = max(1, len(src) // proto.max_out_of_map)
        neg_frames += [src[i] for i in range(0, len(src), step)][: proto.max_out_of_map]
    with tempfile.TemporaryDirectory(prefix="placerec-reloc-") as tmp:
        settings = Settings(store=Path(tmp), model_dir=model_dir, refresh_interval_s=0)
        served = Recognizer.open(settings)
        try:
            for name, scene in loaded.items():
                build_map(served, name, scene.map_frames)
                progress(f"{name}: mapped {len(scene.map_frames)} frames")
            loc = served.runtime.localization
            cal_answers: list[Answer] = []
            if calibrate_on:
                cal = {n: loaded[n] for n in calibrate_on}
                cal_answers = _localize_all(cal, {"served": served}, neg_frames, proto, progress)
                provenance = {
                    "scenes": {n: dataclasses.asdict(loaded[n].spec) for n in calibrate_on},
                    "negatives": [list(n) for n in negatives or []],
                    "protocol": dataclasses.asdict(proto),
                    "date": time.strftime("%Y-%m-%d"),
                    "command": command,
                }
                loc = calibrate(cal_answers, loc, provenance)
                if write_calibration:
                    progress(f"wrote {write_localization(model_dir, loc)}")
            held_out = {n: s for n, s in loaded.items() if n not in calibrate_on}
            served_step = replace(
                served.pose_step, keypoint_decision=loc.keypoint_decision, confidence=loc.confidence
            )
            recognizers: dict[str, Any] = {
                "served": Recognizer(
                    served.runtime, served.store, served.config, served.metrics, served_step
                ),
                "no_icp": _variant(served, settings, "no_icp", loc),
                "centres": _variant(served, settings, "centres", loc),
            }
            recognizers["oracle"] = _Oracle(recognizers["served"])
            answers = _localize_all(held_out, recognizers, neg_frames, proto, progress)
        finally:
            served.close()
    report = {
        "protocol": dataclasses.asdict(proto),
        "scenes": {n: dataclasses.asdict(s.spec) for n, s in loaded.items()},
        "calibrated_on": calibrate_on,
        "localization": loc.to_dict(),
        "results": summarize(answers),
        "calibration_results": summarize(cal_answers) if cal_answers else {},
        "answers": [dataclasses.asdict(a) for a in answers + cal_answers],
        "total_s": round(time.perf_counter() - started, 1),
        "command": command,
    }
    (out / "report.json").write_text(json.dumps(report, indent=1, default=float) + "\n")
    _plot_cdf(answers, out / "pose_cdf.png")
    return report


def _plot_cdf(answers: list[Answer], path: Path) -> None:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return
    scenes = sorted({a.scene for a in answers})
    fig, axes = plt.subplots(1, len(scenes), figsize=(4.5 * len(scenes), 3.6), squeeze=False)
    for ax, scene in zip(axes[0], scenes, strict=True):
        for method in METHODS:
            rows = [a for a in answers if a.scene == scene and a.method == method and a.in_map]
            if not rows:
                continue
            # A query counts at error e when it is LOCALIZED with a translation error <= e.
            errs = np.sort([a.t_err if a.localized else np.inf for a in rows])
            xs = np.linspace(0, 0.25, 200)
            ax.plot(xs * 100, [np.mean(errs <= x) for x in xs], label=method)
        ax.set_title(scene)
        ax.set_xlabel("translation error (cm)")
        ax.set_ylabel("share of queries LOCALIZED within")
        ax.set_ylim(0, 1)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def report_table(report: dict[str, Any]) -> str:
    """The results as a Markdown table (model card, README)."""
    lines = [
        "| scene | method | queries | LOCALIZED ≤ 5 cm/5° | LOCALIZED ≤ 10 cm/10° | LOCALIZED wrong | "
        "pose ≤ 10 cm/10° (any decision) | median error | out-of-map LOCALIZED |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for scene, methods in report["results"].items():
        for method in METHODS:
            e = methods.get(method)
            if e is None:
                continue
            med = (
                f"{e['median_t_err_m'] * 100:.1f} cm / {e['median_r_err_deg']:.1f}°"
                if e["median_t_err_m"] is not None
                else "-"
            )
            oom = (
                "-"
                if e["out_of_map_localized"] is None
                else f"{e['out_of_map_localized']:.3f} of {e['out_of_map_queries']}"
            )
            lines.append(
                f"| {scene} | {method} | {e['queries']} | {e['localized_within_5cm_5deg']:.3f} | "
                f"{e['localized_within_10cm_10deg']:.3f} | {e['localized_wrong']:.3f} | "
                f"{e['pose_within_10cm_10deg']:.3f} | {med} | {oom} |"
            )
    return "\n".join(lines)
