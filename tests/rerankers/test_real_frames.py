"""Fast CSCC == naive CSCC on centres computed from real frames (TUM fr1/xyz), and SCC's properties there.

The encoder is not part of this test: the tap is a fixed random linear map (9 -> 128, then the
encoder's LeakyReLU) of the real preprocessed level-2 points (xyz, normal, rgb), and centre_nbrs is the
real pyramid's edges[2]. That gives SCC/CSCC the structure of real frames (clustered geometry, repeated
colours, overlapping views) rather than i.i.d. noise.
"""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
import torch.nn.functional as F

from model.rerankers import RerankerConfig, build_reranker
from model.rerankers.cscc import CSCC

SEQUENCE = "tum/rgbd_dataset_freiburg1_xyz_first10"
FRAMES = (0, 4, 9)


@pytest.fixture(scope="module")
def real_inputs(shared_data: Path) -> tuple[torch.Tensor, torch.Tensor]:
    """tap [3 x 300 x 128] and centre_nbrs [3 x 100 x 20] of three real frames (a query and two candidates)."""
    from model.data.sources import open_source
    from model.geometry.preprocess import preprocess_frame

    path = shared_data / SEQUENCE
    if not path.is_dir():
        pytest.skip(f"{path} not found; set PLACEREC_SHARED_DATA")
    source = open_source("tum", path)
    inputs = [preprocess_frame(source[k]) for k in FRAMES]
    points = torch.stack([torch.from_numpy(ni.level_points(2).copy()) for ni in inputs])  # [3 x 300 x 9]
    nbrs = torch.stack([torch.from_numpy(ni.edges[2].copy()) for ni in inputs])  # [3 x 100 x 20]
    lift = torch.randn(9, 128, generator=torch.Generator().manual_seed(0))
    return F.leaky_relu(points @ lift, 0.1), nbrs


@pytest.mark.data
@pytest.mark.parametrize("masked_pairs", ["lc_zero", "excluded"])
def test_fast_equals_naive_on_real_frames(rr, real_inputs, masked_pairs: str) -> None:
    tap, nbrs = real_inputs
    assert tap.shape == (3, 300, 128) and nbrs.shape == (3, 100, 20)
    reranker = rr.randomize(build_reranker(RerankerConfig(masked_pairs=masked_pairs)), seed=1)
    cscc = reranker.pair
    assert isinstance(cscc, CSCC)
    with torch.no_grad():
        centres = reranker.frame_features(tap, nbrs)  # [3 x 100 x 256]
        query, candidates = centres[:1], centres[1:].unsqueeze(0)
        naive = cscc.naive_features(query, candidates)
        scale = naive.abs().max()
        for first_layer in ("split", "pairs"):
            err = (cscc.fast_features(query, candidates, first_layer) - naive).abs().max()
            assert err <= 1e-5 * scale, (first_layer, err.item(), scale.item())


@pytest.mark.data
def test_fast_equals_naive_on_real_frames_float64(rr, real_inputs) -> None:
    """In float64 the two agree to rounding."""
    tap, nbrs = real_inputs
    reranker = rr.randomize(build_reranker(RerankerConfig()), seed=3).double()
    cscc = reranker.pair
    assert isinstance(cscc, CSCC)
    with torch.no_grad():
        centres = reranker.frame_features(tap.double(), nbrs)
        query, candidates = centres[:1], centres[1:].unsqueeze(0)
        naive = cscc.naive_features(query, candidates)
        err = (cscc.fast_features(query, candidates) - naive).abs().max()
    assert err <= 1e-12 * naive.abs().max()


@pytest.mark.data
def test_scc_on_real_frames(rr, real_inputs) -> None:
    tap, nbrs = real_inputs
    reranker = rr.randomize(build_reranker(RerankerConfig()), seed=2)
    with torch.no_grad():
        sim, s_hat = reranker.frame.similarity(tap, nbrs)
        centres = reranker.frame_features(tap, nbrs)
    assert ((s_hat > 0).sum(dim=-2) == 1).all()  # one centre per point and head
    assert centres.shape == (3, 100, 256) and torch.isfinite(centres).all()
    # Real frames do cluster: the points do not all pick the same centre.
    assert (s_hat > 0).any(dim=-1).sum(dim=-1).min() > 5
