"""Fast Point Feature Histograms (Rusu et al., ICRA 2009) in numpy + scipy, for the geometric baseline.

For a point p (normal n_p) and a neighbour q (normal n_q), d = (q - p) / |q - p|, the Darboux frame
u = n_p, v = u x d, w = u x v gives alpha = v . n_q, phi = u . d, theta = atan2(w . n_q, u . n_q).
SPFH(p) = the three 11-bin histograms of these over p's neighbours (each normalised to sum 1);
FPFH(p) = SPFH(p) + mean_k SPFH(q_k) / |p - q_k| (the neighbours weighted by inverse distance, as the
paper's 1/w_k, normalised by their sum so the two terms stay on one scale).
Neighbours: the k nearest within `radius` (a fixed k keeps it vectorised; points beyond the radius are
dropped from the histograms).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree


@dataclass(frozen=True)
class FPFHConfig:
    """radius (metres) and k of the neighbourhoods, bins per angle (Open3D/PCL use 11)."""

    radius: float = 0.25
    k: int = 24
    bins: int = 11


def _spfh(xyz: np.ndarray, normals: np.ndarray, nbr: np.ndarray, valid: np.ndarray, bins: int) -> np.ndarray:
    """[N x 3 bins] simplified histograms; nbr [N x k] neighbour rows, valid [N x k] within radius."""
    p, n_p = xyz[:, None, :], normals[:, None, :]
    q, n_q = xyz[nbr], normals[nbr]
    d = q - p
    dist = np.linalg.norm(d, axis=2, keepdims=True)
    d = d / np.maximum(dist, 1e-12)
    u = np.broadcast_to(n_p, d.shape)
    v = np.cross(u, d)
    v = v / np.maximum(np.linalg.norm(v, axis=2, keepdims=True), 1e-12)
    w = np.cross(u, v)
    alpha = np.sum(v * n_q, axis=2)
    phi = np.sum(u * d, axis=2)
    theta = np.arctan2(np.sum(w * n_q, axis=2), np.sum(u * n_q, axis=2))
    feats = []
    for value, lo, hi in ((alpha, -1.0, 1.0), (phi, -1.0, 1.0), (theta, -np.pi, np.pi)):
        idx = np.clip(((value - lo) / (hi - lo) * bins).astype(np.int64), 0, bins - 1)
        hist = np.zeros((xyz.shape[0], bins))
        rows = np.broadcast_to(np.arange(xyz.shape[0])[:, None], idx.shape)
        np.add.at(hist, (rows[valid], idx[valid]), 1.0)
        feats.append(hist / np.maximum(hist.sum(axis=1, keepdims=True), 1.0))
    return np.concatenate(feats, axis=1)


def fpfh(xyz: np.ndarray, normals: np.ndarray, cfg: FPFHConfig | None = None) -> np.ndarray:
    """xyz [N x 3], unit normals [N x 3] -> [N x 3 bins] float32 FPFH descriptors (see the module doc)."""
    cfg = FPFHConfig() if cfg is None else cfg
    xyz = np.asarray(xyz, dtype=np.float64)
    normals = np.asarray(normals, dtype=np.float64)
    k = min(cfg.k + 1, xyz.shape[0])
    dist, nbr = cKDTree(xyz).query(xyz, k=k)
    dist, nbr = dist[:, 1:], nbr[:, 1:]  # drop the point itself
    valid = dist <= cfg.radius
    spfh = _spfh(xyz, normals, nbr, valid, cfg.bins)
    weight = np.where(valid, 1.0 / np.maximum(dist, 1e-6), 0.0)
    norm = np.maximum(weight.sum(axis=1, keepdims=True), 1e-12)
    neighbour_term = np.einsum("nk,nkf->nf", weight / norm, spfh[nbr])
    return (spfh + neighbour_term).astype(np.float32)
