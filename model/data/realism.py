"""Frame statistics that say how much a source looks like a real Kinect recording (numpy, scipy, OpenCV).

    from model.data.realism import RealismConfig, measure_source
    figures = measure_source(open_source("tum", path), frames=30)   # JSON-ready dict

Every figure is computed the same way for every source, on frames brought to about ``cfg.width``
pixels wide (depth by plain subsampling, so holes stay holes; colour by area averaging), so a 640 x 480
recording and a 320 x 240 rendering are compared at the same angular resolution:

* **depth noise vs range**: the scatter of the back-projected points of a ``block`` x ``block`` pixel
  window about their least-squares plane (PCA, unbiased for the 3 fitted parameters), divided by the
  cosine of the incidence angle, i.e. an axial standard deviation; windows across a depth jump are left
  out. Median per depth bin.
* **missing depth and where it falls**: the missing fraction, its share by cause (checked in this
  order: image border, depth edge, grazing angle, far range, dark colour, saturated colour, else
  "interior") and the missing rate on each kind of pixel (the kinds overlap). A pixel is at a depth
  edge when the valid depths around it jump by more than ``edge_jump`` relative; its incidence and its
  range are those of the nearest measured window / pixel, so holes get them too.
* **normals**: world-frame normals of the plane windows against the up axis (horizontal surfaces,
  walls, other; the histogram of their elevation, whose sharpness shows how much small planes tilt)
  and the incidence angle histogram.
* **colour**: per-channel mean and std, HSV saturation, mean Sobel gradient magnitude, dark and
  saturated shares.
* **clutter**: depth-edge density (neighbour pairs with a relative jump) and the planar share (large
  windows that a plane fits to 2 % of their range).
* **room and camera**: the extent of the sequence's back-projected cloud along up and its two
  horizontal principal axes, camera height above the floor (the cloud's 2nd height percentile),
  pitch, and per-second translation and rotation speed between consecutive frames.

The up axis of a world frame is not known for every dataset (ICL-NUIM's is the first camera's): it is
the direction shared by most horizontal-looking plane normals within 35 degrees of the mean camera up
(-y of the camera axes), so floors and tables define it; without such surfaces, the mean camera up.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field

import cv2
import numpy as np
from scipy.ndimage import distance_transform_edt, maximum_filter, minimum_filter

from model.data.sources.source import FrameSource
from model.geometry.frame import Intrinsics, RGBDFrame

# Elevation of plane normals above the horizontal (0: walls, 90: floors), degrees.
ELEVATION_BINS = (0.0, 5.0, 11.5, 20.0, 30.0, 45.0, 64.0, 75.0, 85.0, 90.0)
# Causes of missing depth, in the order a missing pixel is attributed to them.
CAUSES = ("border", "edge", "grazing", "far", "dark", "saturated", "interior")


@dataclass(frozen=True)
class RealismConfig:
    """How frames are measured (pixel sizes at ``width``; metres; degrees; 8-bit colour levels)."""

    width: int = 320
    block: int = 8
    min_block_points: int = 40
    depth_bins: tuple[float, ...] = (0.5, 1.0, 1.5, 2.0, 2.5, 3.0, 4.0, 5.0, 6.0)
    max_noise_incidence: float = 60.0
    edge_jump: float = 0.05
    edge_radius: int = 2
    border: int = 4
    grazing: float = 70.0
    far: float = 4.0
    dark: float = 30.0
    saturated: float = 250.0
    small_hole: int = 20
    planar_block: int = 24
    planar_tolerance: float = 0.02
    points_per_frame: int = 2000
    max_range: float = 10.0


# ---------------------------------------------------------------------------------------------------
# One frame


@dataclass
class FrameMeasure:
    """The raw measurements of one frame (pooled over a source by ``summarise``)."""

    pixels: int
    missing: int
    cause_counts: dict[str, int]
    kind_pixels: dict[str, int]
    kind_missing: dict[str, int]
    small_hole_pixels: int
    depths: np.ndarray  # [K] valid depths (metres), subsampled
    noise_depth: np.ndarray  # [B] median depth of the noise windows
    noise_sigma: np.ndarray  # [B] axial sigma (metres) of the noise windows
    incidence: np.ndarray  # [B'] incidence (degrees) of all plane windows
    normals_cam: np.ndarray  # [B' x 3] camera-frame normals of all plane windows (towards the camera)
    edge_pairs: int
    valid_pairs: int
    planar_blocks: int
    measured_blocks: int
    colour: dict[str, float] | None
    points_cam: np.ndarray  # [P x 3] a subsample of the back-projected points


def _resample(frame: RGBDFrame, cfg: RealismConfig) -> tuple[np.ndarray, np.ndarray | None, Intrinsics]:
    """(depth [h x w] metres with 0 = missing, colour [h x w x 3] uint8 or None, intrinsics) at ~cfg.width."""
    h, w = frame.shape
    stride = max(1, int(round(w / cfg.width)))
    raw = np.asarray(frame.depth)
    invalid_raw = raw >= 65535 if raw.dtype == np.uint16 else ~np.isfinite(raw)
    depth = np.where(invalid_raw, 0.0, raw.astype(np.float64) / frame.depth_scale)
    depth = np.where(np.isfinite(depth) & (depth > 0) & (depth < cfg.max_range), depth, 0.0)
    depth = depth[::stride, ::stride].astype(np.float32)
    k = frame.intrinsics
    # Pixel centres of the subsampled grid: column j is original column j * stride.
    intrinsics = Intrinsics(k.fx / stride, k.fy / stride, k.cx / stride, k.cy / stride)
    color = None
    if frame.color is not None:
        color = cv2.resize(
            np.ascontiguousarray(frame.color), (depth.shape[1], depth.shape[0]), interpolation=cv2.INTER_AREA
        )
    return depth, color, intrinsics


def back_project(depth: np.ndarray, intrinsics: Intrinsics) -> np.ndarray:
    """Depth [H x W] metres -> camera points [H x W x 3] (OpenCV axes; zeros where depth is 0)."""
    h, w = depth.shape
    u = (np.arange(w, dtype=np.float64) - intrinsics.cx) / intrinsics.fx
    v = (np.arange(h, dtype=np.float64) - intrinsics.cy) / intrinsics.fy
    z = depth.astype(np.float64)
    return np.stack([u[None, :] * z, v[:, None] * z, z], axis=-1)


def plane_windows(
    depth: np.ndarray, intrinsics: Intrinsics, block: int, min_points: int, max_jump: float
) -> dict[str, np.ndarray]:
    """Least-squares planes of the block x block windows of a depth image (vectorised PCA).

    Returns arrays over the [by x bx] window grid: ``ok`` (enough valid points, no depth jump wider than
    max_jump x median depth), ``depth`` (median), ``sigma`` (unbiased RMS distance to the plane, metres),
    ``normal`` [by x bx x 3] (unit, facing the camera), ``cos`` (|cos| of the incidence at the centroid).
    """
    h, w = depth.shape
    by, bx = h // block, w // block
    d = depth[: by * block, : bx * block]
    pts = back_project(d, intrinsics).reshape(by, block, bx, block, 3).transpose(0, 2, 1, 3, 4)
    pts = pts.reshape(by, bx, block * block, 3)
    valid = d.reshape(by, block, bx, block).transpose(0, 2, 1, 3).reshape(by, bx, -1) > 0
    n = valid.sum(axis=-1)
    zs = np.where(valid, pts[..., 2], np.nan)
    with np.errstate(all="ignore"):
        med = np.nanmedian(np.where(n[..., None] > 0, zs, 0.0), axis=-1)
        spread = np.nanmax(np.where(n[..., None] > 0, zs, 0.0), axis=-1) - np.nanmin(
            np.where(n[..., None] > 0, zs, 0.0), axis=-1
        )
    ok = (n >= min_points) & (spread <= max_jump * med)
    m = valid[..., None]
    count = np.maximum(n, 1)[..., None]
    mean = (pts * m).sum(axis=2) / count
    centred = (pts - mean[:, :, None, :]) * m
    cov = np.einsum("abki,abkj->abij", centred, centred) / count[..., None]
    cov[~ok] = np.eye(3)
    evals, evecs = np.linalg.eigh(cov)
    normal = evecs[..., 0]
    # Face the camera: the normal points against the ray to the centroid.
    flip = np.einsum("abi,abi->ab", normal, mean) > 0
    normal[flip] *= -1
    ray = mean / np.maximum(np.linalg.norm(mean, axis=-1, keepdims=True), 1e-9)
    cos = np.abs(np.einsum("abi,abi->ab", normal, ray))
    nn = n.astype(np.float64)
    with np.errstate(all="ignore"):
        sigma = np.sqrt(np.maximum(evals[..., 0], 0.0) * nn / np.maximum(nn - 3.0, 1.0))
    return {"ok": ok, "depth": med, "sigma": sigma, "normal": normal, "cos": cos}


def _colour_figures(color: np.ndarray, cfg: RealismConfig) -> dict[str, float]:
    rgb = color.reshape(-1, 3).astype(np.float64)
    grey = cv2.cvtColor(color, cv2.COLOR_RGB2GRAY).astype(np.float32)
    gx = cv2.Sobel(grey, cv2.CV_32F, 1, 0, ksize=3)
    gy = cv2.Sobel(grey, cv2.CV_32F, 0, 1, ksize=3)
    hsv = cv2.cvtColor(color, cv2.COLOR_RGB2HSV)
    out = {f"mean_{c}": float(rgb[:, i].mean()) for i, c in enumerate("rgb")}
    out |= {f"std_{c}": float(rgb[:, i].std()) for i, c in enumerate("rgb")}
    out["luminance_mean"] = float(grey.mean())
    out["luminance_std"] = float(grey.std())
    out["saturation_mean"] = float(hsv[..., 1].mean() / 255.0)
    # Sobel with ksize 3 sums 4 x the central difference; /8 gives grey levels per pixel.
    out["gradient_energy"] = float(np.sqrt(gx * gx + gy * gy).mean() / 8.0)
    out["dark_share"] = float((grey < cfg.dark).mean())
    out["saturated_share"] = float((rgb.max(axis=1) >= cfg.saturated).mean())
    return out


def measure_frame(
    depth: np.ndarray, color: np.ndarray | None, intrinsics: Intrinsics, cfg: RealismConfig | None = None
) -> FrameMeasure:
    """Measure one frame: depth [H x W] metres (0 = missing), colour [H x W x 3] uint8 of the same size
    or None, intrinsics of that image (see the module docstring for what is measured)."""
    cfg = cfg or RealismConfig()
    h, w = depth.shape
    valid = depth > 0
    missing = ~valid
    # Plane windows: noise, normals, incidence.
    win = plane_windows(depth, intrinsics, cfg.block, cfg.min_block_points, 0.1)
    ok = win["ok"]
    cos = np.clip(win["cos"], 1e-3, 1.0)
    inc = np.degrees(np.arccos(cos))
    noise_ok = ok & (inc <= cfg.max_noise_incidence)
    # Incidence of every pixel: that of the nearest measured window (holes have none of their own).
    by, bx = ok.shape
    if ok.any():
        _, (iy, ix) = distance_transform_edt(~ok, return_indices=True)
        inc_filled = inc[iy, ix]
        inc_px = np.repeat(np.repeat(inc_filled, cfg.block, axis=0), cfg.block, axis=1)
        inc_px = np.pad(inc_px, ((0, h - by * cfg.block), (0, w - bx * cfg.block)), mode="edge")
    else:
        inc_px = np.zeros((h, w))
    # Depth edges: valid depths within edge_radius jump by more than edge_jump (relative).
    size = 2 * cfg.edge_radius + 1
    hi = maximum_filter(np.where(valid, depth, 0.0), size=size, mode="nearest")
    lo = minimum_filter(np.where(valid, depth, np.inf), size=size, mode="nearest")
    edge = np.isfinite(lo) & (hi > lo * (1.0 + cfg.edge_jump))
    # Range of every pixel: the nearest valid depth.
    if valid.any():
        _, (ry, rx) = distance_transform_edt(missing, return_indices=True)
        range_px = depth[ry, rx]
    else:
        range_px = np.full((h, w), np.inf)
    border = np.zeros((h, w), dtype=bool)
    b = cfg.border
    border[:b], border[-b:], border[:, :b], border[:, -b:] = True, True, True, True
    kinds = {"border": border, "edge": edge, "grazing": inc_px > cfg.grazing, "far": range_px > cfg.far}
    if color is not None:
        grey = cv2.cvtColor(color, cv2.COLOR_RGB2GRAY)
        kinds["dark"] = grey < cfg.dark
        kinds["saturated"] = color.max(axis=2) >= cfg.saturated
    else:
        kinds["dark"] = kinds["saturated"] = np.zeros((h, w), dtype=bool)
    kinds["interior"] = ~np.logical_or.reduce([kinds[c] for c in CAUSES[:-1]])
    left = missing.copy()
    cause_counts = {}
    for cause in CAUSES:
        hit = left & kinds[cause]
        cause_counts[cause] = int(hit.sum())
        left &= ~hit
    # Small holes: missing components of fewer than small_hole pixels (dropouts, not regions).
    n_labels, labels, stats, _ = cv2.connectedComponentsWithStats(missing.astype(np.uint8), connectivity=8)
    small = stats[1:, cv2.CC_STAT_AREA] < cfg.small_hole
    small_pixels = int(stats[1:, cv2.CC_STAT_AREA][small].sum()) if n_labels > 1 else 0
    # Clutter: depth-edge density between 4-neighbours that are both valid.
    pairs, jumps = 0, 0
    for a, c in ((depth[:, :-1], depth[:, 1:]), (depth[:-1, :], depth[1:, :])):
        both = (a > 0) & (c > 0)
        pairs += int(both.sum())
        jumps += int((both & (np.abs(a - c) > cfg.edge_jump * np.minimum(a, c))).sum())
    big = plane_windows(depth, intrinsics, cfg.planar_block, cfg.planar_block**2 // 2, 10.0)
    planar = big["ok"] & (big["sigma"] < cfg.planar_tolerance * big["depth"])
    rng = np.random.default_rng(0)
    pts = back_project(depth, intrinsics)[valid]
    if len(pts) > cfg.points_per_frame:
        pts = pts[rng.choice(len(pts), cfg.points_per_frame, replace=False)]
    vd = depth[valid]
    return FrameMeasure(
        pixels=h * w,
        missing=int(missing.sum()),
        cause_counts=cause_counts,
        kind_pixels={k: int(v.sum()) for k, v in kinds.items()},
        kind_missing={k: int((v & missing).sum()) for k, v in kinds.items()},
        small_hole_pixels=small_pixels,
        depths=vd[:: max(1, len(vd) // 4000)].astype(np.float32),
        noise_depth=win["depth"][noise_ok],
        noise_sigma=win["sigma"][noise_ok] / cos[noise_ok],
        incidence=inc[ok],
        normals_cam=win["normal"][ok],
        edge_pairs=jumps,
        valid_pairs=pairs,
        planar_blocks=int(planar.sum()),
        measured_blocks=int(big["ok"].sum()),
        colour=_colour_figures(color, cfg) if color is not None else None,
        points_cam=pts.astype(np.float32),
    )


# ---------------------------------------------------------------------------------------------------
# Poses


def up_axis(poses: np.ndarray, normals_world: np.ndarray | None = None) -> np.ndarray:
    """World up [3] from camera->world poses [N x 4 x 4] and world-frame plane normals [M x 3] (docstring)."""
    camera_up = -poses[:, :3, 1].mean(axis=0)
    camera_up /= max(np.linalg.norm(camera_up), 1e-9)
    if normals_world is None or len(normals_world) < 20:
        return camera_up
    n = normals_world / np.linalg.norm(normals_world, axis=1, keepdims=True)
    n = n * np.sign(n @ camera_up)[:, None]
    near = n[n @ camera_up > math.cos(math.radians(35.0))]
    if len(near) < 20:
        return camera_up
    candidates = near[:: max(1, len(near) // 300)]
    support = (np.abs(candidates @ near.T) > math.cos(math.radians(5.0))).sum(axis=1)
    best = candidates[int(np.argmax(support))]
    inliers = near[near @ best > math.cos(math.radians(5.0))]
    up = inliers.mean(axis=0)
    return up / np.linalg.norm(up)


def rotation_angle(r: np.ndarray) -> np.ndarray:
    """Angles (radians) [N] of rotations [N x 3 x 3] (not necessarily exactly orthonormal)."""
    trace = np.trace(r, axis1=1, axis2=2)
    return np.arccos(np.clip((trace - 1.0) / 2.0, -1.0, 1.0))


def motion(poses_a: np.ndarray, poses_b: np.ndarray, dt: np.ndarray) -> dict[str, np.ndarray]:
    """Per-pair speeds: translation (m/s) and rotation (deg/s) from pose a to pose b, dt [N] seconds."""
    rel = np.einsum("nji,njk->nik", poses_a[:, :3, :3], poses_b[:, :3, :3])
    dt = np.maximum(dt, 1e-6)
    return {
        "speed_m_s": np.linalg.norm(poses_b[:, :3, 3] - poses_a[:, :3, 3], axis=1) / dt,
        "turn_deg_s": np.degrees(rotation_angle(rel)) / dt,
    }


# ---------------------------------------------------------------------------------------------------
# A source


def _quantiles(values: np.ndarray, qs: Sequence[float] = (10, 50, 90)) -> dict[str, float]:
    values = np.asarray(values, dtype=np.float64)
    values = values[np.isfinite(values)]
    if not len(values):
        return {f"p{int(q)}": float("nan") for q in qs}
    return {f"p{int(q)}": float(np.percentile(values, q)) for q in qs}


@dataclass
class SequenceSample:
    """What measure_sequence collects from one sequence: frame measures, poses, motion pairs."""

    measures: list[FrameMeasure] = field(default_factory=list)
    poses: list[np.ndarray] = field(default_factory=list)
    speeds: list[np.ndarray] = field(default_factory=list)
    turns: list[np.ndarray] = field(default_factory=list)


def sample_indices(count: int, frames: int) -> np.ndarray:
    """``frames`` indices spread evenly over 0..count-2 (each has a successor for motion), or all."""
    last = max(count - 1, 1)
    if frames >= last:
        return np.arange(last)
    return np.unique(np.linspace(0, last - 1, frames).round().astype(np.int64))


def measure_sequence(
    source: FrameSource,
    frames: int = 30,
    cfg: RealismConfig | None = None,
    poses: np.ndarray | None = None,
    times: np.ndarray | None = None,
    fps: float | None = None,
) -> SequenceSample:
    """Measure ``frames`` evenly spread frames of a source and the motion from each to its successor.

    poses [N x 4 x 4] / times [N]: every frame's pose and time when known without decoding (synthetic
    sources); else the successor frame is decoded. fps: the frame rate of sources whose frames carry
    no timestamp; without it their motion is not measured (per-frame steps of an unknown rate mean nothing).
    """
    cfg = cfg or RealismConfig()
    out = SequenceSample()
    pose_a, pose_b, dts = [], [], []
    for i in sample_indices(len(source), frames):
        frame = source[int(i)]
        if frame.pose is None:
            continue
        depth, color, intr = _resample(frame, cfg)
        out.measures.append(measure_frame(depth, color, intr, cfg))
        out.poses.append(np.asarray(frame.pose, dtype=np.float64))
        if len(source) < 2:
            continue
        if poses is not None:
            nxt_pose, t0, t1 = poses[i + 1], times[i], times[i + 1]
        else:
            nxt = source[int(i) + 1]
            if nxt.pose is None:
                continue
            nxt_pose = nxt.pose
            if frame.timestamp is not None and nxt.timestamp is not None:
                t0, t1 = frame.timestamp, nxt.timestamp
            elif fps:
                t0, t1 = 0.0, 1.0 / fps
            else:
                continue
        pose_a.append(frame.pose)
        pose_b.append(np.asarray(nxt_pose, dtype=np.float64))
        dts.append(float(t1) - float(t0))
    if pose_a:
        m = motion(np.stack(pose_a), np.stack(pose_b), np.array(dts))
        out.speeds.append(m["speed_m_s"])
        out.turns.append(m["turn_deg_s"])
    return out


def _room_and_camera(sample: SequenceSample) -> dict[str, object]:
    """Extent of the sequence's world cloud, camera height above its floor and pitch."""
    poses = np.stack(sample.poses)
    normals = np.concatenate(
        [m.normals_cam @ p[:3, :3].T for m, p in zip(sample.measures, poses, strict=True)]
    )
    up = up_axis(poses, normals)
    world = np.concatenate(
        [m.points_cam @ p[:3, :3].T + p[:3, 3] for m, p in zip(sample.measures, poses, strict=True)]
    )
    heights = world @ up
    floor = float(np.percentile(heights, 2))
    flat = world - np.outer(heights, up)
    flat -= flat.mean(axis=0)
    _, _, axes = np.linalg.svd(flat[:: max(1, len(flat) // 20000)], full_matrices=False)
    spans = [float(np.percentile(flat @ a, 98) - np.percentile(flat @ a, 2)) for a in axes[:2]]
    cam_h = poses[:, :3, 3] @ up - floor
    pitch = np.degrees(np.arcsin(np.clip(poses[:, :3, 2] @ up, -1.0, 1.0)))
    wn = normals / np.linalg.norm(normals, axis=1, keepdims=True)
    c = np.abs(wn @ up)
    elevation, _ = np.histogram(np.degrees(np.arcsin(np.clip(c, 0.0, 1.0))), bins=ELEVATION_BINS)
    return {
        "extent_m": {
            "vertical": float(np.percentile(heights, 98) - floor),
            "major": spans[0],
            "minor": spans[1],
        },
        "camera_height_m": cam_h,
        "pitch_deg": pitch,
        "horizontal_share": float((c > 0.9).mean()) if len(c) else float("nan"),
        "vertical_share": float((c < 0.2).mean()) if len(c) else float("nan"),
        "elevation_hist": elevation / max(elevation.sum(), 1),
    }


def summarise(samples: Sequence[SequenceSample], cfg: RealismConfig | None = None) -> dict[str, object]:
    """JSON-ready figures of one source from the samples of its sequences (one for a recording, one per
    scene for synthetic data; room sizes and camera heights are per sequence, then pooled)."""
    cfg = cfg or RealismConfig()
    measures = [m for s in samples for m in s.measures]
    if not measures:
        raise ValueError("no frame with a pose was measured")
    pixels = sum(m.pixels for m in measures)
    missing = sum(m.missing for m in measures)
    causes = {c: sum(m.cause_counts[c] for m in measures) for c in CAUSES}
    kinds = {k: sum(m.kind_pixels[k] for m in measures) for k in CAUSES}
    kind_missing = {k: sum(m.kind_missing[k] for m in measures) for k in CAUSES}
    depths = np.concatenate([m.depths for m in measures])
    nd = np.concatenate([m.noise_depth for m in measures])
    ns = np.concatenate([m.noise_sigma for m in measures])
    bins = np.asarray(cfg.depth_bins)
    which = np.digitize(nd, bins) - 1
    noise_median, noise_count = [], []
    for k in range(len(bins) - 1):
        sel = ns[which == k]
        noise_count.append(int(len(sel)))
        noise_median.append(float(np.median(sel) * 1000.0) if len(sel) >= 10 else None)
    incidence = np.concatenate([m.incidence for m in measures])
    hist, _ = np.histogram(incidence, bins=np.arange(0, 91, 10))
    colours = [m.colour for m in measures if m.colour is not None]
    colour = {k: float(np.mean([c[k] for c in colours])) for k in colours[0]} if colours else None
    rooms = [_room_and_camera(s) for s in samples if len(s.measures) >= 2]
    speeds = (
        np.concatenate([x for s in samples for x in s.speeds])
        if any(s.speeds for s in samples)
        else np.zeros(0)
    )
    turns = (
        np.concatenate([x for s in samples for x in s.turns])
        if any(s.turns for s in samples)
        else np.zeros(0)
    )
    extent = {
        k: float(np.median([r["extent_m"][k] for r in rooms])) if rooms else float("nan")
        for k in ("vertical", "major", "minor")
    }
    return {
        "frames": len(measures),
        "sequences": len(samples),
        "depth": {
            "missing_fraction": missing / pixels,
            "missing_by_cause": {c: causes[c] / max(missing, 1) for c in CAUSES},
            "missing_rate_on": {k: kind_missing[k] / max(kinds[k], 1) for k in CAUSES},
            "pixel_share": {k: kinds[k] / pixels for k in CAUSES},
            "small_hole_share": sum(m.small_hole_pixels for m in measures) / max(missing, 1),
            "range_m": _quantiles(depths, (5, 25, 50, 75, 95)),
            "noise_mm_by_range": {
                "bins_m": list(cfg.depth_bins),
                "median": noise_median,
                "count": noise_count,
            },
        },
        "normals": {
            "horizontal_share": float(np.nanmean([r["horizontal_share"] for r in rooms])) if rooms else None,
            "vertical_share": float(np.nanmean([r["vertical_share"] for r in rooms])) if rooms else None,
            "incidence_deg": _quantiles(incidence, (10, 50, 90)),
            "incidence_hist": (hist / max(hist.sum(), 1)).tolist(),
            "elevation_bins_deg": list(ELEVATION_BINS),
            "elevation_hist": np.mean([r["elevation_hist"] for r in rooms], axis=0).tolist()
            if rooms
            else None,
        },
        "colour": colour,
        "clutter": {
            "depth_edge_density": sum(m.edge_pairs for m in measures)
            / max(sum(m.valid_pairs for m in measures), 1),
            "planar_share": sum(m.planar_blocks for m in measures)
            / max(sum(m.measured_blocks for m in measures), 1),
        },
        "room": {"extent_m": extent, "per_sequence": [r["extent_m"] for r in rooms]},
        "camera": {
            "height_m": _quantiles(np.concatenate([r["camera_height_m"] for r in rooms])) if rooms else None,
            "pitch_deg": _quantiles(np.concatenate([r["pitch_deg"] for r in rooms])) if rooms else None,
            "speed_m_s": _quantiles(speeds),
            "turn_deg_s": _quantiles(turns),
        },
        "config": asdict(cfg),
    }


def measure_source(
    source: FrameSource, frames: int = 30, cfg: RealismConfig | None = None
) -> dict[str, object]:
    """Figures of one recording (see the module docstring)."""
    return summarise([measure_sequence(source, frames, cfg)], cfg)


# ---------------------------------------------------------------------------------------------------
# Comparison

#: Scalar figures compared between real and synthetic data: (label, path into the figures).
SCALARS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("missing fraction", ("depth", "missing_fraction")),
    ("missing rate at depth edges", ("depth", "missing_rate_on", "edge")),
    ("missing rate at grazing angles", ("depth", "missing_rate_on", "grazing")),
    ("missing rate beyond 4 m", ("depth", "missing_rate_on", "far")),
    ("missing rate on dark colour", ("depth", "missing_rate_on", "dark")),
    ("missing rate on saturated colour", ("depth", "missing_rate_on", "saturated")),
    ("missing rate elsewhere (interior)", ("depth", "missing_rate_on", "interior")),
    ("small-hole share of missing", ("depth", "small_hole_share")),
    ("median range (m)", ("depth", "range_m", "p50")),
    ("noise at 1.0-1.5 m (mm)", ("depth", "noise_mm_by_range", "median", 1)),
    ("noise at 2.0-2.5 m (mm)", ("depth", "noise_mm_by_range", "median", 3)),
    ("noise at 3.0-4.0 m (mm)", ("depth", "noise_mm_by_range", "median", 5)),
    ("horizontal-surface share", ("normals", "horizontal_share")),
    ("vertical-surface share", ("normals", "vertical_share")),
    ("normals within 5 deg of horizontal", ("normals", "elevation_hist", 0)),
    ("normals within 5 deg of up", ("normals", "elevation_hist", -1)),
    ("median incidence (deg)", ("normals", "incidence_deg", "p50")),
    ("luminance mean", ("colour", "luminance_mean")),
    ("luminance std", ("colour", "luminance_std")),
    ("saturation mean", ("colour", "saturation_mean")),
    ("gradient energy", ("colour", "gradient_energy")),
    ("dark share", ("colour", "dark_share")),
    ("saturated share", ("colour", "saturated_share")),
    ("depth-edge density", ("clutter", "depth_edge_density")),
    ("planar share", ("clutter", "planar_share")),
    ("room vertical extent (m)", ("room", "extent_m", "vertical")),
    ("room major extent (m)", ("room", "extent_m", "major")),
    ("camera height (m)", ("camera", "height_m", "p50")),
    ("camera pitch (deg)", ("camera", "pitch_deg", "p50")),
    ("speed (m/s)", ("camera", "speed_m_s", "p50")),
    ("turn rate (deg/s)", ("camera", "turn_deg_s", "p50")),
)


def scalar(figures: dict[str, object], path: tuple) -> float | None:
    """The figure at ``path`` (keys and list indices), or None where it is missing."""
    value: object = figures
    for key in path:
        if value is None:
            return None
        try:
            value = value[key]  # type: ignore[index]
        except (KeyError, IndexError, TypeError):
            return None
    return None if value is None or not np.isfinite(value) else float(value)  # type: ignore[arg-type]


def compare(real: dict[str, dict], synthetic: dict[str, dict]) -> list[dict[str, object]]:
    """Per scalar: each real source's value, their range, each synthetic entry's value and its gap.

    gap = distance of the synthetic value outside the real [min, max], in units of the real median
    magnitude (0 inside the range): a scale-free "how far off" that ranks the differences to close.
    Rows are sorted by the gap of the first synthetic entry, largest first.
    """
    rows = []
    for label, path in SCALARS:
        values = {name: scalar(f, path) for name, f in real.items()}
        known = [v for v in values.values() if v is not None]
        row: dict[str, object] = {"figure": label, "real": values}
        if known:
            lo, hi = min(known), max(known)
            scale = max(abs(float(np.median(known))), 1e-3)
            row["real_range"] = [lo, hi]
        for name, f in synthetic.items():
            v = scalar(f, path)
            row[name] = v
            if v is not None and known:
                row[f"gap_{name}"] = (max(lo - v, 0.0) + max(v - hi, 0.0)) / scale
        rows.append(row)
    first = next(iter(synthetic), None)
    if first is not None:
        rows.sort(key=lambda r: -(r.get(f"gap_{first}") or 0.0))
    return rows
