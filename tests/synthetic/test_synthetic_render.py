"""The ray caster against analytic depths: walls, floors, boxes (plain and rotated), cylinders, doors."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from model.data.synthetic.primitives import BoxPart, CylinderPart
from model.data.synthetic.raycast import kinect_intrinsics, look_pose
from model.geometry.pose import is_rigid

WIDTH, HEIGHT = 160, 120  # the synth fixture's image size
CENTRE = (HEIGHT // 2, WIDTH // 2)


def test_intrinsics_are_a_kinect_scaled_to_the_image() -> None:
    k = kinect_intrinsics(320, 240)
    assert (k.fx, k.fy, k.cx, k.cy) == (262.5, 262.5, 159.5, 119.5)


@pytest.mark.parametrize(("yaw", "pitch", "roll"), [(0.0, 0.0, 0.0), (1.0, -0.3, 0.05), (-2.5, 0.2, -0.04)])
def test_look_pose_is_rigid_with_opencv_axes(yaw: float, pitch: float, roll: float) -> None:
    pose = look_pose(np.array([1.0, 2.0, 1.5]), yaw, pitch, roll)
    assert is_rigid(pose)
    forward = pose[:3, 2]
    assert forward == pytest.approx(
        [math.cos(pitch) * math.cos(yaw), math.cos(pitch) * math.sin(yaw), math.sin(pitch)]
    )
    if roll == 0.0:
        assert pose[2, 0] == pytest.approx(0.0)  # image x stays horizontal
        assert pose[2, 1] < 0  # image y points down in a z-up world


def test_camera_facing_a_wall_sees_its_distance_everywhere_on_it(synth: SimpleNamespace) -> None:
    scene = synth.make_room_scene()
    result = synth.renderer(scene).render(look_pose(np.array([2.0, 2.0, 1.5]), 0.0))
    wall = result.surface == 1  # cell 0, face +x: the wall at x = 4
    assert wall[CENTRE] and wall.mean() > 0.3
    np.testing.assert_allclose(result.depth[wall], 2.0, atol=1e-5)  # fronto-parallel: z is constant
    np.testing.assert_allclose(result.cos_incidence[CENTRE], 1.0, atol=1e-4)  # half a pixel off axis


def test_floor_depth_follows_the_camera_height(synth: SimpleNamespace) -> None:
    scene = synth.make_room_scene((8.0, 4.0, 2.6))  # a long room, so the floor shows below the far wall
    k = kinect_intrinsics(WIDTH, HEIGHT)
    result = synth.renderer(scene).render(look_pose(np.array([0.5, 2.0, 1.5]), 0.0))
    rows, cols = np.nonzero(result.surface == 4)
    assert len(rows) > 100
    expected = 1.5 * k.fy / (rows - k.cy)  # a ray through row v drops (v - cy) / fy per metre of z
    np.testing.assert_allclose(result.depth[rows, cols], expected, rtol=1e-4)


def test_box_cylinder_and_rotated_box_faces_are_at_their_analytic_depth(synth: SimpleNamespace) -> None:
    eye = np.array([1.0, 2.0, 1.0])
    box = BoxPart((2.0, 2.0, 1.0), (0.4, 0.6, 0.8), 0)
    result = synth.renderer(synth.make_room_scene(parts=[box])).render(look_pose(eye, 0.0))
    assert result.depth[CENTRE] == pytest.approx(0.8, abs=1e-4)  # front face at x = 1.8
    assert result.cos_incidence[CENTRE] == pytest.approx(1.0, abs=1e-4)

    cylinder = CylinderPart((2.0, 2.0), 0.3, 0.0, 2.0, 0)
    result = synth.renderer(synth.make_room_scene(parts=[cylinder])).render(look_pose(eye, 0.0))
    assert result.depth[CENTRE] == pytest.approx(0.7, abs=1e-4)  # half a pixel off axis

    turned = BoxPart((2.0, 2.0, 1.0), (0.4, 0.4, 0.8), 0, yaw=math.pi / 4)  # a corner points at the camera
    result = synth.renderer(synth.make_room_scene(parts=[turned])).render(look_pose(eye, 0.0))
    # The diamond |x'| + |y'| = 0.2 sqrt 2 around x = 2, hit by the centre pixel's ray, which leans
    # (u - cx) / fx sideways per metre of depth.
    lean = abs(CENTRE[1] - kinect_intrinsics(WIDTH, HEIGHT).cx) / kinect_intrinsics(WIDTH, HEIGHT).fx
    assert result.depth[CENTRE] == pytest.approx((1.0 - 0.2 * math.sqrt(2)) / (1.0 - lean), abs=1e-4)
    # the faces it shows are at 45 degrees
    row = result.cos_incidence[CENTRE[0], CENTRE[1] - 3 : CENTRE[1] + 4]
    np.testing.assert_allclose(row[[0, -1]], math.cos(math.pi / 4), atol=0.02)


def test_a_door_shows_the_next_room_and_the_wall_around_it(synth: SimpleNamespace) -> None:
    scene = synth.make_two_room_scene()
    result = synth.renderer(scene).render(look_pose(np.array([2.0, 1.5, 1.5]), 0.0))
    assert result.depth[CENTRE] == pytest.approx(6.0, abs=1e-5)  # through the door to the wall at x = 8
    assert result.surface[CENTRE] == 6 * 1 + 1  # room 1 (cell 1), face +x
    above = result.surface[: CENTRE[0] // 2, CENTRE[1]]
    assert (above == 1).any()  # the wall above the door, at x = 4 of room 0
    np.testing.assert_allclose(result.depth[: CENTRE[0] // 2, CENTRE[1]][above == 1], 2.0, atol=1e-5)
    door_cell = 2
    seen = np.unique(result.surface // 6)
    assert door_cell in seen  # jambs or lintel are visible from an angle-free view through the door


def test_camera_outside_the_plan_is_rejected(synth: SimpleNamespace) -> None:
    with pytest.raises(ValueError, match="outside the floor plan"):
        synth.renderer(synth.make_room_scene()).render(look_pose(np.array([5.0, 2.0, 1.5]), 0.0))


def test_colour_is_the_texture_under_ambient_light(synth: SimpleNamespace) -> None:
    scene = synth.make_room_scene()
    result = synth.renderer(scene).render(look_pose(np.array([2.0, 2.0, 1.5]), 0.0))
    assert result.color.shape == (HEIGHT, WIDTH, 3)
    assert result.color.dtype == np.float32
    assert 0.0 <= result.color.min() and result.color.max() <= 1.0
    wall = result.color[result.surface == 1]
    texture = scene.materials.texture(scene.layout.rooms[0].wall_material).reshape(-1, 3) / 255.0
    np.testing.assert_allclose(wall.mean(axis=0), texture.mean(axis=0), atol=0.05)
