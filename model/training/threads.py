"""torch's intra-op thread count, set by the CLIs (which never import torch themselves)."""

from __future__ import annotations

import platform

import torch


def set_threads(threads: int) -> int:
    """Use `threads` intra-op threads (0 leaves torch's default); returns the count in effect."""
    if threads > 0:
        torch.set_num_threads(threads)
    return torch.get_num_threads()


def host_info() -> dict[str, object]:
    """Machine, Python and torch versions and thread count, for reports."""
    return {
        "machine": platform.machine(),
        "processor": platform.processor(),
        "python": platform.python_version(),
        "torch": torch.__version__,
        "threads": torch.get_num_threads(),
    }
