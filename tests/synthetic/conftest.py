"""Fixtures of the synthetic-data tests: hand-built scenes with known geometry and a small generated source.

Helpers reach the tests as fixtures (conftest modules are not importable by name): ``synth`` is a
namespace with ``make_room_scene``, ``make_two_room_scene``, ``renderer`` and the image size.
"""

from __future__ import annotations

from types import SimpleNamespace

import pytest

from model.data.synthetic import SyntheticConfig, SyntheticSource
from model.data.synthetic.layout import Door, Layout, Rect, Room, single_room_layout
from model.data.synthetic.lighting import uniform_lighting
from model.data.synthetic.primitives import Part
from model.data.synthetic.raycast import Renderer, kinect_intrinsics
from model.data.synthetic.scene import Scene, scene_from_parts
from model.data.synthetic.textures import material_library

WIDTH, HEIGHT = 160, 120


def make_room_scene(
    size: tuple[float, float, float] = (4.0, 4.0, 2.6), parts: list[Part] | None = None
) -> Scene:
    """One closed room [0, w] x [0, d] x [0, h] with the given furniture, lit by ambient light only."""
    materials = material_library(0)
    layout = single_room_layout(*size, materials)
    return scene_from_parts(
        "room", layout, materials, [(p, 0) for p in parts or []], uniform_lighting(layout)
    )


def make_two_room_scene() -> Scene:
    """Rooms [0, 4] x [0, 3] and [4.12, 8] x [0, 3] (2.6 m high) joined by a door y in [1, 2], 2 m high."""
    materials = material_library(0)
    wall = materials.family("paint")[0]
    floor = materials.family("wood")[0]
    ceiling = materials.family("ceiling")[0]
    rooms = (
        Room(0, Rect(0.0, 0.0, 4.0, 3.0), "study", wall, floor, ceiling),
        Room(1, Rect(4.12, 0.0, 8.0, 3.0), "study", wall, floor, ceiling),
    )
    doors = (Door(0, 0, 1, Rect(4.0, 1.0, 4.12, 2.0), 0, 2.0),)
    layout = Layout("apartment", rooms, doors, 2.6, 0.12)
    return scene_from_parts("two_rooms", layout, materials, [], uniform_lighting(layout))


def renderer(scene: Scene, width: int = WIDTH, height: int = HEIGHT) -> Renderer:
    return Renderer(scene, kinect_intrinsics(width, height), width, height)


@pytest.fixture(scope="session")
def synth() -> SimpleNamespace:
    """Scene builders and the test image size."""
    return SimpleNamespace(
        make_room_scene=make_room_scene,
        make_two_room_scene=make_two_room_scene,
        renderer=renderer,
        width=WIDTH,
        height=HEIGHT,
    )


@pytest.fixture(scope="session")
def small_source() -> SyntheticSource:
    """A noise-free 160 x 120 source of 120 frames (scene 1 of seed 3), shared by read-only tests."""
    return SyntheticSource(
        SyntheticConfig(scene_index=1, seed=3, width=WIDTH, height=HEIGHT, frames=120, noise=False)
    )
