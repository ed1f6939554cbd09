"""Frozen config dataclasses <-> JSON-ready dicts, round-trip exact (checkpoints, ONNX sidecars).

    data = config_to_dict(cfg)                       # nested dicts, tuples as lists
    cfg2 = config_from_dict(ModelConfig, data)      # == cfg
    canonical_json(cfg)                              # sorted keys, no spaces: the fingerprint's input

Nested dataclasses are rebuilt from the field annotations; JSON lists become tuples (every sequence
field of this project's configs is a tuple). Unknown keys are an error, so a config written by a newer
version is refused rather than half read; missing keys take the field's default, so a config written
before a field was added still loads (the default then must be the old behaviour).
"""

from __future__ import annotations

import dataclasses
import json
import typing
from typing import Any, TypeVar

T = TypeVar("T")


class ConfigFormatError(ValueError):
    """A dict that does not describe the requested config dataclass."""


def config_to_dict(cfg: object) -> dict[str, Any]:
    """A (nested) dataclass instance -> dict of JSON types (tuples become lists)."""
    if not dataclasses.is_dataclass(cfg) or isinstance(cfg, type):
        raise TypeError(f"expected a dataclass instance, got {type(cfg).__name__}")
    return json.loads(json.dumps(dataclasses.asdict(cfg)))


def canonical_json(cfg: object) -> str:
    """The config as compact JSON with sorted keys: equal configs give equal strings."""
    return json.dumps(config_to_dict(cfg), sort_keys=True, separators=(",", ":"))


def _tuples(value: Any) -> Any:
    if isinstance(value, list):
        return tuple(_tuples(v) for v in value)
    return value


def config_from_dict(cls: type[T], data: Any, where: str = "config") -> T:
    """Rebuild dataclass `cls` from config_to_dict's output; ConfigFormatError on unknown keys or bad values."""
    if not isinstance(data, dict):
        raise ConfigFormatError(f"{where}: expected an object for {cls.__name__}, got {type(data).__name__}")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise ConfigFormatError(f"{where}: unknown {cls.__name__} fields {unknown}")
    kwargs: dict[str, Any] = {}
    for name, value in data.items():
        kind = hints.get(name)
        if isinstance(kind, type) and dataclasses.is_dataclass(kind):
            kwargs[name] = config_from_dict(kind, value, f"{where}.{name}")
        else:
            kwargs[name] = _tuples(value)
    try:
        return cls(**kwargs)
    except (TypeError, ValueError) as err:
        raise ConfigFormatError(f"{where}: invalid {cls.__name__}: {err}") from err
