"""The fingerprint of a model: sha256 of its config and weights, the identity the map store records.

A map's centres and descriptors are only comparable with those of the model that encoded them, so the
store keeps the fingerprint of that model and the service refuses a map with another one. Both ONNX
graphs of a model carry the same fingerprint in their sidecars (model.export), and so does nothing
else: the bytes of an ONNX file depend on the exporter version, the fingerprint does not.

    fingerprint = sha256( "placerec-model-v1\\n" + canonical config JSON + "\\n"
                          + for each state-dict entry, sorted by name:
                            name "\\n" dtype "\\n" shape "\\n" raw little-endian bytes )
"""

from __future__ import annotations

import hashlib
from collections.abc import Mapping

import torch

from model.config_json import canonical_json

_DOMAIN = b"placerec-model-v1\n"


def model_fingerprint(cfg: object, state_dict: Mapping[str, torch.Tensor]) -> str:
    """sha256 hex digest of a config dataclass and a state dict (see the module docstring)."""
    digest = hashlib.sha256(_DOMAIN)
    digest.update(canonical_json(cfg).encode())
    digest.update(b"\n")
    for name in sorted(state_dict):
        tensor = state_dict[name].detach().to("cpu").contiguous()
        digest.update(f"{name}\n{str(tensor.dtype).removeprefix('torch.')}\n{tuple(tensor.shape)}\n".encode())
        # uint8 view: raw bytes of any dtype (numpy has no bfloat16); x86 and ARM are little-endian.
        digest.update(tensor.reshape(-1).view(torch.uint8).numpy().tobytes())
    return digest.hexdigest()
