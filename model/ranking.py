"""RankingConfig: which score orders the reranked candidates (spec 11.6), shared by eval and serving.

    cfg = RankingConfig(mode="fused")                        # written into the reranker's sidecar
    scores = final_scores(global_cos, local, cfg)            # [N] or [Q x N], higher is better

"local" (default) ranks by the reranker's score r_s alone, as the authors' evaluation does. "fused" ranks
by the authors' RerankModel formula, w * global + (1 - w) * r_s, with w = global_weight: their code
computes that score (ratio initialised to 0.5 and clamped to [0.1, 0.9]) but never trains or evaluates
it. The global score is the cosine of the L2-normalised descriptors, in [-1, 1]; r_s is in (0, 1).
"global" keeps the retrieval order (the score is the cosine): the fallback a model folder ships when its
reranker measures worse than retrieval on the validation scene (service/retrieval_eval.py chooses it);
the service then skips the reranker.

``verified_first`` reorders after the pose stage, which verifies the first candidates of that order with
RGB-D keypoints: "pose" lists first the candidate whose keypoints gave the pose (the most RANSAC
inliers), "localized" does so only when the answer is LOCALIZED, "never" keeps the score order. Geometry
measures overlap where the learned scores, among a dense map's near-duplicates, barely do
(service/retrieval_eval.py measures and chooses it like the modes). ``pose_order`` says what that
reorder is: "verified" moves the verified candidate to the front; "overlap" orders all retrieved
candidates by how much of the query's view each holds under the estimated pose (the share of the
query's points with a stored point of the candidate within ~5 cm, model.geometry.overlap.shared_view;
ties keep the score order) — the ground truth of place recognition is that overlap.

numpy only: the service imports this module without torch.
"""

from __future__ import annotations

import dataclasses
import json
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np

RankingMode = Literal["local", "fused", "global"]
MODES: tuple[str, ...] = ("local", "fused", "global")
VerifiedFirst = Literal["never", "pose", "localized"]
VERIFIED_FIRST: tuple[str, ...] = ("never", "pose", "localized")
PoseOrder = Literal["verified", "overlap"]
POSE_ORDERS: tuple[str, ...] = ("verified", "overlap")


@dataclass(frozen=True)
class RankingConfig:
    """mode: "local" (r_s), "fused" (global_weight * cosine + (1 - global_weight) * r_s) or "global" (cosine).
    global_weight: w of the fused score; the authors' clamp range [0.1, 0.9] is enforced, since a
        weight outside it makes one of the two scores irrelevant (use another mode for that).
    verified_first: when the pose stage reorders the candidates: "never", "pose" or "localized".
    pose_order: how it does: "verified" (that candidate first) or "overlap" (module docstring)."""

    mode: RankingMode = "local"
    global_weight: float = 0.5
    verified_first: VerifiedFirst = "never"
    pose_order: PoseOrder = "verified"

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ValueError(f"ranking mode must be one of {MODES}, got {self.mode!r}")
        if not 0.1 <= self.global_weight <= 0.9:
            raise ValueError(f"global_weight must be in [0.1, 0.9], got {self.global_weight}")
        if self.verified_first not in VERIFIED_FIRST:
            raise ValueError(f"verified_first must be one of {VERIFIED_FIRST}, got {self.verified_first!r}")
        if self.pose_order not in POSE_ORDERS:
            raise ValueError(f"pose_order must be one of {POSE_ORDERS}, got {self.pose_order!r}")
        if self.pose_order == "overlap" and self.verified_first == "never":
            raise ValueError(
                "pose_order 'overlap' needs verified_first 'pose' or 'localized' (when to reorder)"
            )


def final_scores(global_cos: np.ndarray, local: np.ndarray, cfg: RankingConfig) -> np.ndarray:
    """The ranking scores (float64, the shape of both inputs) of candidates with global cosines
    global_cos and reranker scores local."""
    global_cos = np.asarray(global_cos, dtype=np.float64)
    local = np.asarray(local, dtype=np.float64)
    if global_cos.shape != local.shape:
        raise ValueError(f"global scores {global_cos.shape} and local scores {local.shape} differ in shape")
    if cfg.mode == "local":
        return local.copy()
    if cfg.mode == "global":
        return global_cos.copy()
    return cfg.global_weight * global_cos + (1.0 - cfg.global_weight) * local


RERANKER_SIDECAR = "reranker.onnx.json"


def write_ranking(model_dir: Path | str, cfg: RankingConfig, provenance: dict[str, Any]) -> Path:
    """Set the model folder's ranking (its reranker sidecar's "ranking"), with the measurement it rests
    on as "ranking_provenance"; written through a temp file and a rename (never a half-written sidecar)."""
    path = Path(model_dir) / RERANKER_SIDECAR
    data = json.loads(path.read_text(encoding="utf-8"))
    data["ranking"] = dataclasses.asdict(cfg)
    data["ranking_provenance"] = provenance
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            json.dump(data, fh, indent=2)
            fh.write("\n")
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path
