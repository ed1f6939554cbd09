"""The encoder exports to ONNX (TorchScript exporter, opset 17, dynamic batch) and ONNX Runtime agrees."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pytest
import torch

from model.batch import collate_arrays
from model.encoders.poco import PoCoEncoder
from model.geometry.preprocess import NetworkInput
from model.variants import get_variant

ort = pytest.importorskip("onnxruntime")
onnx = pytest.importorskip("onnx")


def inline_initializer_identities(path: Path) -> None:
    """Rewrite consumers of `Identity(initializer)` to read the initializer, and drop those Identities.

    The TorchScript exporter deduplicates parameters with equal values (an untrained model's GroupNorm
    weights, layer scales) into Identity nodes of one initializer, and ONNX Runtime 1.32's
    EliminateIdentity pass then leaves consumers pointing at a name nothing produces ("Invalid model.
    Node input ... is not a graph input, initializer, or output of a previous node"). The model is valid
    ONNX (onnx.checker passes); the exporter of this project should apply this rewrite.
    """
    model = onnx.load(str(path))
    graph = model.graph
    inits = {t.name for t in graph.initializer}
    alias = {n.output[0]: n.input[0] for n in graph.node if n.op_type == "Identity" and n.input[0] in inits}
    outputs = {o.name for o in graph.output}
    keep = [n for n in graph.node if not (n.op_type == "Identity" and n.output[0] in alias
                                           and n.output[0] not in outputs)]  # fmt: skip
    for node in keep:
        for i, name in enumerate(node.input):
            if name in alias and name not in outputs:
                node.input[i] = alias[name]
    del graph.node[:]
    graph.node.extend(keep)
    onnx.save(model, str(path))


@pytest.mark.slow
def test_test_variant_exports_with_a_dynamic_batch(
    tmp_path: Path, batch2: dict[str, torch.Tensor], frames: list[NetworkInput]
) -> None:
    torch.manual_seed(0)
    encoder = PoCoEncoder(get_variant("test").encoder)
    encoder.forward_batch(batch2)  # running statistics
    encoder.eval()
    path = tmp_path / "encoder.onnx"
    names = list(encoder.input_names)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # TracerWarnings: non-batch sizes are constants on purpose
        torch.onnx.export(
            encoder,
            tuple(batch2[k] for k in names),
            str(path),
            input_names=names,
            output_names=list(encoder.output_names),
            dynamic_axes={k: {0: "batch"} for k in (*names, *encoder.output_names)},
            opset_version=17,
            dynamo=False,
        )
    inline_initializer_identities(path)
    onnx.checker.check_model(onnx.load(str(path)), full_check=True)
    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    for group in (frames, frames[:1]):
        arrays = collate_arrays(group)
        got = session.run(None, {k: arrays[k] for k in names})
        with torch.inference_mode():
            want = encoder.forward_batch({k: torch.from_numpy(v) for k, v in arrays.items()})
        for g, w in zip(got, want, strict=True):
            assert g.shape == tuple(w.shape)
            np.testing.assert_allclose(g, w.numpy(), atol=2e-5, rtol=1e-4)
