"""Viewpoint-invariant coordinates: the invariant channels survive rigid motions, the offset rotates."""

from __future__ import annotations

import math

import torch

from model.networks.vi_coordinates import vi_coordinates, vi_coordinates_cf


def _random_rotation(gen: torch.Generator) -> torch.Tensor:
    q, r = torch.linalg.qr(torch.randn(3, 3, generator=gen, dtype=torch.float64))
    q = q * torch.sign(torch.diagonal(r))
    if torch.det(q) < 0:
        q[:, 0] = -q[:, 0]
    return q


def _cloud(gen: torch.Generator, b: int = 2, m: int = 7, k: int = 5) -> tuple[torch.Tensor, torch.Tensor]:
    centre = torch.randn(b, m, 6, generator=gen, dtype=torch.float64)
    nbrs = centre.unsqueeze(2) + 0.3 * torch.randn(b, m, k, 6, generator=gen, dtype=torch.float64)
    centre[..., 3:] = torch.nn.functional.normalize(centre[..., 3:], dim=-1)
    nbrs[..., 3:] = torch.nn.functional.normalize(nbrs[..., 3:], dim=-1)
    return centre, nbrs


def _rigid(x: torch.Tensor, rot: torch.Tensor, shift: torch.Tensor) -> torch.Tensor:
    return torch.cat([x[..., :3] @ rot.T + shift, x[..., 3:6] @ rot.T], dim=-1)


def test_invariant_channels_survive_a_rigid_motion_and_the_offset_rotates() -> None:
    gen = torch.Generator().manual_seed(0)
    centre, nbrs = _cloud(gen)
    rot, shift = _random_rotation(gen), torch.randn(3, generator=gen, dtype=torch.float64)
    before = vi_coordinates(centre, nbrs)
    after = vi_coordinates(_rigid(centre, rot, shift), _rigid(nbrs, rot, shift))
    assert before.shape == (2, 7, 5, 12)
    torch.testing.assert_close(after[..., :9], before[..., :9], atol=1e-9, rtol=1e-9)
    torch.testing.assert_close(after[..., 9:], before[..., 9:] @ rot.T, atol=1e-9, rtol=1e-9)


def test_channels_match_their_definitions() -> None:
    gen = torch.Generator().manual_seed(1)
    centre, nbrs = _cloud(gen, b=1, m=1, k=1)
    vi = vi_coordinates(centre, nbrs)[0, 0, 0]
    x_c, n_c = centre[0, 0, :3], centre[0, 0, 3:]
    x_j, n_j = nbrs[0, 0, 0, :3], nbrs[0, 0, 0, 3:]
    p = x_j - x_c
    r = p / p.norm()
    v = n_c - (n_c @ r) * r
    v = v / v.norm()
    w = torch.linalg.cross(r, v)
    w = w / w.norm()
    expected = torch.stack(
        [n_j @ n_c, r @ n_c, r @ n_j, p @ n_c, n_j @ r, n_j @ v, n_j @ w,
         p @ torch.linalg.cross(n_j, n_c), p.norm(), p[0], p[1], p[2]]
    )  # fmt: skip
    torch.testing.assert_close(vi, expected)
    assert vi[2] == vi[4]  # the authors' duplicate channel


def test_repeated_point_gives_finite_zeros_and_layouts_agree() -> None:
    centre = torch.tensor([[[0.0, 0.0, 1.0, 0.0, 0.0, -1.0]]])
    nbrs = torch.cat([centre.unsqueeze(2), centre.unsqueeze(2) + 0.1], dim=2)  # a duplicate, then an offset
    vi = vi_coordinates(centre, nbrs)
    assert torch.isfinite(vi).all()
    torch.testing.assert_close(vi[0, 0, 0, 8:], torch.zeros(4))  # |p| and p of the duplicate
    assert math.isclose(float(vi[0, 0, 0, 0]), 1.0)  # n_j . n_c still defined
    cf = vi_coordinates_cf(centre.permute(2, 0, 1).unsqueeze(-1), nbrs.permute(3, 0, 1, 2))
    torch.testing.assert_close(cf.permute(1, 2, 3, 0), vi)
