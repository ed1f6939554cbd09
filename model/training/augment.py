"""Light training augmentation of a frame's network points (documented in docs/model_card.md).

* A small rotation about the camera (yaw about +y up to ``max_yaw_deg``, roll about the optical axis up
  to ``max_roll_deg``): a hand-held camera sees the same place at another tilt. Rotations preserve
  distances, so the cached FPS pyramid and kNN tables stay valid (up to float ties). Normals rotate with
  the points.
* Colour jitter: a global brightness factor and a per-channel gain, clipped to [0, 1]: sensors and
  lighting differ between visits.
Nothing else: no point dropout or noise, because either would invalidate the cached pyramid.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class AugmentConfig:
    """enabled: off for evaluation and tests that compare exact numbers."""

    enabled: bool = True
    max_yaw_deg: float = 10.0
    max_roll_deg: float = 10.0
    brightness: float = 0.2
    channel_gain: float = 0.1


def _rotation(yaw: float, roll: float) -> np.ndarray:
    cy, sy, cr, sr = np.cos(yaw), np.sin(yaw), np.cos(roll), np.sin(roll)
    about_y = np.array([[cy, 0.0, sy], [0.0, 1.0, 0.0], [-sy, 0.0, cy]])
    about_z = np.array([[cr, -sr, 0.0], [sr, cr, 0.0], [0.0, 0.0, 1.0]])
    return about_z @ about_y


def augment_points(points: np.ndarray, cfg: AugmentConfig, rng: np.random.Generator) -> np.ndarray:
    """points [N x 9] float32 (xyz, normal, rgb) -> an augmented copy [N x 9] float32."""
    if not cfg.enabled:
        return points
    yaw = np.deg2rad(rng.uniform(-cfg.max_yaw_deg, cfg.max_yaw_deg))
    roll = np.deg2rad(rng.uniform(-cfg.max_roll_deg, cfg.max_roll_deg))
    rot = _rotation(yaw, roll).astype(np.float32)
    out = np.empty_like(points, dtype=np.float32)
    out[:, 0:3] = points[:, 0:3] @ rot.T
    out[:, 3:6] = points[:, 3:6] @ rot.T
    gain = (1.0 + rng.uniform(-cfg.brightness, cfg.brightness)) * (
        1.0 + rng.uniform(-cfg.channel_gain, cfg.channel_gain, size=3)
    )
    out[:, 6:9] = np.clip(points[:, 6:9] * gain.astype(np.float32), 0.0, 1.0)
    return out
