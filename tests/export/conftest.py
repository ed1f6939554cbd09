"""Fixtures of the export tests: real TUM frames and models with perturbed (non-initial) weights."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
from torch import nn

from model.geometry.frame import RGBDFrame

SEQUENCE = "tum/rgbd_dataset_freiburg1_xyz_first10"
FRAMES = (0, 4, 9)


def perturb_(model: nn.Module, seed: int, vector_std: float = 0.01) -> nn.Module:
    """Move the parameters off their initial values: matrices ~ N(0, 1 / fan_in), other non-bias vectors
    (norm weights, layer scales, alpha/beta) get N(0, vector_std^2) added; returns model in eval mode.

    At the initial values (layer scales of 1e-5) the blocks are near identities, and a parity test of an
    identity proves little; at vector_std 0.01 each block changes its input by ~1 %, so an export error
    in one shows up far above the 1e-4 tolerance. Larger deviations are not more telling: random weights
    leave the hard arg-maxes (context-cluster blocks, SCC) on a knife edge (in the paper variant 2 % of
    the points' two best centres differ by < 1e-5 in alpha * cos), and the float32 rounding differences
    of ONNX Runtime and torch, which grow with the layer scales, then flip assignments: the paper variant
    at vector_std 0.1 differs by 1e-2 in a few centres, at 0.03 by 1e-4, at 0.01 by < 1e-5.
    Biases stay zero (the authors' init): CSCC's masked pairs each add l_c(0), and the paper's
    normalisation sums ~M_q * M_d of them, so random biases saturate every score at 0 or 1.
    """
    gen = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for name, p in model.named_parameters():
            if p.dim() >= 2:
                p.copy_(torch.randn(p.shape, generator=gen) / p[0].numel() ** 0.5)
            elif not name.endswith("bias"):
                p.add_(torch.randn(p.shape, generator=gen) * vector_std)
    return model.eval()


@pytest.fixture(scope="session")
def real_frames(shared_data: Path) -> list[RGBDFrame]:
    """Three frames of TUM fr1/xyz (0, 4, 9): a query and two overlapping views."""
    from model.data.sources import open_source

    path = shared_data / SEQUENCE
    if not path.is_dir():
        pytest.skip(f"{path} not found; set PLACEREC_SHARED_DATA")
    source = open_source("tum", path)
    return [source[k] for k in FRAMES]


@pytest.fixture(scope="session")
def perturb():
    """The perturb_ helper (conftest modules are not importable by name)."""
    return perturb_
