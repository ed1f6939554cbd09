"""PoCo encoder: every registered variant builds, runs forward and backward; outputs and batching."""

from __future__ import annotations

import pytest
import torch

from model.batch import collate
from model.encoders.poco import ENCODER_INPUTS, PoCoEncoder
from model.geometry.preprocess import NetworkInput
from model.variants import VARIANTS, get_variant


# The test variant in the fast lane; the larger ones take 5-30 s of CPU each (marked slow).
@pytest.mark.parametrize(
    "name", [n if n == "test" else pytest.param(n, marks=pytest.mark.slow) for n in sorted(VARIANTS)]
)
def test_every_variant_runs_forward_and_backward(name: str, batch2: dict[str, torch.Tensor]) -> None:
    cfg = get_variant(name)
    torch.manual_seed(0)
    encoder = PoCoEncoder(cfg.encoder)
    out = encoder.forward_batch(batch2)
    assert out.descriptor.shape == (2, cfg.encoder.descriptor_dim)
    torch.testing.assert_close(out.descriptor.norm(dim=-1), torch.ones(2))
    assert out.features.shape == (2, 300, cfg.encoder.tap_dim) == (2, 300, cfg.reranker.dense_dim)
    assert out.geometry.shape == (2, 300, 6) and out.centre_neighbours.shape == (2, 100, 20)
    assert torch.isfinite(out.descriptor).all() and torch.isfinite(out.features).all()
    (out.descriptor.sum() + out.features.square().mean()).backward()
    missing = [n for n, p in encoder.named_parameters() if p.grad is None or not torch.isfinite(p.grad).all()]
    assert not missing, missing


@pytest.fixture(scope="module")
def test_encoder(batch2: dict[str, torch.Tensor]) -> PoCoEncoder:
    """The `test` encoder after one training-mode forward (non-trivial BN running statistics)."""
    torch.manual_seed(0)
    encoder = PoCoEncoder(get_variant("test").encoder)
    encoder.forward_batch(batch2)
    return encoder.eval()


def test_tap_geometry_and_neighbours_are_level_2_and_edges_2(
    test_encoder: PoCoEncoder, batch2: dict[str, torch.Tensor], frames: list[NetworkInput]
) -> None:
    with torch.inference_mode():
        out = test_encoder.forward_batch(batch2)
    for b, frame in enumerate(frames):
        torch.testing.assert_close(out.geometry[b], torch.from_numpy(frame.level_geometry(2)))
    assert torch.equal(out.centre_neighbours, batch2["edges_2"])


def test_batch_of_two_equals_two_batches_of_one_in_eval(
    test_encoder: PoCoEncoder, frames: list[NetworkInput]
) -> None:
    with torch.inference_mode():
        both = test_encoder.forward_batch(collate(frames))
        singles = [test_encoder.forward_batch(collate([f])) for f in frames]
    for i, single in enumerate(singles):
        for a, b in zip(both, single, strict=True):
            torch.testing.assert_close(a[i : i + 1], b, atol=1e-5, rtol=1e-4)


def test_eval_is_deterministic_and_inference_mode_matches_no_grad(
    test_encoder: PoCoEncoder, batch2: dict[str, torch.Tensor]
) -> None:
    with torch.inference_mode():
        a = test_encoder.forward_batch(batch2)
    with torch.no_grad():
        b = test_encoder.forward_batch(batch2)
    c = test_encoder.forward_batch(batch2)  # eval with autograd: BN folded afresh, embedding_bag max path
    for x, y, z in zip(a, b, c, strict=True):
        torch.testing.assert_close(x, y)
        torch.testing.assert_close(x, z.detach(), atol=1e-6, rtol=1e-5)


def test_input_names_are_batch_keys_and_forward_takes_them_by_name(batch2: dict[str, torch.Tensor]) -> None:
    assert PoCoEncoder.input_names == ENCODER_INPUTS
    assert set(ENCODER_INPUTS) <= set(batch2)
    assert "idx_5" not in ENCODER_INPUTS and "self_edges_4" not in ENCODER_INPUTS  # unused by the encoder


def test_paper_encoder_params_match_the_spec() -> None:
    encoder = PoCoEncoder(get_variant("paper").encoder)
    total = sum(p.numel() for p in encoder.parameters())
    assert abs(total - 29.94e6) / 29.94e6 < 0.005, total
