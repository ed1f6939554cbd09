"""A Kinect-v1-like depth (and colour) sensor model applied to ideal rendered frames.

The constants are fitted to real recordings with ``placerec dataset realism`` (model/data/realism.py;
experiments/data_realism/ has the before/after figures): TUM fr1/fr3 and the 3DMatch lounge.

Depth, in this order:

1. axial noise sigma(z) (iid_noise x a per-pixel normal + correlated_noise x a smooth normal field of
   ~8 px correlation) with sigma(z) = a + b (z - 0.4)^2 metres, the form of Nguyen, Izadi & Lovell
   (3DIMPVT 2012); a = 0.9 mm, b = 1.25 mm/m^2 make the measured plane-fit noise match TUM's (their
   1.2 / 1.9 mm, all per-pixel, gave 20-60 % more than the real sequences at every range). The smooth
   part stands for block matching, which correlates a structured-light sensor's errors over its
   matching window: it tilts small planes as real depth does (per-pixel noise alone left 2-3 times
   more wall normals within 5 degrees of horizontal than TUM shows);
2. disparity quantisation: a structured-light sensor measures disparity d = f b / z in 1/8 pixel steps,
   so the depth step grows as z^2 / (8 f b) (3 mm at 1 m, 46 mm at 4 m with f b = 580 px x 7.5 cm);
3. millimetre integers (uint16, depth_scale 1000), with 0 meaning "no measurement" for:
   - depths outside [min_range, max_range] (0.4 m to 7 m by default),
   - grazing incidence: the dropout probability ramps from 0 at 70 degrees to 1 at 80 degrees (drawn
     from a smooth field, so grazing surfaces lose patches),
   - the projector's shadow: left of every near edge, a band of f b (1/z_near - 1/z_far) pixels of the
     far surface (times edge_dropout) sees no pattern (contiguous bands, as in real frames, not the
     per-pixel coin flips that made a fifth of the synthetic holes single pixels),
   - a border band of the image (registered Kinect depth has none at its left edge and a few pixels
     at the others),
   - blobs: a smooth random field (correlation ``blob_scale`` pixels) cut at ``blob_dropout``, and the
     same kind of field cut by a rate that rises on dark (IR-absorbing) and on near-white (specular,
     saturated) surfaces of the rendered colour: real holes are regions, not pixels,
   - rare isolated pixels and a few small round holes per frame.

Colour gets Gaussian read noise, a per-frame exposure change, a little desaturation, contrast and
vignetting (real Kinect RGB is greyer and darker towards its corners than the textures).

Random numbers: each frame draws its few parameters (hole positions, exposure, offsets) from its own
generator; the per-pixel normals and uniforms are windows at random offsets into a pool drawn once per
(seed, image size). That keeps the model at a few milliseconds per frame and deterministic per
seed and frame index; windows of different frames overlap at different offsets, so their noise is not
visibly correlated.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np
from scipy.special import ndtr, ndtri


@dataclass(frozen=True)
class DepthNoiseConfig:
    """Parameters of the sensor model (metres, degrees, probabilities; pixel sizes at 320 pixels wide)."""

    min_range: float = 0.4
    max_range: float = 7.0
    sigma_base: float = 0.0009
    sigma_quadratic: float = 0.00125
    # The axial noise is iid_noise x a per-pixel normal + correlated_noise x a smooth normal field
    # (correlation correlated_scale pixels at 320 wide), both times sigma(z).
    iid_noise: float = 0.85
    correlated_noise: float = 1.6
    correlated_scale: float = 8.0
    focal_baseline: float = 580.0 * 0.075  # at 640 pixels wide
    disparity_steps: float = 8.0
    grazing_start: float = 70.0
    grazing_end: float = 80.0
    edge_jump: float = 0.04
    edge_dropout: float = 0.25  # share of the projector shadow's width that is lost (0: no shadows)
    pixel_dropout: float = 0.0003
    holes_per_frame: float = 2.0
    hole_radius: tuple[float, float] = (1.5, 5.0)
    border: tuple[float, float, float, float] = (6.0, 3.0, 3.0, 3.0)  # left, top, right, bottom pixels
    blob_dropout: float = 0.08
    blob_scale: float = 10.0
    dark_level: float = 0.12  # rendered luminance below which depth goes missing at dark_dropout
    dark_dropout: float = 0.35
    bright_level: float = 0.96  # brightest channel above which depth goes missing at bright_dropout
    bright_dropout: float = 0.2
    color_sigma: float = 2.0 / 255.0
    exposure_jitter: float = 0.03
    color_saturation: float = 0.5  # 1 keeps the rendered saturation
    color_contrast: float = 1.4  # about the frame's mean
    vignetting: float = 0.2  # brightness loss in the image corners

    def sigma(self, z: np.ndarray) -> np.ndarray:
        """Axial standard deviation (metres) at depth z (metres)."""
        return self.sigma_base + self.sigma_quadratic * (z - 0.4) ** 2


@dataclass(frozen=True, eq=False)
class NoisePool:
    """Per-pixel random numbers shared by the frames of a source: normals and uniforms, float32 [K]."""

    normal: np.ndarray
    uniform: np.ndarray


@lru_cache(maxsize=8)
def noise_pool(seed: int, pixels: int) -> NoisePool:
    """A pool large enough for one frame's depth (1x) and colour (3x) noise at many offsets."""
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0x5E45]))
    return NoisePool(
        rng.standard_normal(8 * pixels, dtype=np.float32), rng.random(4 * pixels, dtype=np.float32)
    )


def _window(pool: np.ndarray, size: int, rng: np.random.Generator) -> np.ndarray:
    start = int(rng.integers(0, len(pool) - size + 1))
    return pool[start : start + size]


def ideal_depth_mm(depth: np.ndarray) -> np.ndarray:
    """Noise-free depth [H x W] metres -> uint16 millimetres (0 where there is no surface)."""
    return np.clip(np.rint(depth * 1000.0), 0, 65534).astype(np.uint16)


def noisy_depth_mm(
    depth: np.ndarray,
    cos_incidence: np.ndarray,
    rng: np.random.Generator,
    pool: NoisePool,
    cfg: DepthNoiseConfig,
    color: np.ndarray | None = None,
) -> np.ndarray:
    """Depth [H x W] metres and |cos incidence| [H x W] -> uint16 millimetres with sensor noise and holes.

    color: the rendered colour [H x W x 3] in [0, 1]; without it no depth is lost for dark or bright
    surfaces.
    """
    h, w = depth.shape
    n = h * w
    z = depth.reshape(-1)
    noise = _window(pool.normal, n, rng)
    if cfg.correlated_noise > 0:
        # Block matching correlates a structured-light sensor's errors over its matching window: part
        # of the noise is a smooth field, which tilts small planes as real depth does.
        smooth = _smooth_normal(h, w, rng, pool, cfg.correlated_scale).reshape(-1)
        noise = noise * np.float32(cfg.iid_noise) + smooth * np.float32(cfg.correlated_noise)
    noisy = z + cfg.sigma(z) * noise
    # Quantise in disparity, the quantity the sensor measures.
    with np.errstate(divide="ignore"):
        disparity = np.rint(
            np.float32(cfg.focal_baseline * cfg.disparity_steps) / np.maximum(noisy, np.float32(1e-3))
        )
        measured = np.float32(cfg.focal_baseline * cfg.disparity_steps) / np.maximum(
            disparity, np.float32(1.0)
        )
    uniform = _window(pool.uniform, n, rng)
    cos0, cos1 = math.cos(math.radians(cfg.grazing_start)), math.cos(math.radians(cfg.grazing_end))
    # A smooth draw: a grazing surface loses patches, not every other pixel. Only pixels past
    # grazing_start can lose depth, so the field becomes uniform (ndtr) there alone.
    ramp = (np.float32(cos0) - cos_incidence.reshape(-1)) * np.float32(1.0 / (cos0 - cos1))
    field = _smooth_normal(h, w, rng, pool, cfg.blob_scale).reshape(-1)
    grazing = np.zeros(n, dtype=bool)
    steep = np.flatnonzero(ramp > 0)
    grazing[steep] = ndtr(field[steep]) < ramp[steep]
    invalid = (z < cfg.min_range) | (z > cfg.max_range) | grazing | (uniform > 1.0 - cfg.pixel_dropout)
    invalid = invalid.reshape(h, w)
    if cfg.edge_dropout > 0:
        invalid |= _projector_shadow(depth, cfg)
    _border(invalid, rng, cfg)
    # A smooth normal field below the normal quantile of a rate is a smooth uniform field below the rate.
    if cfg.blob_dropout > 0:
        invalid |= _smooth_normal(h, w, rng, pool, cfg.blob_scale) < ndtri(cfg.blob_dropout)
    if color is not None and (cfg.dark_dropout > 0 or cfg.bright_dropout > 0):
        planar = _planar(color)
        luminance = 0.299 * planar[0] + 0.587 * planar[1] + 0.114 * planar[2]
        below = np.full((h, w), -np.inf, dtype=np.float32)
        below[luminance < cfg.dark_level] = ndtri(cfg.dark_dropout)
        bright = planar.max(axis=0) > cfg.bright_level
        below[bright] = np.maximum(below[bright], ndtri(cfg.bright_dropout))
        invalid |= _smooth_normal(h, w, rng, pool, cfg.blob_scale) < below
    _punch_holes(invalid, rng, cfg)
    out = np.clip(np.rint(measured * np.float32(1000.0)), 0, 65534).astype(np.uint16).reshape(h, w)
    out[invalid] = 0
    return out


def _projector_shadow(depth: np.ndarray, cfg: DepthNoiseConfig) -> np.ndarray:
    """[H x W] bool: the far surface left of each near edge, over edge_dropout x f b (1/z_near - 1/z_far)
    pixels (the projector sits beside the IR camera, so the pattern never reaches that band)."""
    h, w = depth.shape
    left, right = depth[:, :-1], depth[:, 1:]
    jump = (right > 0) & (left > right * np.float32(1.0 + cfg.edge_jump))  # near object starts at x+1
    focal_baseline = cfg.focal_baseline * w / 640.0
    with np.errstate(divide="ignore"):
        width = np.where(
            jump,
            cfg.edge_dropout
            * focal_baseline
            * (1.0 / np.maximum(right, 1e-3) - 1.0 / np.maximum(left, 1e-3)),
            0.0,
        ).astype(np.float32)
    shadow = np.zeros((h, w), dtype=bool)
    if not jump.any():
        return shadow
    # A band started at the edge between x and x+1 covers x, x-1, ...: pixel x-k when width > k + 1/2.
    for k in range(max(0, int(math.floor(float(width.max()) - 0.5)) + 1)):
        shadow[:, : w - 1 - k] |= width[:, k:] >= k + 0.5
    return shadow


def _border(invalid: np.ndarray, rng: np.random.Generator, cfg: DepthNoiseConfig) -> None:
    """The image border without depth (in place), each side's width jittered by up to a pixel."""
    h, w = invalid.shape
    scale = w / 320.0
    left, top, right, bottom = (max(0, int(round((b + rng.uniform(-1, 1)) * scale))) for b in cfg.border)
    invalid[:, :left] = True
    invalid[:top] = True
    if right:
        invalid[:, w - right :] = True
    if bottom:
        invalid[h - bottom :] = True


def _smooth_normal(h: int, w: int, rng: np.random.Generator, pool: NoisePool, scale: float) -> np.ndarray:
    """[H x W] float32 zero-mean, unit-std values that vary smoothly over ~scale pixels (at 320 wide)."""
    cell = max(scale * w / 320.0, 1.0)
    gh, gw = int(math.ceil(h / cell)) + 2, int(math.ceil(w / cell)) + 2
    coarse = _window(pool.normal, gh * gw, rng).reshape(gh, gw)
    field = cv2.resize(coarse, (int(gw * cell), int(gh * cell)), interpolation=cv2.INTER_CUBIC)
    oy, ox = int(rng.integers(0, max(1, int(cell)))), int(rng.integers(0, max(1, int(cell))))
    field = field[oy : oy + h, ox : ox + w]
    return ((field - field.mean()) / max(float(field.std()), 1e-6)).astype(np.float32)


def _punch_holes(invalid: np.ndarray, rng: np.random.Generator, cfg: DepthNoiseConfig) -> None:
    """A Poisson number of small round holes (in place), radii scaled with the image width."""
    h, w = invalid.shape
    scale = w / 320.0
    for _ in range(int(rng.poisson(cfg.holes_per_frame))):
        cy, cx = rng.uniform(0, h), rng.uniform(0, w)
        r = rng.uniform(*cfg.hole_radius) * scale
        r0, r1 = max(0, int(cy - r)), min(h, int(cy + r) + 1)
        c0, c1 = max(0, int(cx - r)), min(w, int(cx + r) + 1)
        yy, xx = np.ogrid[r0:r1, c0:c1]
        invalid[r0:r1, c0:c1] |= (yy - cy) ** 2 + (xx - cx) ** 2 <= r * r


def _planar(color: np.ndarray) -> np.ndarray:
    """[H x W x 3] -> [3 x H x W] (a view when the image is a view of planar memory, as renders are)."""
    return color.transpose(2, 0, 1)


def _interleave(planar: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(planar.transpose(1, 2, 0))


def ideal_color(color: np.ndarray) -> np.ndarray:
    """Colour [H x W x 3] float in [0, 1] -> uint8 [H x W x 3]."""
    planar = _planar(color) * np.float32(255.0) + np.float32(0.5)
    return _interleave(np.clip(planar, 0.0, 255.0).astype(np.uint8))


def noisy_color(
    color: np.ndarray, rng: np.random.Generator, pool: NoisePool, cfg: DepthNoiseConfig
) -> np.ndarray:
    """Colour [H x W x 3] float in [0, 1] -> uint8 [H x W x 3] with read noise, a per-frame exposure change,
    desaturation, contrast and vignetting."""
    planar = _planar(color)
    h, w = planar.shape[1:]
    grey = 0.299 * planar[0] + 0.587 * planar[1] + 0.114 * planar[2]
    mean = np.float32(grey.mean())
    # Desaturate towards the grey value, then stretch about the frame mean.
    tone = grey + np.float32(cfg.color_saturation) * (planar - grey)
    tone = mean + np.float32(cfg.color_contrast) * (tone - mean)
    if cfg.vignetting > 0:
        yy = (np.arange(h, dtype=np.float32) - (h - 1) / 2) / (h / 2)
        xx = (np.arange(w, dtype=np.float32) - (w - 1) / 2) / (w / 2)
        r2 = (yy[:, None] ** 2 + xx[None, :] ** 2) / 2.0
        tone *= np.float32(1.0) - np.float32(cfg.vignetting) * r2
    exposure = np.float32(255.0 * (1.0 + rng.uniform(-cfg.exposure_jitter, cfg.exposure_jitter)))
    out = _window(pool.normal, color.size, rng).reshape(planar.shape) * np.float32(255.0 * cfg.color_sigma)
    out += tone * exposure
    out += np.float32(0.5)
    return _interleave(np.clip(out, 0.0, 255.0, out=out).astype(np.uint8))
