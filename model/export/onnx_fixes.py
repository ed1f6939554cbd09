"""Post-export rewrites of an ONNX model that ONNX Runtime needs."""

from __future__ import annotations

import onnx


def inline_initializer_identities(model: onnx.ModelProto) -> int:
    """Make consumers of `Identity(initializer)` read the initializer directly; drop those Identities.

    The TorchScript exporter deduplicates parameters with equal values (an untrained model's GroupNorm
    weights, layer scales) into Identity nodes of one initializer, and ONNX Runtime 1.32's
    EliminateIdentity pass then leaves consumers pointing at a name nothing produces ("Node input ... is
    not a graph input, initializer, or output of a previous node"), although the model is valid ONNX.
    Identities that produce a graph output stay. Edits `model` in place; returns how many were removed.
    """
    graph = model.graph
    inits = {t.name for t in graph.initializer}
    outputs = {o.name for o in graph.output}
    alias = {
        n.output[0]: n.input[0]
        for n in graph.node
        if n.op_type == "Identity" and n.input[0] in inits and n.output[0] not in outputs
    }
    keep = [n for n in graph.node if not (n.op_type == "Identity" and n.output[0] in alias)]
    for node in keep:
        for i, name in enumerate(node.input):
            if name in alias:
                node.input[i] = alias[name]
    removed = len(graph.node) - len(keep)
    del graph.node[:]
    graph.node.extend(keep)
    return removed
