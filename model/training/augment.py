"""Training augmentation of a frame's network points: rigid and colour changes, and changes of the point set.

Two kinds, by what they do to the cached FPS pyramid (model/training/pyramid_cache.py):

* **Rigid and colour** (``augment_points``, the original light augmentation; on by default): a small
  rotation about the camera (yaw about +y up to ``max_yaw_deg``, roll about the optical axis up to
  ``max_roll_deg``; normals rotate with the points) and colour jitter (a global brightness factor and
  a per-channel gain, clipped to [0, 1]). Rotations preserve distances, so the cached pyramid and kNN
  tables stay valid (up to float ties).
* **Point-set changes** (``augment_frame``; every one off by default, so existing training configs keep
  their meaning), each aimed at a difference between frames of one place that the real recordings
  show (experiments/data_realism):
  - viewpoint: the camera moves by up to ``view_shift_m`` and turns by up to ``view_turn_deg``, and
    only what the moved camera's frustum (the angular span of the original frame) still holds is kept;
  - crop: with probability ``crop``, a rectangle of the valid region (in image angles x/z, y/z) of at
    least ``crop_min_area`` of its bounding box;
  - region dropout: a Poisson(``holes``) number of holes, each the points within a random angular
    radius of a random point (real depth goes missing in regions: dark, specular, shadowed surfaces);
  - point dropout: a random share ``point_dropout`` of the points;
  - depth noise: points move along their rays by N(0, (depth_noise x sigma(z))^2), sigma the axial
    noise fitted to TUM (model/data/synthetic/noise.py: 0.9 mm + 1.25 mm (z - 0.4 m)^2);
  - colour: saturation and contrast jitter (``saturation``, ``contrast``), besides the gains above.
  Removing points can turn a positive into a non-positive: a frame that keeps a share f of its points
  still overlaps a positive of coverage c by at least (c - (1 - f)) / f, so every draw keeps at least
  ``min_keep`` of the points (else it is redrawn, and after a few failures the point-set changes are
  skipped): with the default 0.7 and the positive threshold 0.2, positives of coverage >= 0.44 stay
  positive (``safe_coverage``). Rigid moves change no label (the same world points).
  Whenever the point set changes, the network input is re-derived with the serving code,
  ``model.geometry.preprocess.preprocess_points``: voxel size, normals, exactly N points, FPS pyramid and
  kNN tables. The stored points are already voxel means of N points, so a crop is re-derived from fewer
  distinct points (with repeats) than a real frame of that view would give; 35-60 ms of CPU per frame
  (experiments/data_realism/README.md has the measured cost).

The trainer's batches come from ``augmented_batch`` (``augment_frame`` per frame, then ``collate_augmented``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from model.geometry.errors import GeometryError
from model.geometry.network_feed import collate_arrays
from model.geometry.preprocess import PreprocessConfig, preprocess_points

if TYPE_CHECKING:
    from model.training.frame_table import FrameTable

# Axial noise sigma(z) = a + b (z - 0.4)^2 fitted to real Kinect frames (model/data/synthetic/noise.py).
_SIGMA_BASE, _SIGMA_QUADRATIC = 0.0009, 0.00125


@dataclass(frozen=True)
class AugmentConfig:
    """enabled: off for evaluation and tests that compare exact numbers (turns every change off).

    The first five fields are the rigid + colour augmentation (pyramid-preserving); the rest change
    the point set and default to off (see the module docstring; angles in degrees, lengths in metres).
    """

    enabled: bool = True
    max_yaw_deg: float = 10.0
    max_roll_deg: float = 10.0
    brightness: float = 0.2
    channel_gain: float = 0.1
    view_shift_m: float = 0.0
    view_turn_deg: float = 0.0
    crop: float = 0.0
    crop_min_area: float = 0.6
    holes: float = 0.0
    hole_radius: tuple[float, float] = (0.03, 0.12)  # radians of view angle
    point_dropout: float = 0.0
    depth_noise: float = 0.0
    saturation: float = 0.0
    contrast: float = 0.0
    min_keep: float = 0.7
    attempts: int = 4
    # Share of frames that get the point-set changes (the rest take the light path and keep their
    # cached pyramid): re-deriving costs ~50 ms of CPU per frame, 1 + 2P frames per sample.
    point_set_share: float = 1.0

    def __post_init__(self) -> None:
        if not 0.0 <= self.crop <= 1.0 or not 0.0 < self.crop_min_area <= 1.0:
            raise ValueError("crop must lie in [0, 1] and crop_min_area in (0, 1]")
        if not 0.0 <= self.point_dropout < 1.0 or not 0.0 < self.min_keep <= 1.0:
            raise ValueError("point_dropout must lie in [0, 1) and min_keep in (0, 1]")
        if not 0.0 <= self.point_set_share <= 1.0:
            raise ValueError("point_set_share must lie in [0, 1]")
        if min(self.view_shift_m, self.view_turn_deg, self.holes, self.depth_noise) < 0:
            raise ValueError("view_shift_m, view_turn_deg, holes and depth_noise must be >= 0")

    @property
    def changes_point_set(self) -> bool:
        """True when some enabled augmentation changes the point set (the cached pyramid is not valid)."""
        changes = (
            self.view_shift_m > 0
            or self.view_turn_deg > 0
            or self.crop > 0
            or self.holes > 0
            or self.point_dropout > 0
            or self.depth_noise > 0
        )
        return self.enabled and self.point_set_share > 0 and changes


# The rigid + colour fields (pyramid-preserving); every other field of AugmentConfig changes the point set
# or bounds how (what `placerec train --real-augment` sets and a resumed run keeps).
LIGHT_FIELDS = ("enabled", "max_yaw_deg", "max_roll_deg", "brightness", "channel_gain")

# The values experiments/data_realism/README.md suggests for real frames (`placerec train --real-augment`).
REAL_FRAMES = AugmentConfig(
    view_shift_m=0.15,
    view_turn_deg=8.0,
    crop=0.5,
    holes=2.0,
    point_dropout=0.1,
    depth_noise=0.5,
    saturation=0.2,
    contrast=0.2,
    point_set_share=0.3,
)


def safe_coverage(min_keep: float, positive_threshold: float = 0.2) -> float:
    """The least coverage c of a positive that stays above positive_threshold when a frame keeps only a
    share min_keep of its points: (c - (1 - f)) / f > T  <=>  c > 1 - f (1 - T)."""
    return 1.0 - min_keep * (1.0 - positive_threshold)


def _rotation(yaw: float, roll: float) -> np.ndarray:
    cy, sy, cr, sr = np.cos(yaw), np.sin(yaw), np.cos(roll), np.sin(roll)
    about_y = np.array([[cy, 0.0, sy], [0.0, 1.0, 0.0], [-sy, 0.0, cy]])
    about_z = np.array([[cr, -sr, 0.0], [sr, cr, 0.0], [0.0, 0.0, 1.0]])
    return about_z @ about_y


def _axis_angle(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rodrigues: the rotation [3 x 3] by angle (radians) about a unit axis [3]."""
    k = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
    return np.eye(3) + math.sin(angle) * k + (1.0 - math.cos(angle)) * (k @ k)


def augment_points(points: np.ndarray, cfg: AugmentConfig, rng: np.random.Generator) -> np.ndarray:
    """points [N x 9] float32 (xyz, normal, rgb) -> an augmented copy [N x 9] float32 (rigid + colour)."""
    if not cfg.enabled:
        return points
    yaw = np.deg2rad(rng.uniform(-cfg.max_yaw_deg, cfg.max_yaw_deg))
    roll = np.deg2rad(rng.uniform(-cfg.max_roll_deg, cfg.max_roll_deg))
    rot = _rotation(yaw, roll).astype(np.float32)
    out = np.empty_like(points, dtype=np.float32)
    out[:, 0:3] = points[:, 0:3] @ rot.T
    out[:, 3:6] = points[:, 3:6] @ rot.T
    gain = (1.0 + rng.uniform(-cfg.brightness, cfg.brightness)) * (
        1.0 + rng.uniform(-cfg.channel_gain, cfg.channel_gain, size=3)
    )
    out[:, 6:9] = np.clip(points[:, 6:9] * gain.astype(np.float32), 0.0, 1.0)
    return out


@dataclass(frozen=True, eq=False)
class AugmentedFrame:
    """One augmented frame.

    points: [N x 9] float32 network points (xyz, normal, rgb).
    tables: the pyramid tables of these points keyed like PyramidTables.frame (idx_s [n_s], edges_s,
        self_edges_s [n_{s+1} x K_s], int64), or None when the cached tables of the frame stay valid.
    kept: share of the input frame's distinct points that survived the point-set changes (1 without).
    """

    points: np.ndarray
    tables: dict[str, np.ndarray] | None
    kept: float


def _angles(xyz: np.ndarray) -> np.ndarray:
    """[N x 2] image-plane angles (x/z, y/z) of camera-frame points (z > 0)."""
    z = np.maximum(xyz[:, 2:3], 1e-6)
    return xyz[:, 0:2] / z


def _viewpoint(rng: np.random.Generator, cfg: AugmentConfig) -> tuple[np.ndarray, np.ndarray]:
    """(rotation [3 x 3], camera shift [3]) of a random viewpoint change within the config's bounds."""
    rot = np.eye(3)
    if cfg.view_turn_deg > 0:
        axis = rng.standard_normal(3)
        axis /= np.linalg.norm(axis)
        rot = _axis_angle(axis, math.radians(rng.uniform(0.0, cfg.view_turn_deg)))
    shift = np.zeros(3)
    if cfg.view_shift_m > 0:
        direction = rng.standard_normal(3)
        shift = direction / np.linalg.norm(direction) * rng.uniform(0.0, cfg.view_shift_m)
    return rot, shift


def _removals(
    xyz: np.ndarray, frustum: tuple[np.ndarray, np.ndarray], cfg: AugmentConfig, rng: np.random.Generator
) -> np.ndarray:
    """keep [N] bool after the frustum of the original frame, the crop, the holes and the dropout."""
    lo, hi = frustum
    ang = _angles(xyz)
    keep = (xyz[:, 2] > 0.1) & (ang >= lo).all(axis=1) & (ang <= hi).all(axis=1)
    if cfg.crop > 0 and rng.random() < cfg.crop and keep.any():
        a, b = ang[keep].min(axis=0), ang[keep].max(axis=0)
        area = rng.uniform(cfg.crop_min_area, 1.0)
        aspect = math.exp(rng.uniform(-0.3, 0.3))
        size = (b - a) * np.clip(np.array([math.sqrt(area) * aspect, math.sqrt(area) / aspect]), 0.0, 1.0)
        start = a + rng.uniform(0.0, 1.0, 2) * (b - a - size)
        keep &= (ang >= start).all(axis=1) & (ang <= start + size).all(axis=1)
    if cfg.holes > 0 and keep.any():
        for _ in range(int(rng.poisson(cfg.holes))):
            centre = ang[rng.choice(np.flatnonzero(keep))]
            radius = rng.uniform(*cfg.hole_radius)
            keep &= ((ang - centre) ** 2).sum(axis=1) > radius * radius
    if cfg.point_dropout > 0:
        keep &= rng.random(len(xyz)) >= cfg.point_dropout
    return keep


def _colour(rgb: np.ndarray, cfg: AugmentConfig, rng: np.random.Generator) -> np.ndarray:
    gain = (1.0 + rng.uniform(-cfg.brightness, cfg.brightness)) * (
        1.0 + rng.uniform(-cfg.channel_gain, cfg.channel_gain, size=3)
    )
    out = rgb * gain.astype(np.float32)
    if cfg.saturation > 0 or cfg.contrast > 0:
        grey = out @ np.array([0.299, 0.587, 0.114], dtype=np.float32)
        s = np.float32(1.0 + rng.uniform(-cfg.saturation, cfg.saturation))
        out = grey[:, None] + s * (out - grey[:, None])
        mean = np.float32(grey.mean())
        c = np.float32(1.0 + rng.uniform(-cfg.contrast, cfg.contrast))
        out = mean + c * (out - mean)
    return np.clip(out, 0.0, 1.0).astype(np.float32)


def augment_frame(
    points: np.ndarray,
    cfg: AugmentConfig,
    rng: np.random.Generator,
    preprocess: PreprocessConfig | None = None,
) -> AugmentedFrame:
    """points [N x 9] float32 (a frame's stored network points) -> AugmentedFrame (module docstring).

    Without point-set changes in cfg this is augment_points (same random draws) with tables None.
    Otherwise the rigid rotation and the colour jitter are applied too, and the input is re-derived
    with ``preprocess`` (the model's PreprocessConfig; its num_points and pyramid must be the training
    ones). Deterministic for a given rng state.
    """
    if not cfg.changes_point_set or (cfg.point_set_share < 1.0 and rng.random() >= cfg.point_set_share):
        return AugmentedFrame(augment_points(points, cfg, rng), None, 1.0)
    preprocess = preprocess or PreprocessConfig()
    # Repeated points (frames short of distinct voxels) are one point: removals act on distinct ones.
    _, first = np.unique(points[:, 0:3], axis=0, return_index=True)
    distinct = points[np.sort(first)].astype(np.float64)
    xyz = distinct[:, 0:3]
    ang = _angles(xyz)
    frustum = (ang.min(axis=0), ang.max(axis=0))
    for _ in range(cfg.attempts):
        rot, shift = _viewpoint(rng, cfg)
        moved = (xyz - shift) @ rot.T  # the camera moves by shift, then turns by rot^T
        keep = _removals(moved, frustum, cfg, rng)
        if keep.mean() >= cfg.min_keep and keep.sum() >= preprocess.min_points:
            break
    else:
        rot, shift = np.eye(3), np.zeros(3)
        moved, keep = xyz, np.ones(len(xyz), dtype=bool)
    kept = float(keep.mean())
    moved = moved[keep]
    if cfg.depth_noise > 0:
        z = moved[:, 2]
        sigma = cfg.depth_noise * (_SIGMA_BASE + _SIGMA_QUADRATIC * (z - 0.4) ** 2)
        moved = moved * (1.0 + rng.standard_normal(len(z)) * sigma / np.maximum(z, 1e-3))[:, None]
    # The light rigid rotation of augment_points, then colour.
    yaw = np.deg2rad(rng.uniform(-cfg.max_yaw_deg, cfg.max_yaw_deg))
    roll = np.deg2rad(rng.uniform(-cfg.max_roll_deg, cfg.max_roll_deg))
    moved = moved @ _rotation(yaw, roll).T
    rgb = _colour(distinct[keep, 6:9].astype(np.float32), cfg, rng)
    try:
        net = preprocess_points(moved.astype(np.float32), rgb, preprocess, rng=rng)
    except GeometryError:
        # Too little left to re-derive (cannot happen with min_keep x N >= min_points): the light path.
        return AugmentedFrame(augment_points(points, cfg, rng), None, 1.0)
    feed = collate_arrays([net])
    tables = {k: v[0] for k, v in feed.items() if k != "points"}
    return AugmentedFrame(np.array(net.points, dtype=np.float32), tables, kept)


def collate_augmented(
    table: FrameTable, frames: Sequence[int], augmented: Sequence[AugmentedFrame]
) -> dict[str, np.ndarray]:
    """The network batch of ``frames`` (numpy, keys of model.batch) with the augmented points, the cached
    pyramid tables where they are still valid and the re-derived ones elsewhere."""
    batch = table.batch(frames, [a.points for a in augmented])
    for i, a in enumerate(augmented):
        if a.tables is not None:
            for key, value in a.tables.items():
                batch[key][i] = value
    return batch


def augmented_batch(
    table: FrameTable,
    frames: Sequence[int],
    cfg: AugmentConfig,
    rng: np.random.Generator,
    preprocess: PreprocessConfig,
) -> dict[str, np.ndarray]:
    """The training batch of ``frames`` (numpy, keys of model.batch): each frame through augment_frame
    in order, with the model's PreprocessConfig. Without point-set changes in cfg it is, draw for draw,
    ``table.batch(frames, [augment_points(table.network_points(f), cfg, rng) for f in frames])``."""
    augmented = [augment_frame(table.network_points(f), cfg, rng, preprocess) for f in frames]
    return collate_augmented(table, frames, augmented)
