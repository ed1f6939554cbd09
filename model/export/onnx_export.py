"""Export a CSCPRModel to a model folder (two ONNX graphs with sidecars): a pipeline step `main(cfg) -> Path`.

    main(ExportConfig(out_dir=Path("models/cpu"), variant="cpu"))          # random init (tests, benches)
    main(ExportConfig(out_dir=Path("models/cpu"), checkpoint=Path("runs/cpu/best.pt")))
    export_model_dir(model, Path("models/cpu"))                              # an in-memory model

writes out_dir/encoder.onnx, out_dir/reranker.onnx and their `.onnx.json` sidecars (model.export.sidecar)
and returns out_dir; from a checkpoint it also copies the checkpoint to out_dir/checkpoint.pt. The
sidecars say `"trained": false` for a randomly initialised variant (its scores mean nothing). A graph
whose sidecar already names this model's fingerprint and whose bytes match is left alone (force=True
re-exports). service.runtime reads the folder (its package docstring describes the layout).

Graphs (model.export.graphs): the TorchScript exporter (dynamo=False) at opset 17, weights embedded in
the file (no external data; the paper model is ~120 MB, far below protobuf's 2 GB), constant folding on
(it folds the eval-mode BatchNorms into their Linears), the batch of the encoder and the candidate count
of the reranker dynamic. Traced with 2 frames and 3 candidates, so no size 1 is baked in. Each graph
passes onnx.checker (full check) and, when ONNX Runtime is installed and verify is on, is run on
synthetic frames against the torch model; the largest difference is written into the sidecar and an
export that exceeds `tolerance` fails.
"""

from __future__ import annotations

import logging
import os
import shutil
import tempfile
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import onnx
import torch
from torch import nn

from model.checkpoint import CheckpointError, read_checkpoint, save_checkpoint
from model.config_json import config_to_dict
from model.cscpr import CSCPRModel
from model.export.graphs import (
    EncoderGraph,
    RerankerGraph,
    TensorSpec,
    encoder_input_specs,
    encoder_output_specs,
    example_centres,
    reranker_input_specs,
    reranker_output_specs,
)
from model.export.onnx_fixes import inline_initializer_identities
from model.export.samples import sample_inputs
from model.export.sidecar import (
    CHECKPOINT_FILE,
    ENCODER_FILE,
    FORMAT,
    FORMAT_VERSION,
    RERANKER_FILE,
    file_sha256,
    is_finished,
    sidecar_path,
    write_json_atomic,
)
from model.fingerprint import model_fingerprint
from model.geometry.network_feed import collate_arrays
from model.ranking import RankingConfig
from model.variants import get_variant

log = logging.getLogger(__name__)

OPSET = 17


@dataclass(frozen=True)
class ExportConfig:
    """What to export and where.

    out_dir: folder of the two graphs and their sidecars (created).
    checkpoint: a model.checkpoint file (copied to out_dir/checkpoint.pt); or
    variant: a registered model variant, randomly initialised with `seed` (tests and benchmarks only:
        its scores mean nothing; the sidecars say "trained": false).
    Both: the checkpoint's weights on the variant's input (build_model); main() needs at least one,
    export_model_dir() takes the model itself and neither.
    opset: ONNX opset (17: LayerNormalization, ScatterElements with reduction).
    force: re-export even when the folder already holds this model's graphs.
    verify: run the graphs in ONNX Runtime on synthetic frames and compare them to torch.
    tolerance: largest accepted absolute difference of any output in that check.
    ranking: how the service orders reranked candidates (model.ranking), written into the reranker's
        sidecar; it changes neither graph nor the model's fingerprint, so maps stay valid across it.
    """

    out_dir: Path
    checkpoint: Path | None = None
    variant: str | None = None
    seed: int = 0
    opset: int = OPSET
    force: bool = False
    verify: bool = True
    tolerance: float = 1e-4
    ranking: RankingConfig = field(default_factory=RankingConfig)


def build_model(cfg: ExportConfig) -> tuple[CSCPRModel, dict[str, Any]]:
    """The model to export (eval mode) and the sidecar's "source" entry.

    checkpoint and variant together: the checkpoint's weights on the variant's input (its networks must
    be the checkpoint's: every weight loads unchanged, else CheckpointError); a new model, so a new
    fingerprint.
    """
    if cfg.checkpoint is not None and cfg.variant is not None:
        ckpt = read_checkpoint(cfg.checkpoint)
        model = CSCPRModel(get_variant(cfg.variant))
        try:
            model.load_state_dict(ckpt.state_dict, strict=True)
        except RuntimeError as err:
            raise CheckpointError(
                f"the weights of {cfg.checkpoint} do not fit variant {cfg.variant!r}'s networks: {err}"
            ) from err
        source = {"checkpoint": str(cfg.checkpoint), "variant": cfg.variant, "weights_of": ckpt.fingerprint}
        return model.eval(), source
    if cfg.checkpoint is not None:
        return read_checkpoint(cfg.checkpoint).build(), {"checkpoint": str(cfg.checkpoint), "variant": None}
    if cfg.variant is None:
        raise ValueError("give one of checkpoint and variant")
    torch.manual_seed(cfg.seed)
    model = CSCPRModel(get_variant(cfg.variant)).eval()
    return model, {"checkpoint": None, "variant": cfg.variant, "seed": cfg.seed}


def _trace_to_file(
    module: nn.Module,
    args: tuple[torch.Tensor, ...],
    inputs: tuple[TensorSpec, ...],
    outputs: tuple[TensorSpec, ...],
    path: Path,
    opset: int,
) -> None:
    """torch.onnx.export with named inputs/outputs and the str axes of the specs dynamic, then fixed up."""
    dynamic = {
        spec.name: {axis: dim for axis, dim in enumerate(spec.shape) if isinstance(dim, str)}
        for spec in (*inputs, *outputs)
    }
    dynamic = {name: axes for name, axes in dynamic.items() if axes}
    with warnings.catch_warnings(), torch.no_grad():
        # TracerWarnings: every non-batch size is a constant of the model on purpose (gather.static_sizes).
        warnings.simplefilter("ignore")
        torch.onnx.export(
            module,
            args,
            str(path),
            input_names=[s.name for s in inputs],
            output_names=[s.name for s in outputs],
            dynamic_axes=dynamic,
            opset_version=opset,
            do_constant_folding=True,
            dynamo=False,
        )
    proto = onnx.load(str(path))
    inline_initializer_identities(proto)
    proto.producer_name = "placerec"
    onnx.save(proto, str(path))  # under 2 GB: initialisers stay inside the file
    onnx.checker.check_model(str(path), full_check=True)


def _session(path: Path) -> Any | None:
    try:
        import onnxruntime as ort
    except ImportError:
        return None
    return ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])


def _max_diff(got: list[np.ndarray], want: tuple[torch.Tensor, ...], path: Path, tolerance: float) -> float:
    worst = 0.0
    for g, w in zip(got, want, strict=True):
        if g.shape != tuple(w.shape):
            raise RuntimeError(f"{path.name}: ONNX Runtime output shape {g.shape} != torch {tuple(w.shape)}")
        worst = max(worst, float(np.abs(g - w.numpy()).max()) if g.size else 0.0)
    if not worst <= tolerance:
        raise RuntimeError(f"{path.name}: ONNX Runtime differs from torch by {worst:.3g} > {tolerance:.3g}")
    return worst


def _sidecar(
    model: CSCPRModel,
    graph: str,
    path: Path,
    fingerprint: str,
    inputs: tuple[TensorSpec, ...],
    outputs: tuple[TensorSpec, ...],
    source: dict[str, Any],
    trained: bool,
    opset: int,
    verification: dict[str, Any] | None,
    ranking: RankingConfig | None = None,
) -> dict[str, Any]:
    from importlib.metadata import PackageNotFoundError, version

    try:
        placerec_version = version("placerec")
    except PackageNotFoundError:
        placerec_version = "unknown"
    return {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "graph": graph,
        "file": path.name,
        "file_sha256": file_sha256(path),
        "fingerprint": fingerprint,
        "model_name": model.cfg.name,
        "config": config_to_dict(model.cfg),
        "opset": opset,
        "inputs": [s.to_dict() for s in inputs],
        "outputs": [s.to_dict() for s in outputs],
        "source": source,
        "trained": trained,
        "producer": {"placerec": placerec_version, "torch": torch.__version__, "onnx": onnx.__version__},
        "verification": verification,
        **({} if ranking is None else {"ranking": config_to_dict(ranking)}),
    }


def export_encoder(
    model: CSCPRModel,
    path: Path,
    fingerprint: str,
    source: dict[str, Any],
    trained: bool,
    cfg: ExportConfig,
) -> Path:
    """Write the encoder graph (encoder + SCC + centre coordinates) and its sidecar to path."""
    inputs, outputs = encoder_input_specs(model), encoder_output_specs(model)
    pre = model.cfg.preprocess
    # The graph is fed tables as wide as the encoder reads them; it is checked against the model fed the
    # full tables training uses, so a narrowed table that is not the full one's prefix fails the export.
    frames = sample_inputs(pre, count=3, seed=cfg.seed, widths=model.cfg.encoder.table_widths(pre.pyramid))
    full_frames = sample_inputs(pre, count=3, seed=cfg.seed)
    arrays = collate_arrays(frames[:2])
    args = tuple(torch.from_numpy(arrays[s.name]) for s in inputs)
    tmp = _temp_path(path)
    try:
        _trace_to_file(EncoderGraph(model).eval(), args, inputs, outputs, tmp, cfg.opset)
        verification = None
        session = _session(tmp) if cfg.verify else None
        if session is not None:
            worst = 0.0
            for group in (slice(2, 3), slice(0, 3)):  # batch sizes 1 and 3: neither is the traced 2
                feed, full = collate_arrays(frames[group]), collate_arrays(full_frames[group])
                with torch.no_grad():
                    want = tuple(model.embed({k: torch.from_numpy(v) for k, v in full.items()}))
                got = session.run([s.name for s in outputs], {s.name: feed[s.name] for s in inputs})
                worst = max(worst, _max_diff(got, want, path, cfg.tolerance))
            verification = {"frames": len(frames), "max_abs_diff": worst, "tolerance": cfg.tolerance}
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    sidecar = _sidecar(
        model, "encoder", path, fingerprint, inputs, outputs, source, trained, cfg.opset, verification
    )
    write_json_atomic(sidecar_path(path), sidecar)
    return path


def export_reranker(
    model: CSCPRModel,
    path: Path,
    fingerprint: str,
    source: dict[str, Any],
    trained: bool,
    cfg: ExportConfig,
) -> Path:
    """Write the reranker graph (one query against N candidates) and its sidecar to path."""
    inputs, outputs = reranker_input_specs(model), reranker_output_specs(model)
    tmp = _temp_path(path)
    try:
        _trace_to_file(
            RerankerGraph(model).eval(), example_centres(model, 3, cfg.seed), inputs, outputs, tmp, cfg.opset
        )
        verification = None
        session = _session(tmp) if cfg.verify else None
        if session is not None:
            worst = 0.0
            for n in (1, 7):
                query, candidates = example_centres(model, n, cfg.seed + n)
                with torch.no_grad():
                    want = (model.rerank(query, candidates),)
                got = session.run(
                    ["scores"], {"query_centres": query.numpy(), "candidate_centres": candidates.numpy()}
                )
                worst = max(worst, _max_diff(got, want, path, cfg.tolerance))
            verification = {"candidates": [1, 7], "max_abs_diff": worst, "tolerance": cfg.tolerance}
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    sidecar = _sidecar(
        model,
        "reranker",
        path,
        fingerprint,
        inputs,
        outputs,
        source,
        trained,
        cfg.opset,
        verification,
        ranking=cfg.ranking,
    )
    write_json_atomic(sidecar_path(path), sidecar)
    return path


def _temp_path(path: Path) -> Path:
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    os.chmod(tmp, 0o644)  # mkstemp makes 0600; a serving container may run as another user
    return Path(tmp)


def export_model(
    model: CSCPRModel, cfg: ExportConfig, source: dict[str, Any] | None = None, trained: bool = True
) -> Path:
    """Export `model` (whatever cfg.checkpoint / cfg.variant say) into cfg.out_dir; skips finished graphs.

    trained: written into both sidecars; False for a random initialisation.
    """
    model = model.eval()
    out = Path(cfg.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    fingerprint = model_fingerprint(model.cfg, model.state_dict())
    source = dict(source or {})
    for name, export in ((ENCODER_FILE, export_encoder), (RERANKER_FILE, export_reranker)):
        path = out / name
        ranking = config_to_dict(cfg.ranking) if name == RERANKER_FILE else None
        if not cfg.force and is_finished(path, fingerprint, trained, ranking):
            log.info("%s: already exported for model %s, skipped", path, fingerprint[:12])
            continue
        log.info("exporting %s", path)
        export(model, path, fingerprint, source, trained, cfg)
    return out


def export_model_dir(
    model: CSCPRModel,
    out_dir: Path,
    trained: bool = True,
    checkpoint: Path | None = None,
    force: bool = False,
    verify: bool = True,
    ranking: RankingConfig | None = None,
) -> Path:
    """Write `model` as a model folder (encoder.onnx, reranker.onnx, sidecars) into out_dir; returns it.

    trained: False marks a random initialisation in the sidecars. ranking: see ExportConfig.
    checkpoint: the file the weights came from, named in the sidecars and copied to
    out_dir/checkpoint.pt (it must hold this model: a checkpoint whose fingerprint differs is refused).
    """
    cfg = ExportConfig(out_dir=Path(out_dir), force=force, verify=verify, ranking=ranking or RankingConfig())
    source: dict[str, Any] = {"checkpoint": None if checkpoint is None else str(checkpoint), "variant": None}
    if checkpoint is not None:
        stored = read_checkpoint(checkpoint).fingerprint
        if stored != model_fingerprint(model.cfg, model.state_dict()):
            raise ValueError(f"checkpoint {checkpoint} holds model {stored[:12]}, not the model exported")
    out = export_model(model, cfg, source, trained)
    if checkpoint is not None:
        _copy_checkpoint(Path(checkpoint), out / CHECKPOINT_FILE)
    return out


def _copy_checkpoint(src: Path, dst: Path) -> None:
    """Copy through a temp file and a rename, so a reader never sees half a checkpoint."""
    if dst.exists() and dst.resolve() == src.resolve():
        return
    tmp = _temp_path(dst)
    try:
        shutil.copyfile(src, tmp)
        os.replace(tmp, dst)
    finally:
        tmp.unlink(missing_ok=True)


def main(cfg: ExportConfig) -> Path:
    """Pipeline step: build the model named by cfg and export it as a model folder into cfg.out_dir."""
    model, source = build_model(cfg)
    out = export_model(model, cfg, source, trained=cfg.checkpoint is not None)
    if cfg.checkpoint is not None and cfg.variant is not None:
        # The weights now belong to another config: the folder's checkpoint is that model, not a copy.
        metadata = {
            "weights_from": str(cfg.checkpoint),
            "weights_of": source["weights_of"],
            "variant": cfg.variant,
        }
        save_checkpoint(out / CHECKPOINT_FILE, model, metadata)
    elif cfg.checkpoint is not None:
        _copy_checkpoint(Path(cfg.checkpoint), out / CHECKPOINT_FILE)
    return out
