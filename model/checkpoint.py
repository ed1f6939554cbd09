"""Checkpoints that carry their own ModelConfig: save, load (torch.load(weights_only=True)), rebuild.

    save_checkpoint(path, model, metadata={"step": 1200})
    ckpt = read_checkpoint(path)          # Checkpoint(config, state_dict, metadata, fingerprint)
    model = load_model(path)              # CSCPRModel in eval mode

File layout (a torch.save'd dict of plain types and tensors, so weights_only loading needs no
allow-listed classes):

    format          "placerec-checkpoint"
    format_version  1
    config          the ModelConfig as JSON text (model.config_json; architecture + preprocessing)
    state_dict      {name: tensor} of CSCPRModel
    fingerprint     model.fingerprint of (config, state_dict), checked on reading
    metadata        JSON text of caller data (training step, metrics, ...), never needed to rebuild

The config travels as text rather than nested dicts so that what is hashed and what is stored are the
same canonical string.
"""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch

from model.config_json import canonical_json, config_from_dict
from model.cscpr import CSCPRModel
from model.fingerprint import model_fingerprint
from model.variants import ModelConfig

FORMAT = "placerec-checkpoint"
FORMAT_VERSION = 1


class CheckpointError(ValueError):
    """A file that is not a readable placerec checkpoint, or whose contents disagree with themselves."""


@dataclass(frozen=True)
class Checkpoint:
    """The contents of a checkpoint file.

    config: the ModelConfig the weights belong to.
    state_dict: CSCPRModel's state dict (CPU tensors).
    metadata: what the writer added (JSON types).
    fingerprint: sha256 of config and weights (model.fingerprint), equal to the exported graphs'.
    """

    config: ModelConfig
    state_dict: dict[str, torch.Tensor]
    metadata: dict[str, Any] = field(default_factory=dict)
    fingerprint: str = ""

    def build(self) -> CSCPRModel:
        """A CSCPRModel with these weights, in eval mode (strict loading: every key must match)."""
        model = CSCPRModel(self.config)
        model.load_state_dict(self.state_dict, strict=True)
        return model.eval()


def save_checkpoint(path: str | Path, model: CSCPRModel, metadata: Mapping[str, Any] | None = None) -> Path:
    """Write model (its cfg and weights) to path atomically (temp file + rename); returns path."""
    path = Path(path)
    state = {k: v.detach().to("cpu").clone() for k, v in model.state_dict().items()}
    payload = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "config": canonical_json(model.cfg),
        "state_dict": state,
        "fingerprint": model_fingerprint(model.cfg, state),
        "metadata": json.dumps(dict(metadata or {}), sort_keys=True),
    }
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            torch.save(payload, fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, 0o644)  # mkstemp makes 0600
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def read_checkpoint(path: str | Path) -> Checkpoint:
    """Read and check a checkpoint (weights_only=True: no code runs). Raises CheckpointError, FileNotFoundError."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint {path} not found")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # unpickling errors come in many types
        raise CheckpointError(f"{path} is not a readable torch checkpoint: {err}") from err
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        raise CheckpointError(f"{path} is not a placerec checkpoint (no format={FORMAT!r} entry)")
    if payload.get("format_version") != FORMAT_VERSION:
        raise CheckpointError(
            f"{path}: checkpoint format version {payload.get('format_version')} is not supported "
            f"(this placerec reads version {FORMAT_VERSION})"
        )
    try:
        config = config_from_dict(ModelConfig, json.loads(payload["config"]))
        metadata = json.loads(payload.get("metadata", "{}"))
        state = dict(payload["state_dict"])
    except (KeyError, TypeError, ValueError) as err:
        raise CheckpointError(f"{path}: malformed checkpoint: {err}") from err
    fingerprint = model_fingerprint(config, state)
    if payload.get("fingerprint") != fingerprint:
        raise CheckpointError(
            f"{path}: stored fingerprint {payload.get('fingerprint')} does not match its contents "
            f"({fingerprint}); the file is corrupt or was edited"
        )
    return Checkpoint(config=config, state_dict=state, metadata=metadata, fingerprint=fingerprint)


def load_model(path: str | Path) -> CSCPRModel:
    """The CSCPRModel stored at path, in eval mode."""
    return read_checkpoint(path).build()
