"""Generated floor plans and scenes: rooms that do not overlap, doors between neighbours, one connected
plan, furniture inside its room; and a synthetic frame through the real preprocessing."""

from __future__ import annotations

import numpy as np
import pytest

from model.data.synthetic import SyntheticConfig, SyntheticSource, build_scene
from model.data.synthetic.primitives import move_part, part_footprint
from model.geometry.preprocess import preprocess_frame


@pytest.mark.parametrize(("seed", "index"), [(0, 0), (0, 3), (1, 5), (2, 7), (4, 2)])
def test_generated_plans_are_valid(seed: int, index: int) -> None:
    scene = build_scene(seed, index)
    layout = scene.layout
    rooms = [r.rect for r in layout.rooms]
    assert len(rooms) >= 3 and layout.height >= 2.5
    for i, a in enumerate(rooms):
        assert min(a.width, a.depth) >= 1.6 and a.area >= 6.0  # corridors are ~1.7 m wide
        for b in rooms[i + 1 :]:  # interiors are disjoint (walls between them)
            assert min(a.x1, b.x1) - max(a.x0, b.x0) <= 0 or min(a.y1, b.y1) - max(a.y0, b.y0) <= 0
    linked = {0}
    for _ in layout.rooms:
        for door in layout.doors:
            if door.room_a in linked or door.room_b in linked:
                linked |= {door.room_a, door.room_b}
    assert linked == set(range(len(rooms)))  # every room can be walked to
    for door in layout.doors:
        a, b, d = rooms[door.room_a], rooms[door.room_b], door.rect
        assert 0.9 <= (d.y1 - d.y0 if door.axis == 0 else d.x1 - d.x0) <= 1.3
        assert door.height < layout.height
        if door.axis == 0:  # the opening spans the wall from room a's face to room b's
            assert (
                (d.x0, d.x1) == pytest.approx((a.x1, b.x0))
                and a.y0 < d.y0 < d.y1 < a.y1
                and b.y0 < d.y0 < d.y1 < b.y1
            )
        else:
            assert (
                (d.y0, d.y1) == pytest.approx((a.y1, b.y0))
                and a.x0 < d.x0 < d.x1 < a.x1
                and b.x0 < d.x0 < d.x1 < b.x1
            )
    # Furniture stands inside its room, below the ceiling.
    for placement in scene.placements:
        r = rooms[placement.room]
        for piece in placement.set.pieces:
            for part in piece.parts:
                x0, y0, x1, y1 = part_footprint(move_part(part, placement.x, placement.y, placement.yaw))
                assert r.x0 - 0.35 <= x0 and x1 <= r.x1 + 0.35 and r.y0 - 0.35 <= y0 and y1 <= r.y1 + 0.35
    assert scene.prims.count > 10


def test_a_synthetic_frame_goes_through_the_real_preprocessing() -> None:
    frame = SyntheticSource(SyntheticConfig(scene_index=0, seed=2, frames=30))[10]
    network_input = preprocess_frame(frame)
    points = np.asarray(network_input.points)
    assert points.shape == (3000, 9) and np.isfinite(points).all()
