"""ONNX Runtime sessions built from a RuntimeConfig, and checked against their sidecar's tensor specs."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import onnxruntime as ort

from service.runtime.config import RuntimeConfig
from service.runtime.errors import ModelFormatError, ModelLoadError
from service.runtime.model_files import GraphFile

# ONNX Runtime's type strings of the dtypes the sidecars name.
_ORT_TYPES = {"float32": "tensor(float)", "int64": "tensor(int64)"}


@dataclass(frozen=True)
class TensorSpec:
    """A graph input or output as the sidecar lists it: name, numpy dtype, shape (str = dynamic axis)."""

    name: str
    dtype: str
    shape: tuple[int | str, ...]


def session_options(cfg: RuntimeConfig) -> ort.SessionOptions:
    """SessionOptions with cfg's thread counts and spinning policy, sequential execution."""
    options = ort.SessionOptions()
    options.intra_op_num_threads = cfg.intra_op_threads
    options.inter_op_num_threads = cfg.inter_op_threads
    options.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    spin = "1" if cfg.allow_spinning else "0"
    options.add_session_config_entry("session.intra_op.allow_spinning", spin)
    options.add_session_config_entry("session.inter_op.allow_spinning", spin)
    options.log_severity_level = 3  # warnings about unused initialisers etc. are not the operator's business
    return options


def parse_specs(graph: GraphFile, key: str) -> tuple[TensorSpec, ...]:
    """The sidecar's "inputs" or "outputs" list as TensorSpecs; ModelFormatError when malformed."""
    specs = []
    for item in graph.sidecar[key]:
        try:
            shape = tuple(d if isinstance(d, str) else int(d) for d in item["shape"])
            spec = TensorSpec(str(item["name"]), str(item["dtype"]), shape)
        except (KeyError, TypeError, ValueError) as err:
            raise ModelFormatError(f"{graph.path}: malformed {key} entry {item!r} in its sidecar") from err
        if spec.dtype not in _ORT_TYPES:
            raise ModelFormatError(
                f"{graph.path}: sidecar {key} {spec.name} has unsupported dtype {spec.dtype}"
            )
        specs.append(spec)
    return tuple(specs)


def _matches(spec: TensorSpec, arg: Any) -> bool:
    if arg.name != spec.name or arg.type != _ORT_TYPES[spec.dtype] or len(arg.shape) != len(spec.shape):
        return False
    # A static size must agree where the graph states one; the exporter leaves some output sizes symbolic
    # (a str or None in ONNX Runtime), which the outputs' use then checks.
    return all(
        isinstance(s, str) or not isinstance(a, int) or s == a
        for s, a in zip(spec.shape, arg.shape, strict=True)
    )


def open_session(
    graph: GraphFile, cfg: RuntimeConfig
) -> tuple[Any, tuple[TensorSpec, ...], tuple[TensorSpec, ...]]:
    """An InferenceSession of graph's bytes with its input and output specs, which it must have exactly."""
    inputs, outputs = parse_specs(graph, "inputs"), parse_specs(graph, "outputs")
    unavailable = [p for p in cfg.providers if p not in ort.get_available_providers()]
    if unavailable:
        raise ModelLoadError(
            f"execution providers {unavailable} are not available in this onnxruntime "
            f"(available: {ort.get_available_providers()})"
        )
    try:
        session = ort.InferenceSession(graph.data, session_options(cfg), providers=list(cfg.providers))
    except Exception as err:  # onnxruntime raises its own exception types (Fail, InvalidGraph, ...)
        raise ModelFormatError(f"{graph.path}: ONNX Runtime cannot load this graph: {err}") from err
    for kind, specs, args in (
        ("input", inputs, session.get_inputs()),
        ("output", outputs, session.get_outputs()),
    ):
        if len(specs) != len(args) or not all(_matches(s, a) for s, a in zip(specs, args, strict=True)):
            have = [(a.name, a.type, a.shape) for a in args]
            raise ModelFormatError(
                f"{graph.path}: the graph's {kind}s {have} are not those its sidecar lists"
            )
    return session, inputs, outputs
