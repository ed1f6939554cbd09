"""Fixtures of the runtime tests: one exported test-variant model folder per session, and frames."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from model.geometry.frame import RGBDFrame
from service.cli.demo_frame import demo_frame


@pytest.fixture(scope="session")
def model_dir(tmp_path_factory) -> Path:
    """The test variant exported with random (non-zero) weights: a read-only model folder for all tests."""
    import torch

    from model.cscpr import CSCPRModel
    from model.export import export_model_dir
    from model.variants import get_variant

    torch.manual_seed(0)
    model = CSCPRModel(get_variant("test")).eval()
    with torch.no_grad():  # off the init (zero biases, 1e-5 layer scales) so scores differ between frames
        for p in model.parameters():
            if p.dim() >= 2:
                p.normal_(0.0, p[0].numel() ** -0.5)
    return export_model_dir(model, tmp_path_factory.mktemp("model"), trained=False, verify=False)


@pytest.fixture
def model_copy(model_dir: Path, tmp_path: Path) -> Path:
    """A private copy of the model folder that a test may damage."""
    return Path(shutil.copytree(model_dir, tmp_path / "model"))


@pytest.fixture(scope="session")
def frames() -> list[RGBDFrame]:
    """Two renders of the demo room (the second at half resolution: another view of the same place)."""
    return [demo_frame(), demo_frame(320, 240)]
