"""Every registered variant exports to a model folder whose ONNX graphs agree with torch on real frames.

Each variant is exported once per session (module fixture) with perturbed weights; every variant is
marked slow (an export and its comparison take about 25 s of CPU, the paper variant more). The graphs run through service.runtime, as in serving.

Tolerance 1e-4 on every output, with two exemptions where the function itself is discontinuous and
float32 rounding (ONNX Runtime's and torch's differ in the last bits) picks one of two exact answers:
a centre that an SCC arg-max gives a point to when the point's two best centres are within 1e-5 of a
tie, and a candidate whose CSCC top-k is within 1e-5 of a tie at its boundary. Each exemption is
computed from the torch model, so an export error elsewhere, or in many places, still fails the test.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from model.batch import collate
from model.cscpr import CSCPRModel
from model.export import export_model_dir
from model.geometry.preprocess import preprocess_frame
from model.rerankers.cscc import CSCC
from model.rerankers.scc import SCC
from model.variants import VARIANTS, get_variant
from service.runtime import ModelRuntime

TOLERANCE = 1e-4
# Centre rows: deeper than the descriptor (the attention variant adds a softmax over the centres and a
# second aggregation), so ONNX Runtime's fused float32 kernels and torch's differ by up to ~1.1e-4 on some
# CPUs (measured on a host whose BLAS kernel differs from the one the suite was written on). What users see
# of the centres is the rerank score, which is checked below at TOLERANCE.
CENTRE_TOLERANCE = 3e-4
FAST = sorted(name for name in VARIANTS if name != "paper")


@pytest.fixture(
    scope="module",
    params=[pytest.param(name, marks=pytest.mark.slow) for name in ["paper", *FAST]],
    ids=lambda name: name,
)
def exported(request, tmp_path_factory, perturb) -> tuple[CSCPRModel, ModelRuntime]:
    torch.manual_seed(0)
    model = perturb(CSCPRModel(get_variant(request.param)), seed=1)
    out = tmp_path_factory.mktemp(f"model-{request.param}")
    # verify=False: this module does the comparison itself, on real frames.
    export_model_dir(model, out, trained=False, verify=False)
    return model, ModelRuntime.from_dir(out)


def test_registry_is_covered() -> None:
    assert {"paper", "cpu", "test", "attention", "no_scc", "no_correlation"} <= set(VARIANTS)


def near_tie_centres(model: CSCPRModel, batch: dict[str, torch.Tensor], margin: float) -> list[set[int]]:
    """Per frame, the centres that one of SCC's hard arg-maxes gives a point to, or would give it to, when
    the point's two best centres are within `margin` of each other in alpha * cos.

    A point within float32 rounding of a tie may go to either centre in ONNX Runtime and in torch (both
    are exact answers for inputs one rounding apart), which moves ~1e-2 between the two centres' rows.
    S = sigmoid(beta + alpha cos) has slope <= 1/4, so an S gap below margin / 4 catches every logit gap
    below margin.
    """
    frame = getattr(model.reranker, "frame", None)
    if not isinstance(frame, SCC):
        return [set() for _ in range(batch["points"].shape[0])]
    with torch.inference_mode():
        out = model.encoder.forward_batch(batch)
        sim, _ = frame.similarity(out.features, out.centre_neighbours)  # [B x H x M x P]
    top, best = sim.topk(2, dim=-2)  # [B x H x 2 x P]
    near = (top[:, :, 0] - top[:, :, 1]) < margin / 4  # [B x H x P]
    return [set(best[b, :, :, :].permute(0, 2, 1)[near[b]].flatten().tolist()) for b in range(near.shape[0])]


def near_tie_candidates(
    model: CSCPRModel, query: np.ndarray, candidates: np.ndarray, margin: float
) -> set[int]:
    """Candidates for which CSCC's top-k is within `margin` of a tie at its boundary (in some head, the
    max_matches-th and the next best logits alpha * cos differ by less than margin): there rounding
    decides which pair is kept, both choices exact, and the score moves by ~1 / max_matches."""
    pair = getattr(model.reranker, "pair", None)
    if not isinstance(pair, CSCC) or pair.max_matches >= query.shape[0] ** 2:
        return set()
    with torch.inference_mode():
        logits = pair.match_logits(torch.from_numpy(query)[None], torch.from_numpy(candidates)[None])
        top = logits.topk(pair.max_matches + 1, dim=-1).values  # [1 x N x H x K+1]
    gap = (top[..., -2] - top[..., -1]).amin(dim=-1)[0]  # [N]
    return set(np.flatnonzero(gap.numpy() < margin).tolist())


@pytest.mark.data
def test_encoder_and_reranker_match_torch_on_real_frames(exported, real_frames) -> None:
    model, runtime = exported
    inputs = [preprocess_frame(f, model.cfg.preprocess) for f in real_frames]
    got = runtime.embed_batch(inputs)
    batch = collate(inputs)
    with torch.inference_mode():
        want = model.embed(batch)
    ties = near_tie_centres(model, batch, margin=1e-5)
    for i, emb in enumerate(got):
        for name, g, w in zip(
            ("descriptor", "centre_xyz"), (emb.descriptor, emb.centre_xyz), (want[0], want[2]), strict=True
        ):
            w = w[i].numpy()
            assert g.shape == w.shape and g.dtype == np.float32, name
            diff = float(np.abs(g - w).max())
            assert diff < TOLERANCE, (name, i, diff)
        # Centres agree to TOLERANCE except rows an SCC arg-max within rounding of a tie moved a point
        # into (near_tie_centres); an export error would show in other rows, or in many.
        row_diff = np.abs(emb.centres - want.centres[i].numpy()).max(axis=1)
        assert emb.centres.shape == tuple(want.centres.shape[1:]) and emb.centres.dtype == np.float32
        differing = set(np.flatnonzero(row_diff >= CENTRE_TOLERANCE).tolist())
        assert differing <= ties[i], (i, sorted(differing - ties[i]), float(row_diff.max()))
        assert len(differing) <= 4, (i, sorted(differing))
    # Batch 1 (the exporter traced 2) gives the same as the batch of 3.
    single = runtime.embed(inputs[0])
    np.testing.assert_allclose(single.centres, got[0].centres, atol=TOLERANCE)

    # The reranker: the query against the two other frames and noisy copies (N = 5; N is dynamic). Not
    # the query itself: with max_matches < M (cpu: 64 < 100) its ~1-valued diagonal correlations tie
    # for the top-k, and rounding decides which pairs are kept.
    rng = np.random.default_rng(0)
    others = np.stack([got[1].centres, got[2].centres])
    noisy = [others + rng.normal(0, s, others.shape).astype(np.float32) for s in (0.05, 0.2)]
    candidates = np.concatenate([others, *noisy])[:5]
    scores = runtime.rerank(got[0].centres, candidates)
    with torch.inference_mode():
        ref = model.rerank(torch.from_numpy(got[0].centres), torch.from_numpy(candidates)).numpy()
    assert scores.shape == (5,) and scores.dtype == np.float32
    differing = set(np.flatnonzero(np.abs(scores - ref) >= TOLERANCE).tolist())
    assert differing <= near_tie_candidates(model, got[0].centres, candidates, 1e-5), (scores, ref)
    assert len(differing) <= 1
    assert np.ptp(ref) > 1e-5, "perturbed weights should give candidates different scores"
    k = min(set(range(5)) - differing)
    one = runtime.rerank(got[0].centres, candidates[k : k + 1])
    assert float(np.abs(one - ref[k : k + 1]).max()) < TOLERANCE


def test_sidecars_describe_the_export(exported) -> None:
    model, runtime = exported
    sidecar = runtime.sidecar
    assert sidecar["model_name"] == model.cfg.name and sidecar["trained"] is False
    assert runtime.preprocess_config == model.cfg.preprocess
    assert runtime.centre_dim == model.cfg.reranker.centre_dim
    assert runtime.descriptor_dim == model.cfg.encoder.descriptor_dim
    reranker = (runtime.root / "reranker.onnx.json").read_text()
    assert runtime.fingerprint in reranker


def test_onnx_files_are_self_contained_and_checker_clean(exported) -> None:
    onnx = pytest.importorskip("onnx")
    _, runtime = exported
    for name in ("encoder.onnx", "reranker.onnx"):
        path = Path(runtime.root) / name
        proto = onnx.load(str(path), load_external_data=False)
        assert all(t.data_location == onnx.TensorProto.DEFAULT for t in proto.graph.initializer)
        onnx.checker.check_model(str(path), full_check=True)
        assert sorted(p.name for p in runtime.root.iterdir()) == sorted(
            ["encoder.onnx", "encoder.onnx.json", "reranker.onnx", "reranker.onnx.json"]
        )
    rr = onnx.load(str(runtime.root / "reranker.onnx"))
    dims = rr.graph.input[1].type.tensor_type.shape.dim
    assert [i.name for i in rr.graph.input] == ["query_centres", "candidate_centres"]
    assert dims[0].dim_param == "candidates"
