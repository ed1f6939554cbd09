"""Viewpoint-invariant coordinates of a neighbourhood (spec 3.1 step 2; PointConvFormer's VI transform).

For a centre c with normal n_c and a neighbour j with normal n_j, p = x_j - x_c, r = p / |p|,
v = normalize(n_c - (n_c . r) r) (n_c with its component along r removed) and w = normalize(r x v):

    [n_j.n_c, r.n_c, r.n_j, p.n_c, n_j.r, n_j.v, n_j.w, p.(n_j x n_c), |p|, p_x, p_y, p_z]

Channel 4 repeats channel 2 (the authors' list has it twice; kept so weights are laid out alike). The
first 9 channels are invariant to a rotation of the cloud (normals rotating with it); the last 3 are
the raw offset, which rotates with it. Normals need not be unit length (the head's mean normal is not).

Vectors are laid out channels first ([3 x ...]): a dot product is a sum of three contiguous slabs, so
the transform is ~30 large elementwise ops (few ONNX nodes, no 3-wide inner reductions) and needs no
torch.cross (which has no ONNX export).
"""

from __future__ import annotations

import torch
from torch import Tensor

VI_CHANNELS = 12
_EPS = 1e-12  # as F.normalize; a zero vector (a repeated point, a normal parallel to r) maps to 0


def _dot(a: Tensor, b: Tensor) -> Tensor:
    """[3 x ...] . [3 x ...] -> [...]."""
    return (a * b).sum(dim=0)


def _cross(a: Tensor, b: Tensor) -> Tensor:
    """[3 x ...] x [3 x ...] -> [3 x ...]."""
    a1, a2 = torch.cat([a[1:], a[:1]]), torch.cat([a[2:], a[:2]])  # (a_y, a_z, a_x), (a_z, a_x, a_y)
    b1, b2 = torch.cat([b[1:], b[:1]]), torch.cat([b[2:], b[:2]])
    return a1 * b2 - a2 * b1


def _normalize(a: Tensor) -> Tensor:
    """[3 x ...] -> unit vectors along dim 0 (zero stays zero)."""
    return a / torch.sqrt(_dot(a, a)).clamp_min(_EPS)


def vi_coordinates_cf(centre: Tensor, neighbours: Tensor) -> Tensor:
    """VI coordinates, channels first.

    centre [6 x ... x 1] (xyz, normal) and neighbours [6 x ... x K] -> [12 x ... x K].
    """
    x_c, n_c = centre[:3], centre[3:]
    x_j, n_j = neighbours[:3], neighbours[3:]
    p = x_j - x_c
    dist = torch.sqrt(_dot(p, p))
    r = p / dist.clamp_min(_EPS)
    nc_r = _dot(n_c, r)
    v = _normalize(n_c - nc_r * r)
    w = _normalize(_cross(r, v))
    nj_r = _dot(n_j, r)
    scalars = [
        _dot(n_j, n_c),
        nc_r,
        nj_r,
        _dot(p, n_c),
        nj_r,
        _dot(n_j, v),
        _dot(n_j, w),
        _dot(p, _cross(n_j, n_c)),
        dist,
    ]
    return torch.cat([torch.stack(scalars, dim=0), p], dim=0)


def vi_coordinates(centre: Tensor, neighbours: Tensor) -> Tensor:
    """VI coordinates of each centre's neighbours, channels last.

    centre [B x M x 6] (xyz, normal) and neighbours [B x M x K x 6] (xyz, normal) -> [B x M x K x 12].
    """
    out = vi_coordinates_cf(centre.permute(2, 0, 1).unsqueeze(-1), neighbours.permute(3, 0, 1, 2))
    return out.permute(1, 2, 3, 0)
