"""PCF layer against a literal, loop-based reading of spec 3.1 (same parameters), and its BN folding."""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F

from model.networks.gather import flat_index
from model.networks.norms import LinearBN
from model.networks.pcf import PCFConfig, PCFLayer
from model.networks.reducer import PointReducer
from model.networks.vi_coordinates import vi_coordinates

CFG = PCFConfig(heads=4, guidance_dim=8, weightnet_hidden=(9, 16), weightnet_dim=16)


def reference_pcf(layer: PCFLayer, dense_geo, dense_feats, sparse_geo, nbr):  # noqa: ANN001, ANN201
    """Spec 3.1 step by step, with per-cloud indexing and the [M x K x 2g] guidance tensor."""
    b = nbr.shape[0]

    def gather(x: torch.Tensor) -> torch.Tensor:
        return torch.stack([x[i][nbr[i]] for i in range(b)])  # [B x M x K x C]

    vi = vi_coordinates(sparse_geo, gather(dense_geo))
    pe = F.relu(layer.position(vi))
    fx = F.leaky_relu(layer.feature(dense_feats), 0.1)
    gx = layer.guidance_feature(fx)
    guide = torch.cat([gather(gx), pe], dim=-1)
    key = guide[:, :, :1] if layer.residual else guide.max(dim=2, keepdim=True).values
    score = torch.sigmoid(layer.score(F.relu(layer.score_hidden(guide - key))))
    kernel = layer.weightnet(vi)
    f = gather(fx)
    c4 = f.shape[-1]
    head_of_channel = torch.arange(c4) % layer.heads  # channel c is scaled by head c mod h
    f = f * score[..., head_of_channel]
    conv = torch.einsum("bmkc,bmkw->bmcw", f, kernel).reshape(b, nbr.shape[1], -1)
    out = layer.project(F.relu(layer.project_hidden(conv)))
    short = layer.shortcut(gather(dense_feats).max(dim=2).values)
    return F.leaky_relu(out + short, 0.1)


def _clouds(b: int = 2, n: int = 40, m: int = 12, k: int = 6, cin: int = 9):  # noqa: ANN202
    gen = torch.Generator().manual_seed(0)
    dense_geo = torch.randn(b, n, 6, generator=gen)
    dense_geo[..., 3:] = F.normalize(dense_geo[..., 3:], dim=-1)
    feats = torch.randn(b, n, cin, generator=gen)
    pick = torch.stack([torch.randperm(n, generator=gen)[:m] for _ in range(b)])
    sparse_geo = torch.stack([dense_geo[i, pick[i]] for i in range(b)])
    nbr = torch.stack(
        [torch.stack([torch.randperm(n, generator=gen)[:k] for _ in range(m)]) for _ in range(b)]
    )
    return dense_geo, feats, sparse_geo, nbr


@pytest.mark.parametrize("residual", [False, True])
def test_pcf_matches_the_literal_spec_in_train_and_eval(residual: bool) -> None:
    torch.manual_seed(0)
    dense_geo, feats, sparse_geo, nbr = _clouds()
    if residual:  # M == N: the sparse points are the dense ones
        sparse_geo, nbr = dense_geo, nbr.repeat(1, 4, 1)[:, : dense_geo.shape[1]]
    layer = PCFLayer(9, 32, CFG, residual=residual)
    flat = flat_index(nbr, dense_geo.shape[1])
    out = layer(dense_geo, feats, sparse_geo, flat)
    assert out.shape == (2, sparse_geo.shape[1], 32)
    torch.testing.assert_close(
        out, reference_pcf(layer, dense_geo, feats, sparse_geo, nbr), atol=1e-5, rtol=1e-4
    )
    layer.eval()
    with torch.inference_mode():
        out = layer(dense_geo, feats, sparse_geo, flat)
        ref = reference_pcf(layer, dense_geo, feats, sparse_geo, nbr)
    torch.testing.assert_close(out, ref, atol=1e-5, rtol=1e-4)


def test_pcf_without_table_aggregates_every_point_with_a_max_key() -> None:
    dense_geo, feats, _, _ = _clouds(n=10)
    layer = PCFLayer(9, 32, CFG, residual=False).eval()
    centre = dense_geo.mean(dim=1, keepdim=True)
    everyone = torch.arange(10).expand(2, 1, 10)
    torch.testing.assert_close(
        layer(dense_geo, feats, centre, None), reference_pcf(layer, dense_geo, feats, centre, everyone)
    )


def test_reducer_output_shape_and_gradients() -> None:
    dense_geo, feats, sparse_geo, nbr = _clouds()
    self_nbr = torch.stack([torch.stack([torch.randperm(12)[:4] for _ in range(12)]) for _ in range(2)])
    reducer = PointReducer(9, 32, CFG, residual_blocks=1)
    feats.requires_grad_(True)
    out = reducer(dense_geo, feats, sparse_geo, flat_index(nbr, 40), flat_index(self_nbr, 12))
    assert out.shape == (2, 12, 32)
    out.square().sum().backward()
    assert feats.grad is not None and torch.isfinite(feats.grad).all()
    assert all(p.grad is not None for p in reducer.parameters())


def test_pcf_rejects_channels_that_do_not_split_into_heads() -> None:
    with pytest.raises(ValueError, match="multiple of heads"):
        PCFLayer(9, 24, CFG, residual=False)  # 24 / 4 = 6 channels for 4 heads


def test_linear_bn_folds_exactly_and_refolds_after_an_update() -> None:
    torch.manual_seed(0)
    layer = LinearBN(5, 3)
    x = torch.randn(4, 7, 5) * 3 + 1
    layer(x)  # one training step's running statistics
    layer.eval()
    plain = lambda: layer.bn(layer.linear(x))  # noqa: E731
    with torch.inference_mode():
        torch.testing.assert_close(layer(x), plain())
        torch.testing.assert_close(layer(x), plain())  # from the cache
    with torch.no_grad():
        layer.linear.weight.add_(0.5)  # an optimiser step changes the weights in place
    with torch.inference_mode():
        torch.testing.assert_close(layer(x), plain())
    y = layer(x.requires_grad_(True))  # with autograd: folded afresh, differentiable
    y.sum().backward()
    assert layer.linear.weight.grad is not None
