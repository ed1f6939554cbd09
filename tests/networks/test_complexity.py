"""Parameter and MAC counts: the paper configuration matches spec section 10; the analytic count of the
implemented computation matches torch's FLOP counter."""

from __future__ import annotations

import pytest
import torch
from torch.utils.flop_counter import FlopCounterMode

from model.encoders.poco import PoCoEncoder
from model.networks.complexity import encoder_macs, encoder_table
from model.variants import get_variant

# spec section 10: parameters (M) and GMAC per 3000-point frame, per stage
SPEC_PARAMS_M = {"embed": 0.032, "S0": 0.42, "R1": 0.12, "S1": 1.36, "R2": 0.71, "S2": 14.33, "R3": 1.86,
                 "S3": 10.78, "head": 0.33}  # fmt: skip
SPEC_GMAC = {"S2": 1.48, "S0": 0.88, "S1": 0.47, "S3": 0.43, "embed": 0.29}


@pytest.fixture(scope="module")
def paper_rows():  # noqa: ANN201
    return {row.name: row for row in encoder_table(PoCoEncoder(get_variant("paper").encoder))}


@pytest.mark.slow
def test_paper_parameters_per_stage(paper_rows) -> None:  # noqa: ANN001
    for name, expected in SPEC_PARAMS_M.items():
        assert paper_rows[name].params / 1e6 == pytest.approx(expected, rel=0.03, abs=0.002), name
    assert paper_rows["total"].params / 1e6 == pytest.approx(29.94, rel=0.002)


@pytest.mark.slow
def test_paper_macs_per_stage(paper_rows) -> None:  # noqa: ANN001
    for name, expected in SPEC_GMAC.items():
        assert paper_rows[name].macs_spec / 1e9 == pytest.approx(expected, rel=0.03), name
    reducers = sum(paper_rows[n].macs_spec for n in ("R1", "R2", "R3")) / 1e9
    assert reducers == pytest.approx(0.26, rel=0.03)
    assert paper_rows["total"].macs_spec / 1e9 == pytest.approx(3.8, rel=0.02)
    assert paper_rows["total"].macs_implemented < paper_rows["total"].macs_spec


@pytest.mark.slow
@pytest.mark.parametrize("name", ["test", "cpu"])
def test_implemented_macs_equal_torch_flop_counter(name: str, batch2: dict[str, torch.Tensor]) -> None:
    encoder = PoCoEncoder(get_variant(name).encoder).eval()
    one = {k: v[:1] for k, v in batch2.items()}
    with torch.inference_mode(), FlopCounterMode(display=False) as counter:
        encoder.forward_batch(one)
    expected = sum(encoder_macs(encoder.cfg, convention="implemented").values())
    assert counter.get_total_flops() // 2 == expected
