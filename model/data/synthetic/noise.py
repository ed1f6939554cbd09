"""A Kinect-v1-like depth (and colour) sensor model applied to ideal rendered frames.

Depth, in this order:

1. axial noise, Gaussian with sigma(z) = a + b (z - 0.4)^2 metres (Nguyen, Izadi & Lovell, 3DIMPVT
   2012: a = 1.2 mm, b = 1.9 mm/m^2), so sigma grows with the square of the depth;
2. disparity quantisation: a structured-light sensor measures disparity d = f b / z in 1/8 pixel steps,
   so the depth step grows as z^2 / (8 f b) (3 mm at 1 m, 46 mm at 4 m with f b = 580 px x 7.5 cm);
3. millimetre integers (uint16, depth_scale 1000), with 0 meaning "no measurement" for:
   - depths outside [min_range, max_range] (0.4 m to 7 m by default),
   - grazing incidence: the dropout probability ramps from 0 at 70 degrees to 1 at 80 degrees,
   - the far side of depth discontinuities (the projector's shadow, left-right along the baseline),
   - isolated pixels and a few small round holes per frame.

Colour gets Gaussian read noise and a small per-frame exposure change.

Random numbers: each frame draws its few parameters (hole positions, exposure, offsets) from its own
generator; the per-pixel normals and uniforms are windows at random offsets into a pool drawn once per
(seed, image size). That keeps the model at a couple of milliseconds per frame and deterministic per
seed and frame index; windows of different frames overlap at different offsets, so their noise is not
visibly correlated.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np


@dataclass(frozen=True)
class DepthNoiseConfig:
    """Parameters of the sensor model (metres, degrees, probabilities; pixel sizes at 320 pixels wide)."""

    min_range: float = 0.4
    max_range: float = 7.0
    sigma_base: float = 0.0012
    sigma_quadratic: float = 0.0019
    focal_baseline: float = 580.0 * 0.075
    disparity_steps: float = 8.0
    grazing_start: float = 70.0
    grazing_end: float = 80.0
    edge_jump: float = 0.04
    edge_dropout: float = 0.6
    pixel_dropout: float = 0.002
    holes_per_frame: float = 2.0
    hole_radius: tuple[float, float] = (1.5, 5.0)
    color_sigma: float = 2.0 / 255.0
    exposure_jitter: float = 0.03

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
) -> np.ndarray:
    """Depth [H x W] metres and |cos incidence| [H x W] -> uint16 millimetres with sensor noise and holes."""
    h, w = depth.shape
    n = h * w
    z = depth.reshape(-1)
    noisy = z + cfg.sigma(z) * _window(pool.normal, n, rng)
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
    grazing = uniform < (np.float32(cos0) - cos_incidence.reshape(-1)) * np.float32(1.0 / (cos0 - cos1))
    invalid = (z < cfg.min_range) | (z > cfg.max_range) | grazing | (uniform > 1.0 - cfg.pixel_dropout)
    invalid = invalid.reshape(h, w)
    # Shadows beside depth jumps: the farther of two horizontal neighbours loses its measurement.
    left, right = depth[:, :-1], depth[:, 1:]
    jump = np.abs(right - left) > np.float32(cfg.edge_jump) * np.minimum(left, right)
    coin = _window(pool.uniform, n, rng).reshape(h, w)[:, 1:] < cfg.edge_dropout
    jump &= coin
    invalid[:, 1:] |= jump & (right > left)
    invalid[:, :-1] |= jump & (right < left)
    _punch_holes(invalid, rng, cfg)
    out = np.clip(np.rint(measured * np.float32(1000.0)), 0, 65534).astype(np.uint16).reshape(h, w)
    out[invalid] = 0
    return out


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
    """Colour [H x W x 3] float in [0, 1] -> uint8 [H x W x 3] with read noise and a per-frame exposure change."""
    planar = _planar(color)
    exposure = np.float32(255.0 * (1.0 + rng.uniform(-cfg.exposure_jitter, cfg.exposure_jitter)))
    out = _window(pool.normal, color.size, rng).reshape(planar.shape) * np.float32(255.0 * cfg.color_sigma)
    out += planar * exposure
    out += np.float32(0.5)
    return _interleave(np.clip(out, 0.0, 255.0, out=out).astype(np.uint8))
