"""REST frame bodies for tests: real frames encoded like a client would, and synthetic ones."""

from __future__ import annotations

import base64
import io
import json

import numpy as np
from PIL import Image

from model.geometry.frame import RGBDFrame

FX, FY, CX, CY = 525.0, 525.0, 79.5, 59.5


def png16(depth: np.ndarray) -> str:
    """depth [H x W] uint16 -> base64 16-bit PNG."""
    buffer = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(depth, dtype=np.uint16)).save(buffer, format="PNG")
    return base64.b64encode(buffer.getvalue()).decode()


def jpeg(color: np.ndarray, quality: int = 90) -> str:
    """color [H x W x 3] uint8 -> base64 JPEG."""
    buffer = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(color, dtype=np.uint8)).save(buffer, format="JPEG", quality=quality)
    return base64.b64encode(buffer.getvalue()).decode()


def b64(data: bytes) -> str:
    """bytes -> base64 text."""
    return base64.b64encode(data).decode()


def synthetic_depth(seed: int, width: int = 160, height: int = 120) -> np.ndarray:
    """A depth image [H x W] uint16 (millimetres) of a tilted, bumpy wall 1.5-3 m away; seed varies it."""
    rng = np.random.default_rng(seed)
    u, v = np.meshgrid(np.arange(width), np.arange(height))
    a, b = rng.uniform(-0.006, 0.006, size=2)
    bumps = 0.15 * np.sin(u / rng.uniform(5, 15)) * np.cos(v / rng.uniform(5, 15))
    metres = 2.2 + a * (u - width / 2) + b * (v - height / 2) + bumps
    return np.clip(metres * 1000.0, 500, 4000).astype(np.uint16)


def synthetic_frame(seed: int, frame_id: str | None = None, pose: np.ndarray | None = None) -> dict:
    """A small (160 x 120) valid ingest frame body."""
    depth = synthetic_depth(seed)
    rng = np.random.default_rng(seed + 1000)
    color = rng.integers(0, 255, size=(*depth.shape, 3), dtype=np.uint8)
    body = {
        "depth": png16(depth),
        "color": jpeg(color),
        "depth_scale": 1000.0,
        "intrinsics": {"fx": FX, "fy": FY, "cx": CX, "cy": CY},
        "pose": (np.eye(4) if pose is None else pose).reshape(-1).tolist(),
    }
    if frame_id is not None:
        body["frame_id"] = frame_id
    return body


def query_of(frame_body: dict) -> dict:
    """An ingest frame body -> the localize body of the same frame (no pose, no id)."""
    return {k: v for k, v in frame_body.items() if k not in ("pose", "frame_id")}


def frame_body(frame: RGBDFrame) -> dict:
    """A dataset frame -> an ingest frame body (depth PNG, colour JPEG, its pose)."""
    k = frame.intrinsics
    body = {
        "frame_id": frame.frame_id,
        "depth": png16(frame.depth),
        "depth_scale": float(frame.depth_scale),
        "intrinsics": {"fx": k.fx, "fy": k.fy, "cx": k.cx, "cy": k.cy},
        "pose": np.asarray(frame.pose).reshape(-1).tolist(),
    }
    if frame.color is not None:
        body["color"] = jpeg(frame.color)
    return body


def shipped_pose_order() -> str:
    """The shipped model folder's pose_order (model.ranking; "verified" when its sidecar has none)."""
    from service.settings import shipped_model_dir

    sidecar = json.loads((shipped_model_dir() / "reranker.onnx.json").read_text())
    return sidecar.get("ranking", {}).get("pose_order", "verified")


def assert_served_order(answer: dict, where: str = "", pose_order: str = "verified") -> None:
    """A localize answer's matches in the served order: by score, except that a ranking with
    verified_first may list the frame whose keypoints gave the pose first or (pose_order "overlap")
    order them all by their `overlap` with the query under the pose, which then must not increase (a
    client cannot recompute it: the map's stored points are not served; model.ranking)."""
    matches, evidence = answer["matches"], answer.get("evidence") or {}
    scores = [m["score"] for m in matches]
    keypoint_pose = evidence.get("method") == "keypoints" and evidence.get("candidate")
    if keypoint_pose and pose_order == "overlap":
        overlaps = [m["overlap"] for m in matches]
        assert all(o is not None and 0.0 <= o <= 1.0 for o in overlaps), (where, overlaps)
        assert overlaps == sorted(overlaps, reverse=True), (where, overlaps)
        assert len({m["frame_id"] for m in matches}) == len(matches), where
        return
    assert all(m.get("overlap") is None for m in matches), where
    if keypoint_pose and scores[0] < max(scores):
        assert matches[0]["frame_id"] == evidence["candidate"], where
        scores = scores[1:]
    assert scores == sorted(scores, reverse=True), where
