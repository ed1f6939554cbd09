"""What a dataset build does: frozen configs for overlap, keyframes, labels, splits and the whole build.

Only the CLI turns argv into these; library code takes them as they are. Defaults follow spec 11.7 (the
paper's choices) and are documented where the authors' code differs (spec 9.6, 9.7).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from model.data.build.errors import BuildError
from model.geometry.overlap import OVERLAP_VOXEL
from model.geometry.preprocess import PreprocessConfig

SPLITS = ("train", "val", "test")


@dataclass(frozen=True)
class OverlapConfig:
    """How a frame's world voxel set is computed and how much of it another frame sees (spec 6, 11.1, 11.7).

    voxel: world voxel edge, metres (the authors' 0.05 m ``overlap_downsample_voxel_size``).
    min_range, max_range: depths kept from the depth image, metres (as the shared preprocessing: the
        authors' 6 m frustum limit).
    max_pixels: the voxels come from every s-th pixel, s chosen so that at most max_pixels samples
        remain (s = 2 for VGA). At 6 m a stride-2 VGA sample spans 2.3 cm, under half a 5 cm voxel, so
        the occupied voxels are the same as with every pixel, at a quarter of the cost.
    method: how |V_a & V_b| is counted.
        "observed" (default): a voxel of a counts as seen by b when b observes it: its centre lies in
        front of b's camera, projects into b's image onto valid depth d, and its depth along b's ray
        agrees with d within observe_tol (so it is neither hidden behind b's surface nor in the free
        space b sees through). The depth of both frames is used: a's voxels come from a's depth, the
        test from b's. Exact voxel-key matching is too brittle for depth data: sensor noise and pose
        error of a centimetre or two move surface points across 5 cm voxel faces: on TUM fr1/rpy,
        consecutive frames (0.3-3 degrees apart) have a voxel-key IoU of only 0.5-0.9 (0.7-0.9
        observed), and Algorithm 1 keeps 208 instead of 143 of its 720 frames.
        coverage(a -> b) = |a's voxels seen by b| / |V_a|; the symmetric count for IoU is the mean of
        the two directions (equal to |V_a & V_b| for noise-free data).
        "voxels": the paper's literal test, voxel keys shared by both sets.
    observe_max_pixels: the depth image kept per frame for the "observed" test, sampled like
        max_pixels (stride 4 for VGA: 3 cm apart at 4 m, finer than a voxel).
    coverage_max_voxels: the K x K coverage matrix of a scene tests at most this many voxels of each
        frame (evenly spread over its sorted keys; 0 = all). The ratio's sampling error is then at most
        0.5 / sqrt(n) = 1.1 % for 2000, while a synthetic or ScanNet frame holds ~10 000 voxels and the
        matrix costs K^2 projections; Algorithm 1 always uses every voxel.
    observe_tol: metres; 0.1 = two voxels (a voxel centre lies up to 4.3 cm from its surface points,
        and depth noise and pose error add a few centimetres at 3-4 m), as model.geometry.overlap.
    same_side: count a voxel as shared only when both frames see the same side of the surface in it.
        The two faces of a wall thinner than a voxel fall into the same voxels (and within observe_tol
        of each other), so without this two cameras on opposite sides of such a wall would overlap.
        "observed": the voxel's mean normal (oriented toward a's camera) must face b's camera too;
        "voxels": the two frames' mean normals must agree.
    min_normal_dot: the cosine that decides "the same side" (0: within 90 degrees). A surface is only
        visible from the half-space its normal points into, so 0 is the exact visibility condition;
        depth-image normals are noisy, and the faces of a wall differ by 180 degrees, so no margin.
    normal_step: the depth-image normal of a sample is the cross product of the vectors between the
        samples normal_step grid steps left/right and up/down of it.
    max_depth_jump: no normal where those two neighbours differ in depth by more than this share of the
        centre depth (a depth edge, not a surface); such samples use the direction to the camera.
    """

    voxel: float = OVERLAP_VOXEL
    min_range: float = 0.1
    max_range: float = 6.0
    max_pixels: int = 80_000
    method: Literal["observed", "voxels"] = "observed"
    observe_max_pixels: int = 20_000
    coverage_max_voxels: int = 2000
    observe_tol: float = 0.1
    same_side: bool = True
    min_normal_dot: float = 0.0
    normal_step: int = 1
    max_depth_jump: float = 0.1

    def __post_init__(self) -> None:
        if not (math.isfinite(self.voxel) and self.voxel > 0):
            raise BuildError(f"overlap voxel must be a positive number of metres, got {self.voxel}")
        if not 0 <= self.min_range < self.max_range:
            raise BuildError(f"need 0 <= min_range < max_range, got {self.min_range}, {self.max_range}")
        if self.max_pixels <= 0 or self.observe_max_pixels <= 0 or self.normal_step < 1:
            raise BuildError("max_pixels and observe_max_pixels must be positive and normal_step >= 1")
        if self.coverage_max_voxels < 0:
            raise BuildError(f"coverage_max_voxels must be >= 0 (0 = all), got {self.coverage_max_voxels}")
        if self.method not in ("observed", "voxels"):
            raise BuildError(f"overlap method must be 'observed' or 'voxels', got {self.method!r}")
        if not self.observe_tol >= 0:
            raise BuildError(f"observe_tol must be a non-negative number of metres, got {self.observe_tol}")
        if not -1.0 <= self.min_normal_dot < 1.0:
            raise BuildError(f"min_normal_dot must lie in [-1, 1), got {self.min_normal_dot}")


@dataclass(frozen=True)
class KeyframeConfig:
    """Algorithm 1: walk the trajectory, keep a frame whose overlap with the last kept frame is < threshold.

    threshold: T_c (0.5, paper and code).
    metric: "iou" |A & B| / |A | B| (the paper, spec 11.7) or "intersection_over_max"
        |A & B| / max(|A|, |B|) (the authors' code).
    min_voxels: frames with fewer world voxels are skipped (never kept, never the reference). The
        authors use 1000, but their voxel sets are frustum crops of a scene mesh and hold every surface
        inside the frustum, occluded ones included. A depth back-projection holds only the visible
        surface: a desk seen from 0.8 m fills ~0.6 m^2, i.e. ~250 voxels of 5 cm, and a whole wall at 3 m
        ~2500. 200 voxels (~0.5 m^2 of surface) keeps close-ups while dropping frames with almost no
        valid depth (sensor blinded, looking into the void), whose overlap ratios would be noise.
    """

    threshold: float = 0.5
    metric: Literal["iou", "intersection_over_max"] = "iou"
    min_voxels: int = 200

    def __post_init__(self) -> None:
        if not 0.0 < self.threshold <= 1.0:
            raise BuildError(f"keyframe threshold T_c must lie in (0, 1], got {self.threshold}")
        if self.metric not in ("iou", "intersection_over_max"):
            raise BuildError(f"keyframe metric must be 'iou' or 'intersection_over_max', got {self.metric!r}")
        if self.min_voxels < 1:
            raise BuildError(f"min_voxels must be >= 1, got {self.min_voxels}")


@dataclass(frozen=True)
class LabelConfig:
    """Positives and negatives from the asymmetric coverage c(i -> j) = |V_i & V_j| / |V_i| (spec 6, 11.7).

    positive: T_p; j is a positive of i when c(i -> j) > T_p (0.2: the authors' ScanNet value; 0.1 ARKit).
    negative: T_n; j is a negative of i when c(i -> j) <= T_n (0.01: the code; the paper says "normally
        0"). Pairs in between are ignored.
    database_graph: the test database is a dominating set of the "positive" graph (edge when either
        frame is a positive of the other; the paper) or of the "nonnegative" graph (edge unless each
        is a negative of the other; the authors' default, spec 9.7).
    """

    positive: float = 0.2
    negative: float = 0.01
    database_graph: Literal["positive", "nonnegative"] = "positive"

    def __post_init__(self) -> None:
        if not 0.0 <= self.negative <= self.positive < 1.0:
            raise BuildError(f"need 0 <= T_n <= T_p < 1, got T_n={self.negative}, T_p={self.positive}")
        if self.database_graph not in ("positive", "nonnegative"):
            raise BuildError(
                f"database_graph must be 'positive' or 'nonnegative', got {self.database_graph!r}"
            )


@dataclass(frozen=True)
class SplitConfig:
    """Train / val / test by scene (see splits.py for the rule).

    seed: seeds the shuffle of scene groups.
    val_fraction, test_fraction: shares of scene groups (a group = a scene and its similar scenes).
    assign: explicit (scene, split) pairs; the scene's similar scenes follow it.
    """

    seed: int = 0
    val_fraction: float = 0.15
    test_fraction: float = 0.15
    assign: tuple[tuple[str, str], ...] = ()

    def __post_init__(self) -> None:
        if not (0 <= self.val_fraction < 1 and 0 <= self.test_fraction < 1):
            raise BuildError("val_fraction and test_fraction must lie in [0, 1)")
        if self.val_fraction + self.test_fraction >= 1:
            raise BuildError("val_fraction + test_fraction must be < 1 (train needs scenes)")
        for scene, split in self.assign:
            if split not in SPLITS:
                raise BuildError(f"split of {scene!r} must be one of {', '.join(SPLITS)}, got {split!r}")


@dataclass(frozen=True)
class BuildConfig:
    """One `placerec dataset build`.

    out: the dataset folder (created; finished scenes in it are kept and skipped).
    source: a reader of model.data.sources.SOURCES, or "synthetic".
    inputs: one folder per scene (readers); empty for synthetic.
    synthetic_scenes: how many procedural scenes to generate (source "synthetic").
    synthetic_frames: frames rendered per synthetic scene (None: the generator's default).
    seed: seeds the synthetic generator.
    similar: groups of scene names that are recordings of the same place (declared by the user; a
        synthetic source declares its own). Similarity is symmetric and transitive.
    workers: processes building scenes in parallel; 0 = one per CPU core (at most one per scene).
    progress: show progress bars on stderr; None = only when stderr is a terminal.
    head: (scene, fraction) pairs: build only the first round(fraction x frames) frames of the scene, in
        the source's (time) order (splits.head_count), so the rest of the recording stays unseen: the
        dense validation protocol's queries are the later frames of the same sequence.
    """

    out: Path
    source: str
    inputs: tuple[Path, ...] = ()
    synthetic_scenes: int = 0
    synthetic_frames: int | None = None
    seed: int = 0
    similar: tuple[tuple[str, ...], ...] = ()
    overlap: OverlapConfig = field(default_factory=OverlapConfig)
    keyframes: KeyframeConfig = field(default_factory=KeyframeConfig)
    labels: LabelConfig = field(default_factory=LabelConfig)
    splits: SplitConfig = field(default_factory=SplitConfig)
    preprocess: PreprocessConfig = field(default_factory=PreprocessConfig)
    workers: int = 0
    progress: bool | None = None
    head: tuple[tuple[str, float], ...] = ()

    def __post_init__(self) -> None:
        for scene, fraction in self.head:
            if not 0.0 < fraction <= 1.0:
                raise BuildError(f"--head {scene}={fraction}: the fraction must lie in (0, 1]")
        if self.workers < 0:
            raise BuildError(f"workers must be >= 0 (0 = one per CPU core), got {self.workers}")
        if self.source == "synthetic":
            if self.inputs:
                raise BuildError("--source synthetic generates its scenes; give no input folders")
            if self.synthetic_scenes < 1:
                raise BuildError("--source synthetic needs --scenes N (N >= 1)")
        elif not self.inputs:
            raise BuildError(f"--source {self.source} needs at least one input folder")

    def to_json(self) -> dict[str, Any]:
        """The config as JSON-ready values (paths as strings, tuples as lists), for dataset.json."""
        return _jsonable(dataclasses.asdict(self))


def _jsonable(value: Any) -> Any:
    if isinstance(value, dict):
        return {key: _jsonable(item) for key, item in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(item) for item in value]
    if isinstance(value, Path):
        return str(value)
    return value
