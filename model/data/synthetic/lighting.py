"""Scene lighting: ceiling point lights per room, an ambient term and a camera colour gain.

Shading is Lambertian without shadows. To keep light from leaking through walls (there are no shadow
rays), a light only illuminates surfaces of its own room; door cells use their room a. A "relit"
variant of a scene redraws this object alone: other positions, strengths and colours of the lights,
another ambient level and white balance.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from model.data.synthetic.layout import Layout

MAX_LIGHTS_PER_ROOM = 2


@dataclass(frozen=True, eq=False)
class Lighting:
    """Lights of a scene, packed per room for the renderer.

    positions: [R x MAX_LIGHTS_PER_ROOM x 3] float32 world metres.
    intensities: [R x MAX_LIGHTS_PER_ROOM] float32 (0 for a missing light).
    colour: [3] float32 RGB of all lights (one colour temperature per scene).
    ambient: [3] float32 RGB ambient term.
    gain: [3] float32 camera white balance x exposure, applied to the shaded colour.
    falloff: metres at which a light's contribution halves (1 / (1 + (d / falloff)^2)).
    """

    positions: np.ndarray
    intensities: np.ndarray
    colour: np.ndarray
    ambient: np.ndarray
    gain: np.ndarray
    falloff: float


# Colour temperatures from warm (incandescent) to cool (daylight LED), as RGB multipliers.
_LIGHT_COLOURS = np.array(
    [[1.0, 0.86, 0.70], [1.0, 0.93, 0.84], [1.0, 1.0, 1.0], [0.90, 0.95, 1.0]], dtype=np.float32
)


def generate_lighting(layout: Layout, rng: np.random.Generator) -> Lighting:
    """One or two ceiling lights per room (two in rooms over 14 m^2 or long rooms), warm to cool."""
    rooms = len(layout.rooms)
    positions = np.zeros((rooms, MAX_LIGHTS_PER_ROOM, 3), dtype=np.float32)
    intensities = np.zeros((rooms, MAX_LIGHTS_PER_ROOM), dtype=np.float32)
    colour = _LIGHT_COLOURS[rng.integers(len(_LIGHT_COLOURS))]
    for room in layout.rooms:
        r = room.rect
        long_axis = 0 if r.width >= r.depth else 1
        count = 2 if r.area > 14.0 or max(r.width, r.depth) > 2.2 * min(r.width, r.depth) else 1
        for k in range(count):
            frac = (k + 1) / (count + 1)
            along = (frac + rng.uniform(-0.08, 0.08), 0.5 + rng.uniform(-0.15, 0.15))
            fx, fy = along if long_axis == 0 else along[::-1]
            positions[room.index, k] = (r.x0 + fx * r.width, r.y0 + fy * r.depth, layout.height - 0.3)
            intensities[room.index, k] = rng.uniform(0.8, 1.4) / np.sqrt(count)
    ambient = np.full(3, rng.uniform(0.25, 0.4), dtype=np.float32) * rng.uniform(0.95, 1.05, 3).astype(
        np.float32
    )
    gain = (rng.uniform(0.9, 1.15) * rng.uniform(0.94, 1.06, 3)).astype(np.float32)
    return Lighting(
        positions, intensities, colour.copy(), ambient.astype(np.float32), gain, float(rng.uniform(2.5, 4.0))
    )


def uniform_lighting(layout: Layout, ambient: float = 1.0) -> Lighting:
    """Ambient light only, no white balance (tests: the colour is the texture)."""
    rooms = len(layout.rooms)
    return Lighting(
        np.zeros((rooms, MAX_LIGHTS_PER_ROOM, 3), dtype=np.float32),
        np.zeros((rooms, MAX_LIGHTS_PER_ROOM), dtype=np.float32),
        np.ones(3, dtype=np.float32),
        np.full(3, ambient, dtype=np.float32),
        np.ones(3, dtype=np.float32),
        3.0,
    )
