"""Retrieval of the served pipeline on a dense map (or the dataset's database): `placerec eval --retrieval`.

A map server holds hundreds of near-duplicate frames, not the dataset's ~10 database frames, so this
protocol builds the map a service would: every ``map_every``-th (3) frame of the first ``map_fraction``
(60 %) of a sequence is ingested (with the exported model, no torch, in a temporary store), and every
``query_every``-th (4) frame of the rest is a query. Ground truth by overlap, as the dataset pipeline
labels its training data (model.data.build.frameoverlap.coverage, "observed"): map frame j is a positive
of query q at threshold T when more than T of q's 5 cm world voxels are observed by j (project into j's
depth and agree within 10 cm), for T in 20 / 40 / 60 %; a query counts at T when it has a positive.
Shared voxel keys would understate overlap on real depth: TUM fr3/teddy frames 3 apart share 45 % of
their keys but observe 64 % of each other's voxels.

``--protocol database`` (DatabaseProtocol) serves the dataset protocol of `placerec eval --data` instead:
the sequence's keyframes as `placerec dataset build` selects them, a dominating set of their positive
graph as the map (a few frames), the other keyframes as queries, and the database frames of procedural
scenes as distractors in every map (never positives); ground truth and orders as above.

Each query is embedded and every map frame scored: the global cosine, and the CSCC reranker score r_s of
the ``top_n`` (20) frames of highest cosine (the candidates the service reranks). Orders of those
candidates, compared on the same queries:
  global      the retrieval order (cosine)
  local       r_s alone
  fused@w     w * cosine + (1 - w) * r_s, w in 0.1 .. 0.9 (model.ranking)
  global+pose       the global order with the candidate whose keypoints gave the pose first (the
                    served pose stage on the global order: keypoint verification of its first 5)
  global+localized  the same, only for queries the service answers LOCALIZED
  local+pose, local+localized, fused@w+pose, fused@w+localized
                    the same on the r_s and fused orders (the pose stage verifying their first 5)
  X+pose_overlap, X+localized_overlap
                    score order X, then (whenever there is a keypoint pose / only for LOCALIZED answers)
                    every candidate by its estimated overlap with the query under the pose, as the
                    service orders them with pose_order "overlap" (model.ranking)
  served      the order the model folder ships (its reranker sidecar's ranking)
  best_of_n   a perfect reranker of the top_n candidates (the upper bound of any reranker)
  chance      R@1 of a random map frame (the mean share of positives)
Recall@K = share of counted queries with a positive among the first K. Descriptor quality: the cosines
of positive pairs (coverage > 60 %) against same-room negative pairs (coverage < 10 %) per scene, over
the (query, map frame) and (map frame, other map frame) pairs, their AUC
(the probability that a positive scores above a negative) and histogram (descriptor_cosines.png), and
Recall@1..20 of global vs served over the whole map (recall_at_k.png).

Ranking choice (``--choose-ranking-on NAME``): among global, local, fused@w and the pose-stage orders,
the order with the highest mean R@1 over the three thresholds on the named (validation) scenes, among
the orders never below global at any threshold there; orders tied on it are told apart by the mean
ground-truth coverage of their first answer (``first_coverage``: R@1 at three thresholds quantises
it), and global always qualifies and wins exact ties, so the served order is never worse than
retrieval on the validation scene. ``--write-ranking`` writes it into the model folder
(model.ranking.write_ranking), with the figures it rests on.
"""

from __future__ import annotations

import dataclasses
import json
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from model.data.build.database import database_frames
from model.data.build.frameoverlap import coverage, coverage_matrix
from model.data.build.keyframes import select_keyframes
from model.data.build.labels import label_pairs
from model.data.build.voxelsets import FrameVoxels, frame_voxel_set
from model.data.sources import open_source
from model.data.synthetic import SyntheticConfig, synthetic_scenes
from model.geometry.frame import RGBDFrame
from model.ranking import RankingConfig, final_scores, write_ranking
from service.recognizer import Recognizer
from service.reloc_eval import SceneSpec, SceneSpecError, build_map, frame_input
from service.results import LOCALIZED
from service.settings import Settings

THRESHOLDS = (0.2, 0.4, 0.6)
FUSED_WEIGHTS = (0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9)
POSITIVE, NEGATIVE = 0.6, 0.1  # coverage of a descriptor-quality positive / same-room negative
MAX_K = 20


@dataclass(frozen=True)
class DatabaseProtocol:
    """The dataset protocol of `placerec eval --data` (model.evaluation.protocol), served: a sequence's
    keyframes (the dataset build's Algorithm 1), a dominating set of their positive graph as the map,
    the other keyframes as queries; the database frames of `distractors` procedural scenes (run
    `distractor_seed`, not a training run) join every map, and a frame of another scene is never a
    positive. Ground truth and orders as in the dense protocol."""

    distractors: int = 4
    distractor_seed: int = 101
    distractor_frames: int = 300
    top_n: int = 20

    def __post_init__(self) -> None:
        if self.distractors < 0 or self.distractor_frames < 2 or self.top_n < 1:
            raise SceneSpecError("need distractors >= 0, distractor_frames >= 2 and top_n >= 1")


@dataclass(frozen=True)
class DenseProtocol:
    """How a sequence becomes a map and its queries (module docstring)."""

    map_fraction: float = 0.6
    map_every: int = 3
    query_every: int = 4
    top_n: int = 20

    def __post_init__(self) -> None:
        if not 0.0 < self.map_fraction < 1.0 or self.map_every < 1 or self.query_every < 1 or self.top_n < 1:
            raise SceneSpecError("need 0 < map_fraction < 1, map_every >= 1, query_every >= 1 and top_n >= 1")

    def split(self, frames: int) -> tuple[list[int], list[int]]:
        """(map frame indices, query frame indices) of a sequence of `frames` frames."""
        cut = int(round(frames * self.map_fraction))
        return list(range(0, cut, self.map_every)), list(range(cut, frames, self.query_every))


@dataclass
class SceneScores:
    """One scene's queries against its map: coverage and cosines [Q x M], r_s of the candidates."""

    name: str
    map_ids: list[str]
    query_ids: list[str]
    coverage: np.ndarray  # [Q, M]
    cosine: np.ndarray  # [Q, M]
    candidates: np.ndarray  # [Q, n] map indices of the top_n by cosine, best first
    local: np.ndarray  # [Q, n] r_s of those candidates
    embed_ms: list[float]
    rerank_ms: list[float]
    # Descriptor quality also over the map's own frame pairs (i != j): a sequence without a loop has few
    # query positives, while neighbouring map frames overlap well.
    pair_coverage: (
        np.ndarray
    )  # [P] coverage of every (query or map frame, other map frame) pair; NaN across scenes
    pair_cosine: np.ndarray  # [P]
    # The pose stage on each score order (order_key): per query the map index of the candidate whose
    # keypoints gave the pose (-1: no keypoint pose) and whether that answer was LOCALIZED.
    verified: dict[str, np.ndarray]  # order key -> [Q] int
    verified_localized: dict[str, np.ndarray]  # order key -> [Q] bool
    # The served order with pose_order "overlap" after the pose stage on each score order: [Q, n] map
    # indices; a row of -1 where there was no keypoint pose.
    overlap_order: dict[str, np.ndarray] = dataclasses.field(default_factory=dict)


def score_orders() -> dict[str, RankingConfig]:
    """The score orders (no verified-first), by order key; global first."""
    out = {"global": RankingConfig(mode="global"), "local": RankingConfig(mode="local")}
    out.update({f"fused@{w:.1f}": RankingConfig(mode="fused", global_weight=w) for w in FUSED_WEIGHTS})
    return out


def order_key(cfg: RankingConfig) -> str:
    """The name of cfg's score order: "global", "local" or "fused@w"."""
    return f"fused@{cfg.global_weight:.1f}" if cfg.mode == "fused" else cfg.mode


def ranking_candidates() -> dict[str, RankingConfig]:
    """Every order the choice considers, global first (it wins ties)."""
    orders = score_orders()
    out = dict(orders)
    for key, cfg in orders.items():
        for first in ("pose", "localized"):
            out[f"{key}+{first}"] = dataclasses.replace(cfg, verified_first=first)
        for first in ("pose", "localized"):
            out[f"{key}+{first}_overlap"] = dataclasses.replace(
                cfg, verified_first=first, pose_order="overlap"
            )
    return out


def measured_candidates(scenes: list[SceneScores]) -> dict[str, RankingConfig]:
    """The orders of ranking_candidates that every scene measured (a verified-first order needs the
    pose stage on its score order)."""
    return {
        name: cfg
        for name, cfg in ranking_candidates().items()
        if cfg.verified_first == "never"
        or all(
            order_key(cfg) in (s.overlap_order if cfg.pose_order == "overlap" else s.verified) for s in scenes
        )
    }


def ordered(scores: SceneScores, cfg: RankingConfig) -> np.ndarray:
    """[Q, n] map indices of the candidates in `cfg`'s order."""
    g = np.take_along_axis(scores.cosine, scores.candidates, axis=1)
    final = final_scores(g, scores.local, cfg)
    order = np.take_along_axis(scores.candidates, np.argsort(-final, axis=1, kind="stable"), axis=1)
    if cfg.verified_first == "never":
        return order
    key = order_key(cfg)
    if key not in scores.verified:
        # The protocol runs the pose stage on these orders only (each verifies its own first candidates).
        raise ValueError(f"the protocol measures verified_first on the {sorted(scores.verified)} orders only")
    verified = scores.verified[key]
    promote = verified >= 0
    if cfg.verified_first == "localized":
        promote &= scores.verified_localized[key]
    if cfg.pose_order == "overlap":
        if key not in scores.overlap_order:
            raise ValueError(
                f"the protocol measures the overlap order on {sorted(scores.overlap_order)} only"
            )
        rows = scores.overlap_order[key]
        for q in np.flatnonzero(promote & (rows[:, 0] >= 0)):
            order[q] = rows[q]
        return order
    for q in np.flatnonzero(promote):
        v = verified[q]
        order[q] = np.concatenate([[v], order[q][order[q] != v]])
    return order


def recall(scores: SceneScores, order: np.ndarray, threshold: float, k: int) -> tuple[float, int]:
    """(Recall@k, counted queries) of `order` [Q, >= k] at `threshold`."""
    positive = scores.coverage > threshold
    counted = positive.any(axis=1)
    if not counted.any():
        return float("nan"), 0
    hit = np.take_along_axis(positive, order[:, :k], axis=1).any(axis=1)
    return float(hit[counted].mean()), int(counted.sum())


def scene_figures(scores: SceneScores, served: RankingConfig) -> dict[str, Any]:
    """R@1 / R@3 per order and threshold, chance, best_of_n, descriptor AUC and timings of one scene."""
    orders = {name: ordered(scores, cfg) for name, cfg in measured_candidates([scores]).items()}
    orders["served"] = ordered(scores, served)
    out: dict[str, Any] = {"map_frames": len(scores.map_ids), "queries": len(scores.query_ids)}
    for t in THRESHOLDS:
        key = f"{int(t * 100)}"
        positive = scores.coverage > t
        counted = positive.any(axis=1)
        block: dict[str, Any] = {"counted_queries": int(counted.sum())}
        for name, order in orders.items():
            block[name] = {"r1": recall(scores, order, t, 1)[0], "r3": recall(scores, order, t, 3)[0]}
        block["best_of_n"] = recall(scores, scores.candidates, t, scores.candidates.shape[1])[0]
        block["chance"] = float(positive[counted].mean()) if counted.any() else float("nan")
        out[key] = block
    pos = scores.pair_cosine[scores.pair_coverage > POSITIVE]
    neg = scores.pair_cosine[scores.pair_coverage < NEGATIVE]
    out["descriptor"] = {
        "positives": int(pos.size),
        "negatives": int(neg.size),
        "auc": _auc(pos, neg),
        "cosine_range": [float(scores.cosine.min()), float(scores.cosine.max())],
    }
    out["median_ms"] = {
        "embed": float(np.median(scores.embed_ms)),
        "rerank": float(np.median(scores.rerank_ms)),
    }
    return out


def _auc(pos: np.ndarray, neg: np.ndarray) -> float | None:
    if not pos.size or not neg.size:
        return None
    # Mann-Whitney: the share of (positive, negative) pairs the cosine orders correctly, ties half.
    both = np.concatenate([pos, neg])
    ranks = np.empty(both.size)
    order = np.argsort(both, kind="stable")
    ranks[order] = np.arange(1, both.size + 1)
    for value in np.unique(both):
        tied = both == value
        if tied.sum() > 1:
            ranks[tied] = ranks[tied].mean()
    return float((ranks[: pos.size].sum() - pos.size * (pos.size + 1) / 2) / (pos.size * neg.size))


def choose_ranking(scenes: list[SceneScores]) -> tuple[str, RankingConfig, dict[str, Any]]:
    """The order of the module docstring's choice on `scenes` (queries pooled), with its figures."""
    figures: dict[str, dict[str, float]] = {}
    keys = [f"{int(t * 100)}" for t in THRESHOLDS]
    candidates = measured_candidates(scenes)
    for name, cfg in candidates.items():
        per_t: dict[str, float] = {}
        orders = [ordered(s, cfg) for s in scenes]
        for key, t in zip(keys, THRESHOLDS, strict=True):
            hits, counted = 0.0, 0
            for s, order in zip(scenes, orders, strict=True):
                r, n = recall(s, order, t, 1)
                if n:
                    hits, counted = hits + r * n, counted + n
            per_t[key] = hits / counted if counted else float("nan")
        first = [
            np.take_along_axis(s.coverage, o[:, :1], axis=1).ravel()
            for s, o in zip(scenes, orders, strict=True)
        ]
        per_t["first_coverage"] = float(np.concatenate(first).mean())
        figures[name] = per_t

    def merit(per_t: dict[str, float]) -> tuple[float, float]:
        return float(np.nanmean([per_t[k] for k in keys])), per_t["first_coverage"]

    base = figures["global"]
    best = "global"
    for name, per_t in figures.items():
        never_worse = all(per_t[k] >= base[k] - 1e-12 for k in keys if np.isfinite(base[k]))
        (mean, cov), (best_mean, best_cov) = merit(per_t), merit(figures[best])
        if never_worse and (
            mean > best_mean + 1e-12 or (abs(mean - best_mean) <= 1e-12 and cov > best_cov + 1e-12)
        ):
            best = name
    return best, candidates[best], figures


def _dense_frames(spec: SceneSpec, proto: DenseProtocol) -> _SceneFrames:
    src = open_source(*spec.map_source)
    map_idx, query_idx = proto.split(len(src))
    if len(map_idx) < 2 or not query_idx:
        raise SceneSpecError(
            f"{spec.name}: {len(src)} frames give {len(map_idx)} map frames and {len(query_idx)} queries"
        )
    map_frames = [src[i] for i in map_idx]
    return _SceneFrames(
        map_frames, [frame_voxel_set(f) for f in map_frames], [spec.name] * len(map_frames), query_idx, src
    )


def _database_frames(spec: SceneSpec, distractors: _Distractors) -> _SceneFrames:
    src = open_source(*spec.map_source)
    frames = [src[i] for i in range(len(src))]
    vox = [frame_voxel_set(f) for f in frames]
    database, queries = database_split(vox)
    if not database or not queries:
        raise SceneSpecError(f"{spec.name}: {len(database)} database keyframes and {len(queries)} queries")
    return _SceneFrames(
        [frames[i] for i in database] + distractors.frames,
        [vox[i] for i in database] + distractors.voxels,
        [spec.name] * len(database) + distractors.scenes,
        queries,
        src,
        {i: vox[i] for i in queries},
    )


def database_split(voxels: list[FrameVoxels]) -> tuple[list[int], list[int]]:
    """(database, queries): indices into a sequence's frames (given by their voxel sets, in order) of
    the dataset build's keyframes (Algorithm 1) that form a dominating set of their positive graph, and
    of the other keyframes (model.data.build: the same configs as `placerec dataset build`)."""
    keyframes = select_keyframes(voxels)
    positives, negatives = label_pairs(coverage_matrix([voxels[i] for i in keyframes]))
    chosen = set(database_frames(positives, negatives))
    database = [keyframes[k] for k in sorted(chosen)]
    return database, [f for k, f in enumerate(keyframes) if k not in chosen]


@dataclass
class _Distractors:
    """Frames of other scenes that join every map of the database protocol, with their scene names."""

    frames: list[RGBDFrame] = dataclasses.field(default_factory=list)
    voxels: list[FrameVoxels] = dataclasses.field(default_factory=list)
    scenes: list[str] = dataclasses.field(default_factory=list)


def procedural_distractors(proto: DatabaseProtocol) -> _Distractors:
    """The database frames of `proto.distractors` procedural scenes (run `proto.distractor_seed`), their
    ids prefixed with the scene's name (frame ids repeat across scenes)."""
    out = _Distractors()
    for src in synthetic_scenes(
        proto.distractors, seed=proto.distractor_seed, cfg=SyntheticConfig(frames=proto.distractor_frames)
    ):
        scene = [src[i] for i in range(len(src))]
        vox = [frame_voxel_set(f) for f in scene]
        for i in database_split(vox)[0]:
            out.frames.append(dataclasses.replace(scene[i], frame_id=f"{src.name}/{scene[i].frame_id}"))
            out.voxels.append(vox[i])
            out.scenes.append(src.name)
    return out


@dataclass
class _SceneFrames:
    """A scene's map (its own frames, then any distractors; scenes[j]: the scene map frame j shows) and
    the source indices of its queries."""

    map_frames: list[RGBDFrame]
    map_voxels: list[FrameVoxels]
    scenes: list[str]
    query_idx: list[int]
    source: Any
    query_voxels: dict[int, FrameVoxels] = dataclasses.field(default_factory=dict)


def _score_scene(
    rec: Recognizer,
    posers: dict[str, Recognizer],
    name: str,
    frames: _SceneFrames,
    top_n: int,
    progress: Callable[[str], None],
) -> SceneScores:
    """Ingest the map, localize every query, and score (a distractor is never a positive). `rec` ranks
    by r_s; posers[key] is the recognizer of the score order `key` whose pose stage is measured (the
    same store)."""
    map_frames, map_vox, src = frames.map_frames, frames.map_voxels, frames.source
    own = [tag == name for tag in frames.scenes]
    build_map(rec, name, map_frames)
    map_ids = [frame_input(f, with_pose=False).frame_id for f in map_frames]
    col = {fid: j for j, fid in enumerate(map_ids)}
    m = len(map_ids)
    n = min(top_n, m)
    covs, cosines, cands, locals_, query_ids, embed_ms, rerank_ms = [], [], [], [], [], [], []
    verified: dict[str, list[int]] = {key: [] for key in posers}
    verified_localized: dict[str, list[bool]] = {key: [] for key in posers}
    overlap_order: dict[str, list[list[int]]] = {key: [] for key in posers}
    for i in frames.query_idx:
        q = src[i]
        vox = frames.query_voxels[i] if i in frames.query_voxels else frame_voxel_set(q)
        covs.append([coverage(vox, v) if mine else 0.0 for v, mine in zip(map_vox, own, strict=True)])
        query = frame_input(q, with_pose=False)  # encoded once for every localize of this query
        # One reranked query over the whole map gives every cosine and every r_s; the orders use the
        # r_s of the top_n by cosine only, as the service reranks.
        res = rec.localize(name, query, top_n=m, top_k=m, return_pose=False)
        cos = np.full(m, -np.inf)
        loc = np.zeros(m)
        for match in res.matches:
            cos[col[match.frame_id]] = match.global_score
            loc[col[match.frame_id]] = match.score
        top = np.argsort(-cos, kind="stable")[:n]
        cosines.append(cos)
        cands.append(top)
        locals_.append(loc[top])
        query_ids.append(q.frame_id)
        embed_ms.append(res.timing_ms.get("embed", 0.0))
        rerank_ms.append(res.timing_ms.get("rerank", 0.0) * n / m)
        # The served pose stage on each score order, as a map server answers with that ranking (the
        # global one skips the reranker); its posers order by overlap after a keypoint pose.
        for key, poser in posers.items():
            posed = poser.localize(name, query, top_n=n, top_k=n)
            keypoint_pose = posed.evidence is not None and posed.evidence.method == "keypoints"
            has_pose = keypoint_pose and posed.pose_candidate is not None
            verified[key].append(col[posed.pose_candidate] if has_pose else -1)
            verified_localized[key].append(posed.status == LOCALIZED)
            overlap_order[key].append([col[m.frame_id] for m in posed.matches] if has_pose else [-1] * n)
    pair_cov, pair_cos = [], []
    for j, f in enumerate(map_frames):
        res = rec.localize(
            name, frame_input(f, with_pose=False), top_n=m, top_k=m, rerank=False, return_pose=False
        )
        for match in res.matches:
            k = col[match.frame_id]
            if k != j:
                # Frames of two scenes share no place and are no same-room pair (NaN: in neither group).
                same = frames.scenes[j] == frames.scenes[k]
                pair_cov.append(coverage(map_vox[j], map_vox[k]) if same else np.nan)
                pair_cos.append(match.global_score)
    covs_a, cos_a = np.asarray(covs), np.asarray(cosines)
    pair_cov += list(np.where(own, covs_a, np.nan).ravel())
    pair_cos += list(cos_a.ravel())
    progress(f"{name}: {m} map frames ({sum(own)} of the scene), {len(query_ids)} queries")
    return SceneScores(
        name,
        map_ids,
        query_ids,
        covs_a,
        cos_a,
        np.asarray(cands),
        np.asarray(locals_),
        embed_ms,
        rerank_ms,
        np.asarray(pair_cov),
        np.asarray(pair_cos),
        {mode: np.asarray(v, dtype=np.int64) for mode, v in verified.items()},
        {mode: np.asarray(v, dtype=bool) for mode, v in verified_localized.items()},
        {key: np.asarray(v, dtype=np.int64).reshape(len(query_ids), n) for key, v in overlap_order.items()},
    )


def evaluate_retrieval(
    model_dir: Path,
    scenes: list[SceneSpec],
    out: Path,
    *,
    choose_on: list[str] | None = None,
    write: bool = False,
    proto: DenseProtocol | DatabaseProtocol | None = None,
    command: str = "",
    progress: Callable[[str], None] = print,
) -> dict[str, Any]:
    """Run the protocol; write report.json and the PNGs; return the report."""
    proto = DenseProtocol() if proto is None else proto
    choose_on = list(choose_on or [])
    names = [s.name for s in scenes]
    if len(set(names)) != len(names):
        raise SceneSpecError("scene names must be unique")
    unknown = sorted(set(choose_on) - set(names))
    if unknown:
        raise SceneSpecError(f"--choose-ranking-on names no --scene: {', '.join(unknown)}")
    if write and not choose_on:
        raise SceneSpecError("--write-ranking needs --choose-ranking-on (the validation scenes)")
    for spec in scenes:
        if spec.query_source is not None:
            raise SceneSpecError(
                f"{spec.name}: the retrieval protocols split one sequence (no '+QUERY' part)"
            )
    out.mkdir(parents=True, exist_ok=True)
    started = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="placerec-retrieval-") as tmp:
        settings = Settings(store=Path(tmp), model_dir=model_dir, refresh_interval_s=0, max_top_n=10_000)
        served = Recognizer.open(settings)
        try:
            shipped = served.runtime.ranking
            posers = {
                key: Recognizer(
                    served.runtime.with_ranking(
                        dataclasses.replace(cfg, verified_first="pose", pose_order="overlap")
                    ),
                    served.store,
                    served.config,
                    served.metrics,
                    served.pose_step,
                )
                for key, cfg in score_orders().items()
            }
            if isinstance(proto, DatabaseProtocol):
                distractors = procedural_distractors(proto)
                progress(
                    f"{len(distractors.frames)} distractor frames of {proto.distractors} procedural scenes"
                )
                frames = {s.name: _database_frames(s, distractors) for s in scenes}
            else:
                frames = {s.name: _dense_frames(s, proto) for s in scenes}
            scores = {
                n: _score_scene(posers["local"], posers, n, f, proto.top_n, progress)
                for n, f in frames.items()
            }
        finally:
            served.close()
    chosen = None
    if choose_on:
        name, cfg, figures = choose_ranking([scores[n] for n in choose_on])
        chosen = {"order": name, "ranking": dataclasses.asdict(cfg), "r1_on_choice_scenes": figures}
        if write:
            provenance = {
                "chosen": name,
                "scenes": {
                    n: dataclasses.asdict(s) for n, s in zip(names, scenes, strict=True) if n in choose_on
                },
                "protocol": {"name": type(proto).__name__, **dataclasses.asdict(proto)},
                "r1": figures,
                "rule": "highest mean R@1 over overlap > 20/40/60 % among orders never below global; "
                "ties by the mean coverage of the first answer",
                "date": time.strftime("%Y-%m-%d"),
                "command": command,
            }
            progress(f"wrote {write_ranking(model_dir, cfg, provenance)}")
            shipped = cfg
    report = {
        "protocol": {"name": type(proto).__name__, **dataclasses.asdict(proto)},
        "scenes": {s.name: dataclasses.asdict(s) for s in scenes},
        "served_ranking": dataclasses.asdict(shipped),
        "choice": chosen,
        "results": {n: scene_figures(s, shipped) for n, s in scores.items()},
        "total_s": round(time.perf_counter() - started, 1),
        "command": command,
    }
    (out / "report.json").write_text(json.dumps(report, indent=1, default=float) + "\n")
    _plot(scores, shipped, out)
    return report


def _plot(scores: dict[str, SceneScores], served: RankingConfig, out: Path) -> None:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return
    names = list(scores)
    fig, axes = plt.subplots(1, len(names), figsize=(4.2 * len(names), 3.4), squeeze=False)
    for ax, name in zip(axes[0], names, strict=True):
        s = scores[name]
        pos, neg = s.pair_cosine[s.pair_coverage > POSITIVE], s.pair_cosine[s.pair_coverage < NEGATIVE]
        lo = float(min(pos.min(initial=1.0), neg.min(initial=1.0)))
        bins = np.linspace(lo, 1.0, 40)
        ax.hist(neg, bins=bins, alpha=0.6, density=True, label=f"negatives (< {NEGATIVE:.0%}), {neg.size}")
        ax.hist(pos, bins=bins, alpha=0.6, density=True, label=f"positives (> {POSITIVE:.0%}), {pos.size}")
        ax.set_title(name)
        ax.set_xlabel("global cosine")
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "descriptor_cosines.png", dpi=110)
    plt.close(fig)
    fig, axes = plt.subplots(1, len(names), figsize=(4.2 * len(names), 3.4), squeeze=False)
    ks = np.arange(1, MAX_K + 1)
    for ax, name in zip(axes[0], names, strict=True):
        s = scores[name]
        full = np.argsort(-s.cosine, axis=1, kind="stable")
        # The served order reranks the top_n; the rest of the map follows in retrieval order.
        served_full = np.concatenate([ordered(s, served), full[:, s.candidates.shape[1] :]], axis=1)
        for t in (0.2, 0.6):
            for label, order in (("global", full), ("served", served_full)):
                ys = [recall(s, order, t, int(k))[0] for k in ks if k <= order.shape[1]]
                ax.plot(ks[: len(ys)], ys, label=f"{label}, overlap > {t:.0%}")
        ax.set_title(name)
        ax.set_xlabel("K")
        ax.set_ylabel("Recall@K")
        ax.set_ylim(0, 1.02)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "recall_at_k.png", dpi=110)
    plt.close(fig)


def report_table(report: dict[str, Any]) -> str:
    """R@1 / R@3 per scene and threshold as a Markdown table (model card, README)."""
    lines = [
        "| scene | overlap > | queries | chance R@1 | global R@1 / R@3 | CSCC (local) R@1 / R@3 | "
        "global, verified first (pose / localized) R@1 | CSCC, verified first (pose / localized) R@1 | "
        "global, by overlap under the pose (pose / localized) R@1 | served R@1 / R@3 | best of top-n |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for scene, fig in report["results"].items():
        for t in THRESHOLDS:
            b = fig[f"{int(t * 100)}"]
            lines.append(
                f"| {scene} | {t:.0%} | {b['counted_queries']} | {b['chance']:.3f} | "
                f"{b['global']['r1']:.3f} / {b['global']['r3']:.3f} | "
                f"{b['local']['r1']:.3f} / {b['local']['r3']:.3f} | "
                f"{b['global+pose']['r1']:.3f} / {b['global+localized']['r1']:.3f} | "
                f"{b['local+pose']['r1']:.3f} / {b['local+localized']['r1']:.3f} | "
                f"{b['global+pose_overlap']['r1']:.3f} / {b['global+localized_overlap']['r1']:.3f} | "
                f"{b['served']['r1']:.3f} / {b['served']['r3']:.3f} | {b['best_of_n']:.3f} |"
            )
    return "\n".join(lines)
