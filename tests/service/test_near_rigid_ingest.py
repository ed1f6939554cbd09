"""Ingest of poses as clients send real ground truth: near-rigid rotations are stored projected onto SO(3).

A client that turns TUM's 4-decimal quaternions into a rotation without re-normalising them sends
det R = 1 +- 2e-4 (fr1/rpy: 26 of 40 frames beyond the old 1e-4 tolerance). Each such frame is stored,
its stored pose is exactly rigid, and the outcome reports the correction.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from wire_frames import frame_body

from model.geometry.pose import is_rigid, matrix_to_quaternion, project_rigid


def _unnormalised_rotation(q: np.ndarray) -> np.ndarray:
    """The usual quaternion -> matrix formula applied to q as it is (|q| != 1 scales R by |q|^2)."""
    x, y, z, w = q
    return np.array(
        [
            [w * w + x * x - y * y - z * z, 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), w * w - x * x + y * y - z * z, 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), w * w - x * x - y * y + z * z],
        ]
    )


def _four_decimal_pose(pose: np.ndarray) -> np.ndarray:
    out = np.round(pose, 4)
    out[:3, :3] = _unnormalised_rotation(np.round(matrix_to_quaternion(pose[:3, :3]), 4))
    out[3] = [0.0, 0.0, 0.0, 1.0]
    return out


@pytest.mark.slow
@pytest.mark.data
def test_rest_ingest_of_tum_four_decimal_quaternions_stores_every_frame_projected(
    make_app, shared_data: Path
) -> None:
    from model.data.sources import open_source

    source = open_source("tum", shared_data / "tum" / "rgbd_dataset_freiburg1_rpy")
    bodies, sent = [], {}
    for index in range(0, 80, 10):
        frame = source[index]
        pose = _four_decimal_pose(frame.pose)
        sent[frame.frame_id] = pose
        body = frame_body(frame)
        body["pose"] = pose.reshape(-1).tolist()
        bodies.append(body)
    off = [abs(np.linalg.det(p[:3, :3]) - 1.0) for p in sent.values()]
    assert max(off) > 1e-4, off  # the old tolerance would have refused these

    client = make_app()
    assert client.post("/v1/maps", json={"map_id": "rpy"}).status_code == 201
    reply = client.post("/v1/maps/rpy/frames", json={"frames": bodies})
    assert reply.status_code == 200, reply.text
    out = reply.json()
    assert out["stored"] == len(bodies) and out["rejected"] == 0
    for outcome in out["frames"]:
        given = sent[outcome["frame_id"]]
        expected, correction = project_rigid(given)
        assert outcome["pose_correction"] == pytest.approx(correction, rel=1e-6, abs=1e-12)
        stored = client.get(f"/v1/maps/rpy/frames/{outcome['frame_id']}").json()
        pose = np.array(stored["pose"]).reshape(4, 4)
        assert is_rigid(pose, tol=1e-12) and np.allclose(pose, expected, atol=1e-12)


def test_rest_refuses_a_pose_beyond_the_tolerance_naming_field_and_error(shared_client) -> None:
    from wire_frames import synthetic_frame

    assert shared_client.post("/v1/maps", json={"map_id": "tolerance"}).status_code in (201, 409)
    scaled = np.eye(4)
    scaled[:3, :3] *= 1.02  # det 1.0612
    reply = shared_client.post(
        "/v1/maps/tolerance/frames", json={"frames": [synthetic_frame(1, "f", pose=scaled)]}
    )
    assert reply.status_code == 422
    problem = reply.json()
    assert problem["field"] == "frames[0].pose"
    assert "determinant is 1.0612" in problem["detail"] and "tolerance 0.01" in problem["detail"]
