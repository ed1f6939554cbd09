"""Progress bars for the long steps: tqdm on stderr, off when stderr is not a terminal (CI logs stay clean)."""

from __future__ import annotations

import sys
from collections.abc import Iterable
from typing import Any, TypeVar

T = TypeVar("T")


def progress(iterable: Iterable[T], enabled: bool | None, **kwargs: Any) -> Iterable[T]:
    """tqdm(iterable) on stderr; enabled None = only on a terminal, False = the plain iterable."""
    if enabled is False or (enabled is None and not sys.stderr.isatty()):
        return iterable
    from tqdm import tqdm

    return tqdm(iterable, file=sys.stderr, dynamic_ncols=True, **kwargs)
