"""Loss values on hand-made descriptors and scores."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from model.training.losses import circle_loss, global_loss, rerank_loss, triplet_loss
from model.training.sampling import sqrt_shares


def _unit(*v: float) -> torch.Tensor:
    t = torch.tensor(v, dtype=torch.float32)
    return t / t.norm()


def test_triplet_is_the_hinge_of_the_distance_gap() -> None:
    a = _unit(1, 0).view(1, 2)
    pos = torch.stack([_unit(1, 0), _unit(0, 1)]).view(1, 2, 2)  # d = 0, 1
    neg = torch.stack([_unit(0, 1), _unit(1, 0)]).view(1, 2, 2)  # d = 1, 0
    # pairs: max(0 - 1 + 0.2, 0) = 0 and max(1 - 0 + 0.2, 0) = 1.2 -> mean 0.6
    assert triplet_loss(a, pos, neg, 0.2).item() == pytest.approx(0.6)


def test_global_loss_weights_triplet_and_circle_as_the_spec() -> None:
    torch.manual_seed(0)
    a = torch.nn.functional.normalize(torch.randn(3, 8), dim=1)
    p = torch.nn.functional.normalize(torch.randn(3, 3, 8), dim=2)
    n = torch.nn.functional.normalize(torch.randn(3, 3, 8), dim=2)
    total, parts = global_loss(a, p, n)
    expected = 100 * triplet_loss(a, p, n).mean() + 0.01 * circle_loss(a, p, n).mean()
    assert total.item() == pytest.approx(expected.item(), rel=1e-6)
    assert set(parts) == {"triplet", "circle"}


def test_circle_loss_is_smaller_for_separated_pairs() -> None:
    a = _unit(1, 0).view(1, 2)
    good = circle_loss(a, _unit(1, 0).view(1, 1, 2), _unit(-1, 0).view(1, 1, 2))
    bad = circle_loss(a, _unit(-1, 0).view(1, 1, 2), _unit(1, 0).view(1, 1, 2))
    assert good.item() < bad.item()


def test_rerank_losses() -> None:
    scores = torch.tensor([[0.9, 0.2, 0.6]])
    labels = torch.tensor([[1.0, 0.0, 0.0]])
    bce = -(math.log(0.9) + math.log(0.8) + math.log(0.4)) / 3
    assert rerank_loss(scores, labels, "bce").item() == pytest.approx(bce, rel=1e-5)
    ce = -torch.log_softmax(scores, dim=1)[0, 0].item()
    assert rerank_loss(scores, labels, "softmax_ce").item() == pytest.approx(ce, rel=1e-5)
    with pytest.raises(ValueError):
        rerank_loss(scores, labels, "hinge")  # type: ignore[arg-type]


def test_sqrt_shares_give_each_group_a_share_growing_as_the_root_of_its_size() -> None:
    groups = np.array(["synthetic"] * 900 + ["real"] * 100)
    p = sqrt_shares(groups)
    assert p.shape == (1000,) and abs(p.sum() - 1.0) < 1e-12
    real, synthetic = p[groups == "real"].sum(), p[groups == "synthetic"].sum()
    assert abs(real / synthetic - (100**0.5) / (900**0.5)) < 1e-9  # 1 : 3, not 1 : 9 as by frame
    assert np.allclose(p[groups == "real"], p[groups == "real"][0])  # uniform within a group


def test_listwise_ranks_positives_first_and_ignores_a_common_shift() -> None:
    labels = torch.tensor([[1.0, 0.0, 0.0, 0.0]])
    good = torch.sigmoid(torch.tensor([[2.0, -1.0, -1.5, -2.0]]))
    bad = torch.sigmoid(torch.tensor([[-2.0, 1.0, 1.5, 2.0]]))
    shifted = torch.sigmoid(torch.tensor([[5.0, 2.0, 1.5, 1.0]]))  # good's logits + 3
    assert float(rerank_loss(good, labels, "listwise")) < float(rerank_loss(bad, labels, "listwise"))
    assert (
        abs(float(rerank_loss(good, labels, "listwise")) - float(rerank_loss(shifted, labels, "listwise")))
        < 1e-4
    )
