"""One RGB-D frame (or a client's point cloud) -> the network input: 3000 points x 9 channels + pyramid.

Training, evaluation, ingestion and queries all call this module, so what the network sees at serving
time is exactly what it saw in training (spec 11.1, 11.2).

Steps: back-project valid depth (every ``stride``-th pixel) -> keep min_range < z <= max_range ->
voxel-average at a size chosen per frame -> PCA normals facing the camera -> exactly num_points
points -> FPS pyramid and kNN tables.

Voxel size. The authors grow or shrink the voxel (from 0.03 m in 0.005 m steps) until a frame holds
3000-4000 points, then draw 3000. We keep that target rather than a fixed size, because it is what
makes the input independent of the sensor and the scene: a fixed size gives a desk seen from 40 cm a
few hundred points (padded with duplicates) and a hall seen from 5 m tens of thousands (thinned by a
random draw to a tenth, which leaves clumps and holes), while the network's neighbourhoods
(98 of 3000 points at level 0) were sized for 3000 points spread evenly over the whole view. The
search steps on "voxels ~ size^-2" (surfaces), safeguarded by bisection, so it lands in
the window in two or three counts instead of the authors' linear walk; it is clamped to
[voxel_min, voxel_max] and, when the window cannot be reached, uses the nearest count (above it if
possible, so points are drawn rather than repeated).
"""

from __future__ import annotations

import math
from concurrent.futures import Executor
from dataclasses import dataclass, field
from functools import partial

import numpy as np

from model.geometry.errors import GeometryError, InvalidPointsError, TooLittleGeometryError
from model.geometry.frame import RGBDFrame
from model.geometry.normals import estimate_normals
from model.geometry.pyramid import Pyramid, PyramidConfig, TableWidths, build_pyramid
from model.geometry.rgbd import depth_to_points
from model.geometry.voxel import count_voxels, fixed_count_indices, voxel_downsample


@dataclass(frozen=True)
class PreprocessConfig:
    """How a frame becomes a network input. Part of a checkpoint's config: change it, retrain.

    num_points: points per frame fed to the network (the authors' max_points_num).
    min_points: fewer distinct points than this after voxelisation rejects the frame
        (TooLittleGeometryError). 300 is the size of pyramid level 2, the points whose features the
        reranker matches (and around whose 100 centres it clusters): with fewer, that level would hold
        repeated points. It also means at least 300 cells of 1-3 cm, i.e. a few tenths of a square metre
        of surface; less is too little of a place to recognise it.
    voxel_target: (low, high) distinct points the adaptive voxel size aims for (the authors' 3000-4000).
    voxel_init: first voxel size tried, metres (the authors' 0.03).
    voxel_min: finest voxel, metres; finer cells resolve depth noise (millimetres to centimetres for
        consumer sensors) rather than structure.
    voxel_max: coarsest voxel, metres; beyond it a cell no longer describes one surface.
    voxel_iterations: most voxel counts tried before settling for the nearest one.
    min_range, max_range: kept depths, metres (min_range < z <= max_range). 6 m is the authors'
        frustum limit; consumer depth beyond it is too noisy to describe a surface.
    max_pixels: the back-projection keeps every stride-th pixel with stride = ceil(sqrt(H W / max_pixels)),
        so a frame of any resolution yields at most max_pixels samples. 80 000 samples are still ~20
        per voxel on average for the ~3500-voxel target (a VGA pixel pair spans 1.5 cm at 4 m), so
        occupancy and means hardly change, while voxelising all 300 000 VGA pixels costs four times more.
    normal_k: neighbours of the PCA normal, counted on the voxelised cloud. At the typical ~3.5 cm
        spacing 20 neighbours reach ~9 cm, close to the support of the authors' normals (Open3D, up to
        100 neighbours within 0.4 m of a 2 cm cloud: ~11 cm), and the count follows the adaptive spacing.
        30 would match that support more closely for ~3 ms more per frame.
    seed: seeds the draw of num_points from the voxelised cloud, so a frame always gives the same input.
    pyramid: the FPS/kNN pyramid built on the num_points points.
    """

    num_points: int = 3000
    min_points: int = 300
    voxel_target: tuple[int, int] = (3000, 4000)
    voxel_init: float = 0.03
    voxel_min: float = 0.01
    voxel_max: float = 0.25
    voxel_iterations: int = 8
    min_range: float = 0.1
    max_range: float = 6.0
    max_pixels: int = 80_000
    normal_k: int = 20
    seed: int = 0
    pyramid: PyramidConfig = field(default_factory=PyramidConfig)

    def __post_init__(self) -> None:
        low, high = self.voxel_target
        if not 0 < low <= high:
            raise GeometryError(f"voxel_target must be 0 < low <= high, got {self.voxel_target}")
        if not 0 < self.voxel_min <= self.voxel_init <= self.voxel_max:
            raise GeometryError("need 0 < voxel_min <= voxel_init <= voxel_max")
        if not 0 <= self.min_range < self.max_range:
            raise GeometryError(f"need 0 <= min_range < max_range, got {self.min_range}, {self.max_range}")
        if not 0 < self.min_points <= self.num_points:
            raise GeometryError(
                f"need 0 < min_points <= num_points, got {self.min_points}, {self.num_points}"
            )
        if self.num_points <= self.pyramid.sizes[0]:
            raise GeometryError(
                f"num_points {self.num_points} must exceed pyramid level 1 ({self.pyramid.sizes[0]})"
            )
        if self.max_pixels <= 0 or self.voxel_iterations <= 0 or self.normal_k < 3:
            raise GeometryError("max_pixels and voxel_iterations must be positive, normal_k >= 3")


@dataclass(frozen=True, eq=False)
class NetworkInput:
    """What the network consumes for one frame; every array is read-only.

    points: [num_points x 9] float32 (x, y, z, nx, ny, nz, r, g, b): camera coordinates in metres
        (OpenCV axes), unit normals facing the camera, colour in [0, 1].
    pyramid: nested FPS levels and kNN tables (see Pyramid); edges[s] [n_{s+1} x K_s] index level s,
        self_edges[s] [n_{s+1} x K_s] index level s+1 (W_s columns, not K_s, when built with widths).
    voxel_size: the voxel size chosen for this frame, metres.
    num_distinct: distinct (voxelised) points before fixing the count; < num_points means repeats.
    """

    points: np.ndarray
    pyramid: Pyramid
    voxel_size: float
    num_distinct: int

    @property
    def xyz(self) -> np.ndarray:
        """[N x 3] float32 camera-frame positions."""
        return self.points[:, 0:3]

    @property
    def normals(self) -> np.ndarray:
        """[N x 3] float32 unit normals."""
        return self.points[:, 3:6]

    @property
    def rgb(self) -> np.ndarray:
        """[N x 3] float32 colours in [0, 1]."""
        return self.points[:, 6:9]

    @property
    def levels(self) -> tuple[np.ndarray, ...]:
        """levels[s] [n_{s+1}] int64: the points of level s+1 as indices into level s (Pyramid.levels)."""
        return self.pyramid.levels

    @property
    def edges(self) -> tuple[np.ndarray, ...]:
        """edges[s] [n_{s+1} x K_s] int64 into level s."""
        return self.pyramid.edges

    @property
    def self_edges(self) -> tuple[np.ndarray, ...]:
        """self_edges[s] [n_{s+1} x K_s] int64 into level s+1."""
        return self.pyramid.self_edges

    def level_points(self, level: int) -> np.ndarray:
        """[n_level x 9] float32: the points of pyramid level `level` (0 = all points), all channels."""
        return self.points[self.pyramid.absolute[level]]

    def level_geometry(self, level: int) -> np.ndarray:
        """[n_level x 6] float32: xyz and normal of the points of `level` (the geometry channels)."""
        return self.points[self.pyramid.absolute[level], 0:6]


def pixel_stride(height: int, width: int, max_pixels: int) -> int:
    """The smallest stride s such that an H x W image sampled every s pixels has <= max_pixels samples."""
    stride = max(1, math.ceil(math.sqrt(height * width / max_pixels)))
    while math.ceil(height / stride) * math.ceil(width / stride) > max_pixels:
        stride += 1
    return stride


def choose_voxel_size(xyz: np.ndarray, cfg: PreprocessConfig) -> float:
    """Voxel size (metres) that leaves xyz [N x 3] with cfg.voxel_target distinct points, or the nearest.

    Deterministic: depends on the points only.
    """
    low, high = cfg.voxel_target
    if xyz.shape[0] < low:
        # Even one point per voxel cannot reach the window: keep as much geometry as allowed.
        return cfg.voxel_min
    target = math.sqrt(low * high)
    too_fine: float | None = None  # largest size tried that left too many points
    too_coarse: float | None = None  # smallest size tried that left too few
    tried: list[tuple[float, int]] = []
    size = cfg.voxel_init
    for _ in range(cfg.voxel_iterations):
        count = count_voxels(xyz, size)
        tried.append((size, count))
        if low <= count <= high:
            return size
        if count > high:
            too_fine = size if too_fine is None else max(too_fine, size)
        else:
            too_coarse = size if too_coarse is None else min(too_coarse, size)
        # Step on count ~ size^-2 (surfaces); geometric bisection whenever it leaves the bracket.
        step = size * math.sqrt(count / target) if count > 0 else size * 0.5
        step = min(max(step, cfg.voxel_min), cfg.voxel_max)
        if (too_fine is not None and step <= too_fine) or (too_coarse is not None and step >= too_coarse):
            lo = cfg.voxel_min if too_fine is None else too_fine
            hi = cfg.voxel_max if too_coarse is None else too_coarse
            step = math.sqrt(lo * hi)
        if any(abs(step - s) <= 1e-9 * s for s, _ in tried):
            break
        size = step
    above = [(c, s) for s, c in tried if c > high]
    if above:
        return min(above)[1]
    return max((c, s) for s, c in tried)[1]


def _validated_points(xyz: np.ndarray, rgb: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """Check a client's cloud: xyz [N x 3] finite, rgb [N x 3] in [0, 1] (uint8 is scaled) or None."""
    xyz = np.asarray(xyz)
    if xyz.ndim != 2 or xyz.shape[1] != 3 or not np.issubdtype(xyz.dtype, np.number):
        raise InvalidPointsError(f"xyz must be a numeric [N x 3] array, got shape {xyz.shape} {xyz.dtype}")
    xyz = xyz.astype(np.float32, copy=False)
    if not np.isfinite(xyz).all():
        raise InvalidPointsError(
            f"xyz holds {int((~np.isfinite(xyz)).any(axis=1).sum())} points with NaN or inf"
        )
    if rgb is None:
        return xyz, np.zeros_like(xyz)
    rgb = np.asarray(rgb)
    if rgb.shape != xyz.shape or not np.issubdtype(rgb.dtype, np.number):
        raise InvalidPointsError(f"rgb must be numeric of shape {xyz.shape}, got {rgb.shape} {rgb.dtype}")
    if rgb.dtype == np.uint8:
        return xyz, rgb.astype(np.float32) / np.float32(255.0)
    rgb = rgb.astype(np.float32, copy=False)
    if not np.isfinite(rgb).all():
        raise InvalidPointsError("rgb holds NaN or inf")
    if rgb.size and (rgb.min() < -1e-6 or rgb.max() > 1.0 + 1e-6):
        raise InvalidPointsError(
            f"float rgb must lie in [0, 1] (send uint8 for 0-255), got [{rgb.min()}, {rgb.max()}]"
        )
    return xyz, np.clip(rgb, 0.0, 1.0)


def preprocess_points(
    xyz: np.ndarray,
    rgb: np.ndarray | None = None,
    cfg: PreprocessConfig | None = None,
    rng: np.random.Generator | None = None,
    executor: Executor | None = None,
    widths: TableWidths | None = None,
) -> NetworkInput:
    """A camera-frame cloud -> NetworkInput (for clients that send points instead of depth).

    xyz [N x 3] metres in the camera frame (OpenCV axes; the camera at the origin looking along +z);
    rgb [N x 3] float in [0, 1], uint8, or None (zeros). Points outside min_range < z <= max_range are
    dropped, as from a depth image. rng overrides the seeded draw (e.g. a fresh subset per epoch).
    executor, widths: see preprocess_frame.
    Raises InvalidPointsError (bad shape, NaN/inf) and TooLittleGeometryError.
    """
    cfg = PreprocessConfig() if cfg is None else cfg
    xyz, rgb = _validated_points(xyz, rgb)
    in_range = (xyz[:, 2] > cfg.min_range) & (xyz[:, 2] <= cfg.max_range)
    return _network_input(xyz[in_range], rgb[in_range], cfg, rng, executor, widths)


def _network_input(
    xyz: np.ndarray,
    rgb: np.ndarray,
    cfg: PreprocessConfig,
    rng: np.random.Generator | None,
    executor: Executor | None = None,
    widths: TableWidths | None = None,
) -> NetworkInput:
    """The tail shared by both entry points: in-range xyz [N x 3], rgb [N x 3] float32 -> NetworkInput."""
    if xyz.shape[0] < cfg.min_points:
        raise TooLittleGeometryError(
            f"too little geometry: {xyz.shape[0]} valid points within {cfg.min_range}-{cfg.max_range} m, "
            f"at least {cfg.min_points} needed"
        )
    voxel = choose_voxel_size(xyz, cfg)
    vox_xyz, vox_rgb = voxel_downsample(xyz, rgb, voxel)
    rng = np.random.default_rng(cfg.seed) if rng is None else rng
    try:
        idx = fixed_count_indices(vox_xyz.shape[0], cfg.num_points, rng, min_points=cfg.min_points)
    except TooLittleGeometryError as err:
        raise TooLittleGeometryError(f"{err} (voxel size {voxel:.3f} m)") from None
    # Normals come from neighbourhoods in the whole voxelised cloud, so they never depend on which points
    # were drawn nor on repeats of a point when the frame is short of points; they are only evaluated at
    # the drawn points (a fifth less work than all of them).
    drawn, inverse = np.unique(idx, return_inverse=True)
    xyz_drawn = vox_xyz[idx]
    # The normals and the pyramid depend on the positions only, and both kernels release the GIL: with
    # an executor they run side by side (same results, about the shorter one's time less latency).
    normals_at_drawn = partial(estimate_normals, vox_xyz, cfg.normal_k, at=drawn)
    pending = None if executor is None else executor.submit(normals_at_drawn)
    pyramid = build_pyramid(xyz_drawn, cfg.pyramid, widths)
    at_drawn = normals_at_drawn() if pending is None else pending.result()
    points = np.concatenate([xyz_drawn, at_drawn[inverse], vox_rgb[idx]], axis=1)
    points.flags.writeable = False
    return NetworkInput(
        points=points, pyramid=pyramid, voxel_size=float(voxel), num_distinct=int(vox_xyz.shape[0])
    )


def preprocess_frame(
    frame: RGBDFrame,
    cfg: PreprocessConfig | None = None,
    rng: np.random.Generator | None = None,
    executor: Executor | None = None,
    widths: TableWidths | None = None,
) -> NetworkInput:
    """An RGB-D frame -> NetworkInput: depth back-projected with the frame's own intrinsics.

    Invalid depth (0, 65535, NaN, inf, outside min_range < z <= max_range) is dropped; colour of another
    resolution is sampled at the matching pixel; a frame without colour gets rgb = 0.
    Same frame + same cfg (seed) -> identical output, with or without `executor` (a thread pool that
    computes the normals while this thread builds the pyramid: lower latency on an idle multi-core
    machine). widths narrows the kNN tables to the prefixes a model reads (build_pyramid; default: all
    K_s). Raises GeometryError subclasses.
    """
    cfg = PreprocessConfig() if cfg is None else cfg
    height, width = frame.shape
    cloud = depth_to_points(
        frame.depth,
        frame.depth_scale,
        frame.intrinsics,
        frame.color,
        min_range=cfg.min_range,
        max_range=cfg.max_range,
        stride=pixel_stride(height, width, cfg.max_pixels),
    )
    # depth_to_points already dropped invalid and out-of-range depth, and its points are finite.
    return _network_input(cloud.xyz, cloud.rgb, cfg, rng, executor, widths)
