"""Both halves of every reranker export to ONNX (opset 17) and run in ONNX Runtime with a dynamic
candidate count (score) and batch (frame_features)."""

from __future__ import annotations

import dataclasses
import warnings
from pathlib import Path

import pytest
import torch
from torch import nn

from model.rerankers import KINDS, Reranker, build_reranker

ort = pytest.importorskip("onnxruntime")
pytest.importorskip("onnx")


class _FrameFeatures(nn.Module):
    def __init__(self, reranker: Reranker) -> None:
        super().__init__()
        self.reranker = reranker

    def forward(self, tap: torch.Tensor, centre_nbrs: torch.Tensor) -> torch.Tensor:
        return self.reranker.frame_features(tap, centre_nbrs)


def _export(module: nn.Module, args: tuple, names: list[str], dynamic: dict, path: Path) -> None:
    with warnings.catch_warnings(), torch.no_grad():
        warnings.simplefilter("ignore")  # tracer warnings about Python-int sizes
        torch.onnx.export(
            module,
            args,
            str(path),
            input_names=names,
            output_names=["out"],
            dynamic_axes=dynamic,
            opset_version=17,
            dynamo=False,
        )


@pytest.mark.parametrize(("kind", "impl"), [(k, "fast") for k in KINDS] + [("cscc", "naive")])
def test_export_and_run(rr, tmp_path: Path, kind: str, impl: str) -> None:
    cfg = dataclasses.replace(rr.small, kind=kind, cscc_impl=impl)
    reranker = rr.randomize(build_reranker(cfg), seed=6).eval()
    tap, nbrs = rr.tap(cfg, 2, rr.small_points, seed=6)
    frame_path, score_path = tmp_path / "frame.onnx", tmp_path / "score.onnx"
    _export(
        _FrameFeatures(reranker),
        (tap, nbrs),
        ["tap", "centre_nbrs"],
        {"tap": {0: "B"}, "centre_nbrs": {0: "B"}, "out": {0: "B"}},
        frame_path,
    )
    q, c = rr.centres(cfg, 1, 3, seed=6)
    _export(reranker, (q, c), ["query", "candidates"], {"candidates": {1: "N"}, "out": {1: "N"}}, score_path)

    frame = ort.InferenceSession(str(frame_path), providers=["CPUExecutionProvider"])
    tap5, nbrs5 = rr.tap(cfg, 5, rr.small_points, seed=7)
    (centres,) = frame.run(None, {"tap": tap5.numpy(), "centre_nbrs": nbrs5.numpy()})
    with torch.no_grad():
        torch.testing.assert_close(
            torch.from_numpy(centres), reranker.frame_features(tap5, nbrs5), rtol=1e-4, atol=1e-5
        )
    score = ort.InferenceSession(str(score_path), providers=["CPUExecutionProvider"])
    for n in (1, 2, 6):  # exported with N = 3
        q, c = rr.centres(cfg, 1, n, seed=n)
        (scores,) = score.run(None, {"query": q.numpy(), "candidates": c.numpy()})
        with torch.no_grad():
            torch.testing.assert_close(torch.from_numpy(scores), reranker(q, c), rtol=1e-4, atol=1e-5)
