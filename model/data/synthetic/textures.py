"""Procedural, seamlessly tiling surface textures (tiles, wood planks, wallpaper, brick, carpet, ...).

Every material is a [T x T x 3] uint8 image that repeats every ``scale`` metres on the surface, stored
with MIP_LEVELS pre-blurred copies (same size, wrapped box blur) so distant surfaces are shaded with
the average colour of the texels a pixel covers instead of aliasing into moire. All levels of all
materials live in one flat atlas so the renderer fetches every pixel's colour with a single np.take.

The library is a function of the seed only, never of a scene: every scene of a run draws its walls,
floors and furniture from the same materials, which is what makes scenes look alike (hard negatives).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from functools import cached_property, lru_cache

import numpy as np
from scipy.ndimage import uniform_filter

# A power of two, so texel coordinates wrap with a bit mask.
TEXTURE_SIZE = 128
MIP_LEVELS = 4

# Material families; rooms ask for a family, furniture builders for another.
WALL_FAMILIES = ("paint", "wallpaper", "brick", "panel")
FLOOR_FAMILIES = ("wood", "tile", "carpet", "concrete")
FURNITURE_FAMILIES = ("wood", "fabric", "metal", "plastic", "books", "screen", "plant", "glass")


@dataclass(frozen=True)
class Material:
    """One surface appearance: name (kind + index), family (see *_FAMILIES), scale metres per repeat."""

    name: str
    family: str
    scale: float


@dataclass(frozen=True, eq=False)
class MaterialLibrary:
    """All materials of a seed.

    materials: M materials; material m, level l, texel (v, u) is atlas[((m * L + l) * T + v) * T + u].
    atlas: [M * MIP_LEVELS * T * T x 3] uint8.
    atlas_planar: [3 x M * MIP_LEVELS * T * T] uint8, the same texels channel by channel (the renderer
        shades channel-planar images, where per-channel arrays are contiguous).
    texels_per_metre: [M] float32, T / scale.
    """

    materials: tuple[Material, ...]
    atlas: np.ndarray
    texels_per_metre: np.ndarray

    @cached_property
    def atlas_planar(self) -> np.ndarray:
        return np.ascontiguousarray(self.atlas.T)

    def family(self, family: str) -> list[int]:
        """Ids of the materials of one family (in library order)."""
        return [i for i, m in enumerate(self.materials) if m.family == family]

    def texture(self, material: int, level: int = 0) -> np.ndarray:
        """The [T x T x 3] uint8 image of one material at one blur level (for inspection and tests)."""
        t = TEXTURE_SIZE
        start = (material * MIP_LEVELS + level) * t * t
        return self.atlas[start : start + t * t].reshape(t, t, 3)


# ---------------------------------------------------------------------------------------------------
# Building blocks: periodic noise and colour helpers. All images are float32 [T x T (x 3)] in [0, 1].


def periodic_noise(
    rng: np.random.Generator, beta: float = 1.5, stretch: tuple[float, float] = (1.0, 1.0)
) -> np.ndarray:
    """Zero-mean, unit-std noise [T x T] float32 with a 1/f^beta spectrum that tiles seamlessly.

    Filtering white noise in the Fourier domain is periodic by construction. stretch (along v, along u)
    > 1 makes the noise vary faster along that axis (wood grain, brushed metal: stretch the other one).
    """
    t = TEXTURE_SIZE
    freq = np.fft.fftfreq(t)
    fv, fu = np.meshgrid(freq * stretch[0], freq * stretch[1], indexing="ij")
    radius = np.sqrt(fv * fv + fu * fu)
    radius[0, 0] = np.inf
    spectrum = np.fft.fft2(rng.standard_normal((t, t))) / radius**beta
    noise = np.real(np.fft.ifft2(spectrum))
    noise -= noise.mean()
    return (noise / (noise.std() + 1e-12)).astype(np.float32)


def _rgb(colour: np.ndarray, shape: tuple[int, int] = (TEXTURE_SIZE, TEXTURE_SIZE)) -> np.ndarray:
    return np.broadcast_to(np.asarray(colour, dtype=np.float32), (*shape, 3)).copy()


def _jitter(rng: np.random.Generator, colour: np.ndarray, amount: float) -> np.ndarray:
    """A colour [3] varied in brightness and a little in hue, clipped to [0, 1]."""
    c = np.asarray(colour, dtype=np.float32) * (1.0 + amount * rng.uniform(-1, 1))
    return np.clip(c + 0.3 * amount * rng.uniform(-1, 1, 3), 0.0, 1.0).astype(np.float32)


def _luminance_noise(image: np.ndarray, noise: np.ndarray, amount: float) -> np.ndarray:
    return image * (1.0 + amount * noise[..., None])


def _grid_index(cells: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Per texel: (row cell, column cell, position in cell along v, along u in [0, 1))."""
    t = TEXTURE_SIZE
    coord = (np.arange(t) + 0.5) * cells / t
    cell = np.floor(coord).astype(np.int64)
    frac = coord - cell
    return cell[:, None], cell[None, :], frac[:, None], frac[None, :]


# ---------------------------------------------------------------------------------------------------
# Pattern generators: (rng, base colour [3]) -> image. Each is periodic over the texture.


def plain(rng: np.random.Generator, base: np.ndarray, amount: float = 0.04) -> np.ndarray:
    """Paint or plastic: a flat colour with faint low-frequency blotches."""
    return _luminance_noise(_rgb(base), periodic_noise(rng, 2.0), amount)


def tiles(rng: np.random.Generator, base: np.ndarray, cells: int = 4, grout: float = 0.06) -> np.ndarray:
    """Square floor or wall tiles with per-tile tone, a little speckle and grout lines."""
    rows, cols, fv, fu = _grid_index(cells)
    tone = rng.uniform(-0.06, 0.06, (cells, cells)).astype(np.float32)
    image = _rgb(base) * (1.0 + tone[rows, cols])[..., None]
    image = _luminance_noise(image, periodic_noise(rng, 0.8), 0.03)
    line = (np.minimum(fv, 1 - fv) < grout / 2) | (np.minimum(fu, 1 - fu) < grout / 2)
    grout_colour = (
        np.clip(np.asarray(base) * rng.uniform(0.45, 0.7), 0, 1) if rng.random() < 0.5 else np.full(3, 0.85)
    )
    image[line] = grout_colour
    return image


def checker(rng: np.random.Generator, base: np.ndarray, cells: int = 4) -> np.ndarray:
    """Two-tone checkerboard tiles (the other tone is a contrasting shade of the base)."""
    rows, cols, _, _ = _grid_index(cells)
    other = np.clip(1.0 - np.asarray(base) * rng.uniform(0.6, 1.0), 0.05, 0.95)
    image = np.where(((rows + cols) % 2 == 0)[..., None], _rgb(base), _rgb(other))
    return _luminance_noise(image, periodic_noise(rng, 1.0), 0.03)


def planks(rng: np.random.Generator, base: np.ndarray, count: int = 6) -> np.ndarray:
    """Wood planks running along u: per-plank tone, grain stretched along u, staggered end joints."""
    t = TEXTURE_SIZE
    rows, _, fv, _ = _grid_index(count)
    rows = np.broadcast_to(rows, (t, t))
    tone = rng.uniform(-0.12, 0.12, count).astype(np.float32)
    grain = periodic_noise(rng, 1.2, stretch=(6.0, 0.5))
    image = _rgb(base) * (1.0 + tone[rows] + 0.10 * grain)[..., None]
    joints = rng.integers(0, t, count)
    u = np.arange(t)[None, :]
    gap = (np.minimum(fv, 1 - fv) < 0.04) | (np.abs(u - joints[rows]) < 1)
    image[np.broadcast_to(gap, (t, t))] *= 0.55
    return image


def stripes(rng: np.random.Generator, base: np.ndarray, count: int = 8) -> np.ndarray:
    """Wallpaper with vertical stripes (along v), two tones of the base colour."""
    t = TEXTURE_SIZE
    u = (np.arange(t) + 0.5) / t
    duty = rng.uniform(0.3, 0.6)
    band = ((u * count) % 1.0 < duty)[None, :]
    other = np.clip(np.asarray(base) * rng.uniform(0.75, 0.9), 0, 1)
    image = np.where(np.broadcast_to(band, (t, t))[..., None], _rgb(base), _rgb(other))
    return _luminance_noise(image, periodic_noise(rng, 1.5), 0.02)


def dots(rng: np.random.Generator, base: np.ndarray, count: int = 6) -> np.ndarray:
    """Wallpaper with a staggered dot (or diamond) motif."""
    rows, cols, fv, fu = _grid_index(count)
    shift = (rows % 2) * 0.5
    du = (fu + shift) % 1.0 - 0.5
    dv = fv - 0.5
    diamond = rng.random() < 0.5
    dist = (np.abs(du) + np.abs(dv)) if diamond else np.sqrt(du * du + dv * dv)
    motif = dist < rng.uniform(0.15, 0.3)
    accent = _jitter(rng, rng.uniform(0.2, 0.9, 3), 0.1)
    image = np.where(
        np.broadcast_to(motif, (TEXTURE_SIZE, TEXTURE_SIZE))[..., None], _rgb(accent), _rgb(base)
    )
    return _luminance_noise(image, periodic_noise(rng, 1.5), 0.02)


def brick(rng: np.random.Generator, base: np.ndarray, rows_count: int = 8) -> np.ndarray:
    """Running-bond brick: rows offset by half a brick, per-brick tone, light mortar."""
    t = TEXTURE_SIZE
    cols_count = rows_count // 2
    coord_v = (np.arange(t) + 0.5) * rows_count / t
    row = np.floor(coord_v).astype(np.int64)[:, None]
    fv = (coord_v % 1.0)[:, None]
    coord_u = (np.arange(t)[None, :] + 0.5) * cols_count / t + 0.5 * (row % 2)
    col = np.floor(coord_u).astype(np.int64) % cols_count
    fu = coord_u % 1.0
    tone = rng.uniform(-0.15, 0.15, (rows_count, cols_count)).astype(np.float32)
    image = _rgb(base) * (1.0 + tone[np.broadcast_to(row, (t, t)), col])[..., None]
    image = _luminance_noise(image, periodic_noise(rng, 0.7), 0.06)
    mortar = np.broadcast_to((fv < 0.08), (t, t)) | (fu < 0.04)
    image[mortar] = np.full(3, rng.uniform(0.6, 0.8))
    return image


def carpet(rng: np.random.Generator, base: np.ndarray) -> np.ndarray:
    """Carpet or fabric: fine speckle over a soft mottling."""
    noise = 0.6 * periodic_noise(rng, 0.3) + 0.4 * periodic_noise(rng, 1.5)
    return _luminance_noise(_rgb(base), noise, 0.12)


def weave(rng: np.random.Generator, base: np.ndarray, count: int = 32) -> np.ndarray:
    """Upholstery: a fine over-under weave."""
    t = TEXTURE_SIZE
    phase = 2 * np.pi * (np.arange(t) + 0.5) * count / t
    pattern = np.sin(phase)[:, None] * np.sin(phase)[None, :]
    return _luminance_noise(_rgb(base), 0.7 * pattern + 0.3 * periodic_noise(rng, 0.5), 0.08)


def brushed(rng: np.random.Generator, base: np.ndarray) -> np.ndarray:
    """Brushed metal: streaks along u."""
    return _luminance_noise(_rgb(base), periodic_noise(rng, 0.8, stretch=(4.0, 0.25)), 0.08)


def concrete(rng: np.random.Generator, base: np.ndarray) -> np.ndarray:
    """Concrete or plaster: mottled grey with pores."""
    image = _luminance_noise(_rgb(base), periodic_noise(rng, 1.3), 0.09)
    pores = periodic_noise(rng, 0.2) > 2.6
    image[pores] *= 0.7
    return image


def book_spines(rng: np.random.Generator, base: np.ndarray) -> np.ndarray:
    """Rows of book spines (for shelf contents): random widths and colours along u."""
    t = TEXTURE_SIZE
    image = np.empty((t, t, 3), dtype=np.float32)
    u = 0
    while u < t:
        width = int(rng.integers(3, 10))
        image[:, u : u + width] = _jitter(rng, rng.uniform(0.1, 0.9, 3), 0.2)
        u += width
    image[:, -1] = image[:, 0]
    return _luminance_noise(image, periodic_noise(rng, 1.0), 0.05) * (0.7 + 0.3 * base.mean())


def screen(rng: np.random.Generator, base: np.ndarray) -> np.ndarray:
    """A dark screen with a faint reflection gradient."""
    t = TEXTURE_SIZE
    gradient = np.linspace(0.0, 1.0, t, dtype=np.float32)[:, None] + np.linspace(0.0, 0.5, t)[None, :]
    return _rgb(base) * (0.8 + 0.4 * gradient)[..., None]


def foliage(rng: np.random.Generator, base: np.ndarray) -> np.ndarray:
    """Leaves: strong green mottling."""
    noise = periodic_noise(rng, 0.9)
    return _luminance_noise(_rgb(base), noise, 0.35)


# ---------------------------------------------------------------------------------------------------
# The library.

Generator = Callable[[np.random.Generator, np.ndarray], np.ndarray]

# (family, generator, base colour range low, high, scale range metres, how many per library)
_RECIPES: tuple[
    tuple[str, Generator, tuple[float, ...], tuple[float, ...], tuple[float, float], int], ...
] = (
    ("paint", plain, (0.70, 0.68, 0.62), (0.97, 0.96, 0.94), (1.5, 3.0), 5),
    ("paint", plain, (0.45, 0.55, 0.60), (0.85, 0.90, 0.92), (1.5, 3.0), 3),
    ("wallpaper", stripes, (0.55, 0.50, 0.45), (0.95, 0.92, 0.88), (0.6, 1.2), 2),
    ("wallpaper", dots, (0.60, 0.60, 0.55), (0.95, 0.95, 0.90), (0.4, 0.9), 2),
    ("brick", brick, (0.55, 0.25, 0.18), (0.80, 0.45, 0.35), (0.8, 1.4), 1),
    ("brick", brick, (0.75, 0.72, 0.68), (0.92, 0.90, 0.88), (0.8, 1.4), 1),
    ("panel", planks, (0.55, 0.40, 0.25), (0.80, 0.65, 0.45), (1.2, 2.0), 1),
    ("ceiling", plain, (0.88, 0.88, 0.86), (0.98, 0.98, 0.97), (2.0, 3.0), 2),
    ("ceiling", tiles, (0.82, 0.82, 0.80), (0.95, 0.95, 0.93), (1.2, 2.4), 2),
    ("wood", planks, (0.45, 0.28, 0.14), (0.80, 0.62, 0.42), (1.0, 2.0), 4),
    ("tile", tiles, (0.55, 0.55, 0.55), (0.95, 0.93, 0.90), (0.8, 2.4), 3),
    ("tile", checker, (0.70, 0.70, 0.70), (0.95, 0.95, 0.95), (1.2, 2.4), 1),
    ("carpet", carpet, (0.25, 0.25, 0.30), (0.65, 0.60, 0.55), (0.8, 1.6), 3),
    ("concrete", concrete, (0.45, 0.45, 0.45), (0.70, 0.70, 0.68), (1.5, 3.0), 2),
    ("wood", planks, (0.35, 0.20, 0.10), (0.85, 0.70, 0.50), (0.6, 1.2), 5),
    ("fabric", weave, (0.15, 0.15, 0.20), (0.85, 0.75, 0.70), (0.3, 0.6), 4),
    ("fabric", carpet, (0.20, 0.20, 0.25), (0.80, 0.50, 0.40), (0.4, 0.8), 3),
    ("metal", brushed, (0.45, 0.45, 0.48), (0.80, 0.80, 0.82), (0.4, 0.8), 2),
    ("plastic", plain, (0.05, 0.05, 0.05), (0.95, 0.95, 0.95), (0.5, 1.0), 5),
    ("plastic", plain, (0.20, 0.10, 0.10), (0.90, 0.60, 0.30), (0.5, 1.0), 2),
    ("books", book_spines, (0.5, 0.5, 0.5), (1.0, 1.0, 1.0), (0.5, 0.9), 2),
    ("screen", screen, (0.03, 0.03, 0.05), (0.08, 0.08, 0.12), (0.6, 1.0), 1),
    ("plant", foliage, (0.10, 0.30, 0.08), (0.30, 0.55, 0.20), (0.2, 0.4), 2),
    ("glass", plain, (0.70, 0.80, 0.88), (0.85, 0.92, 0.98), (1.0, 2.0), 1),
)


def _mip_levels(image: np.ndarray) -> np.ndarray:
    """[T x T x 3] float32 -> [MIP_LEVELS x T x T x 3] uint8, level l blurred over 2^l texels (wrapped)."""
    levels = [image]
    for level in range(1, MIP_LEVELS):
        size = 2**level + 1
        levels.append(uniform_filter(image, size=(size, size, 1), mode="wrap"))
    return np.clip(np.stack(levels) * 255.0 + 0.5, 0, 255).astype(np.uint8)


@lru_cache(maxsize=4)
def material_library(seed: int) -> MaterialLibrary:
    """The materials of a run (cached: building them takes ~0.1 s and every scene of the seed shares them)."""
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0x7E47]))
    materials: list[Material] = []
    images: list[np.ndarray] = []
    for family, generator, low, high, scale, count in _RECIPES:
        for _ in range(count):
            base = rng.uniform(low, high).astype(np.float32)
            images.append(_mip_levels(np.clip(generator(rng, base), 0.0, 1.0)))
            size = float(rng.uniform(*scale))
            materials.append(Material(f"{family}_{len(materials):02d}", family, size))
    atlas = np.ascontiguousarray(np.stack(images).reshape(-1, 3))
    texels = np.array([TEXTURE_SIZE / m.scale for m in materials], dtype=np.float32)
    return MaterialLibrary(tuple(materials), atlas, texels)
