"""SCC: the spec-4 formula (against a per-head reference), hard assignment, GroupNorm per frame,
permutation invariance."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from model.networks.norms import CloudGroupNorm
from model.rerankers import RerankerConfig
from model.rerankers.scc import SCC


def reference_scc(scc: SCC, tap: torch.Tensor, nbrs: torch.Tensor) -> torch.Tensor:
    """Spec 4 written out one frame and one head at a time, with torch's own GroupNorm."""
    out = []
    for f, e in zip(tap, nbrs, strict=True):

        def branch(lin: nn.Linear, norm: CloudGroupNorm, x: torch.Tensor = f) -> torch.Tensor:
            y = F.leaky_relu(lin(x), 0.2)  # [P x W]
            return F.group_norm(y.T.unsqueeze(0), 1, norm.weight, norm.bias, norm.eps)[0].T

        q, v = branch(scc.q, scc.q_norm), branch(scc.v, scc.v_norm)
        heads = []
        for h in range(scc.heads):
            sl = slice(h * scc.head_dim, (h + 1) * scc.head_dim)
            qh, vh = q[:, sl], v[:, sl]
            qc, vc = qh[e].mean(dim=1), vh[e].mean(dim=1)  # [M x d]
            sim = torch.sigmoid(
                scc.beta + scc.alpha * F.cosine_similarity(qc[:, None], qh[None], dim=-1, eps=1e-12)
            )
            centre = torch.zeros(qc.shape[0], vh.shape[0], dtype=sim.dtype)
            centre[sim.argmax(dim=0), torch.arange(vh.shape[0])] = 1.0
            s_hat = sim * centre
            heads.append((vc + s_hat @ vh) / (1 + s_hat.sum(dim=1, keepdim=True)))
        out.append(scc.mlp(torch.cat(heads, dim=-1)))
    return torch.stack(out)


def test_matches_reference_and_shapes(rr) -> None:
    cfg = rr.small
    scc = rr.randomize(SCC(cfg)).double()
    tap, nbrs = rr.tap(cfg, 3, rr.small_points)
    out = scc(tap.double(), nbrs)
    assert out.shape == (3, cfg.num_centres, cfg.centre_dim)
    torch.testing.assert_close(out, reference_scc(scc, tap.double(), nbrs), rtol=1e-10, atol=1e-10)


def test_paper_size_shapes(rr) -> None:
    cfg = RerankerConfig()
    tap, nbrs = rr.tap(cfg, 2, 300)
    scc = SCC(cfg)
    assert scc(tap, nbrs).shape == (2, 100, 256)
    sim, s_hat = scc.similarity(tap, nbrs)
    assert sim.shape == s_hat.shape == (2, 8, 100, 300)


def test_hard_assignment(rr) -> None:
    cfg = rr.small
    scc = rr.randomize(SCC(cfg))
    tap, nbrs = rr.tap(cfg, 2, rr.small_points, seed=1)
    sim, s_hat = scc.similarity(tap, nbrs)
    assert ((sim > 0) & (sim < 1)).all()
    # Every point feeds exactly one centre per head, its arg-max, with its similarity as the weight.
    assert ((s_hat > 0).sum(dim=-2) == 1).all()
    best = sim.argmax(dim=-2, keepdim=True)
    torch.testing.assert_close(s_hat.gather(-2, best), sim.gather(-2, best), rtol=0, atol=0)
    torch.testing.assert_close(s_hat.sum(dim=-2), sim.amax(dim=-2), rtol=0, atol=0)


def test_permutation_invariance(rr) -> None:
    cfg = rr.small
    scc = rr.randomize(SCC(cfg), seed=3).double()
    tap, nbrs = rr.tap(cfg, 2, rr.small_points, seed=2)
    tap = tap.double()
    perm = torch.randperm(rr.small_points, generator=torch.Generator().manual_seed(5))
    inverse = torch.empty_like(perm)
    inverse[perm] = torch.arange(perm.numel())
    # Point p of the permuted frame is point perm[p] of the original; neighbour n becomes inverse[n].
    out = scc(tap[:, perm], inverse[nbrs])
    torch.testing.assert_close(out, scc(tap, nbrs), rtol=1e-10, atol=1e-10)


def test_frames_are_independent(rr) -> None:
    """GroupNorm statistics are per frame, so a frame's centres do not depend on its batch mates."""
    cfg = rr.small
    scc = rr.randomize(SCC(cfg), seed=4)
    tap, nbrs = rr.tap(cfg, 3, rr.small_points, seed=4)
    together = scc(tap, nbrs)
    alone = torch.cat([scc(tap[k : k + 1], nbrs[k : k + 1]) for k in range(3)])
    torch.testing.assert_close(together, alone, rtol=1e-5, atol=1e-6)


def test_frame_group_norm_is_groupnorm_1(rr) -> None:
    norm = rr.randomize(CloudGroupNorm(6))
    x = torch.randn(2, 9, 6, dtype=torch.float64) * 3 + 1
    norm = norm.double()
    ref = F.group_norm(x.transpose(1, 2), 1, norm.weight, norm.bias, norm.eps).transpose(1, 2)
    torch.testing.assert_close(norm(x), ref, rtol=1e-12, atol=1e-12)
