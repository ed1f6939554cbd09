"""Context cluster against a literal reading of spec 3.2 (dense S, mask, matmuls), hard assignment, GN."""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F

from model.networks.cluster_block import ClusterBlock, ClusterStage, ContextCluster, hard_assignment
from model.networks.gather import flat_index, neighbour_reduce
from model.networks.norms import CloudGroupNorm


def reference_cluster(mod: ContextCluster, x: torch.Tensor, centres: torch.Tensor) -> torch.Tensor:
    """Spec 3.2 per cloud and head: S [M x N], one-hot arg-max mask, c_m, dense dispatch S-hat^T c."""
    h, dh = mod.heads, mod.head_dim
    qv = mod.qv_norm(F.leaky_relu(mod.qv(x), 0.2))
    outs = []
    for b in range(x.shape[0]):
        q, v = qv[b, :, : h * dh], qv[b, :, h * dh :]
        q_c, v_c = q[centres[b]].mean(dim=1), v[centres[b]].mean(dim=1)
        heads = []
        for i in range(h):
            sl = slice(i * dh, (i + 1) * dh)
            cos = F.normalize(q_c[:, sl], dim=-1) @ F.normalize(q[:, sl], dim=-1).T  # [M x N]
            sim = torch.sigmoid(mod.beta + mod.alpha * cos)
            mask = F.one_hot(sim.argmax(dim=0), sim.shape[0]).T.to(sim.dtype)  # [M x N]
            s_hat = sim * mask
            centre = (v_c[:, sl] + s_hat @ v[:, sl]) / (1.0 + s_hat.sum(dim=1, keepdim=True))
            heads.append(s_hat.T @ centre)
        outs.append(torch.cat(heads, dim=-1))
    return mod.proj(torch.stack(outs))


@pytest.mark.parametrize(("alpha", "beta"), [(1.0, 0.0), (-0.7, 0.3), (4.0, -1.0)])
def test_cluster_matches_the_literal_spec(alpha: float, beta: float) -> None:
    torch.manual_seed(0)
    b, n, m, k, d = 2, 30, 8, 5, 16
    mod = ContextCluster(d, heads=3, head_dim=8)
    with torch.no_grad():
        mod.alpha.fill_(alpha)
        mod.beta.fill_(beta)
    x = torch.randn(b, n, d)
    centres = torch.stack([torch.stack([torch.randperm(n)[:k] for _ in range(m)]) for _ in range(b)])
    out = mod(x, flat_index(centres, n))
    assert out.shape == (b, n, d)
    torch.testing.assert_close(out, reference_cluster(mod, x, centres), atol=1e-6, rtol=1e-5)


def test_each_point_joins_exactly_one_centre_even_on_ties() -> None:
    logits = torch.tensor([[[[0.2, 0.9, 0.9], [0.5, 0.5, 0.5], [-1.0, 0.0, -2.0]]]])  # [1 x 1 x N=3 x M=3]
    best, top = hard_assignment(logits)
    assert best.tolist() == [[[1, 0, 1]]]  # the first of tied centres
    torch.testing.assert_close(top, torch.tensor([[[0.9, 0.5, 0.0]]]))
    onehot = F.one_hot(best, 3)
    assert (onehot.sum(dim=-1) == 1).all()


def test_cluster_gradients_reach_every_parameter() -> None:
    torch.manual_seed(1)
    mod = ContextCluster(16, heads=2, head_dim=8)
    x = torch.randn(2, 20, 16, requires_grad=True)
    centres = flat_index(torch.randint(0, 20, (2, 6, 4)), 20)
    mod(x, centres).square().sum().backward()
    assert x.grad is not None and torch.isfinite(x.grad).all()
    assert all(p.grad is not None and torch.isfinite(p.grad).all() for p in mod.parameters())


def test_block_starts_near_identity_and_stage_ends_with_group_norm() -> None:
    torch.manual_seed(2)
    block = ClusterBlock(16, heads=2, head_dim=8, mlp_ratio=2, layer_scale=1e-5)
    x = torch.randn(2, 20, 16)
    centres = flat_index(torch.randint(0, 20, (2, 6, 4)), 20)
    out = block(x, centres)
    assert (out - x).abs().max() < 1e-3  # layer scale 1e-5
    stage = ClusterStage(16, heads=2, head_dim=8, depth=2, mlp_ratio=2, layer_scale=1e-5)
    y = stage(x, centres)
    torch.testing.assert_close(y.mean(dim=(1, 2)), torch.zeros(2), atol=1e-5, rtol=0)


@pytest.mark.parametrize("groups", [1, 2])
def test_cloud_group_norm_equals_torch_group_norm(groups: int) -> None:
    torch.manual_seed(3)
    norm = CloudGroupNorm(12, groups=groups)
    with torch.no_grad():
        norm.weight.uniform_(0.5, 2.0)
        norm.bias.uniform_(-1.0, 1.0)
    x = torch.randn(3, 17, 12) * 4 + 2
    expected = F.group_norm(x.transpose(1, 2), groups, norm.weight, norm.bias, 1e-5).transpose(1, 2)
    torch.testing.assert_close(norm(x), expected, atol=1e-5, rtol=1e-5)


@pytest.mark.parametrize("mode", ["mean", "max"])
def test_neighbour_reduce_paths_agree_in_values_and_gradients(mode: str) -> None:
    torch.manual_seed(4)
    x = torch.randn(2, 15, 5, requires_grad=True)
    idx = torch.randint(0, 15, (2, 7, 4))
    flat = flat_index(idx, 15)
    fused = neighbour_reduce(x, flat, mode)  # embedding_bag (autograd records)
    gathered = torch.stack([x[b][idx[b]] for b in range(2)])
    plain = gathered.mean(dim=2) if mode == "mean" else gathered.amax(dim=2)
    torch.testing.assert_close(fused, plain)
    (g1,) = torch.autograd.grad(fused.square().sum(), x)
    (g2,) = torch.autograd.grad(plain.square().sum(), x)
    torch.testing.assert_close(g1, g2)
    with torch.no_grad():  # the gather path (max) or the bag (mean) without autograd
        torch.testing.assert_close(neighbour_reduce(x, flat, mode), plain)
