"""Joining a Ray cluster, or starting a small local one sized for this machine.

Ray registers the node under the host's interface address; on a machine whose interfaces other hosts
cannot reach (or in a namespace with loopback only, as the tests run it) a local cluster still works,
because every Ray process then talks over that same address.
"""

from __future__ import annotations

import os
from dataclasses import dataclass


@dataclass(frozen=True)
class RaySessionConfig:
    """Where Ray runs: `address` ("auto", "ray://HOST:10001", "HOST:6379") joins a cluster; None starts a
    local one with `num_cpus` logical CPUs and an object store of `object_store_mb` MiB."""

    address: str | None = None
    num_cpus: int | None = None
    object_store_mb: int = 128

    @property
    def local(self) -> bool:
        return self.address is None


def start_ray(config: RaySessionConfig) -> None:
    """`ray.init` for `config` (idempotent: an already connected driver is kept)."""
    import ray

    if ray.is_initialized():
        return
    # The serving replicas and batch actors run our code from this checkout/install; the workers find it
    # through PYTHONPATH like the driver does (a cluster's image has it installed).
    common = {"logging_level": "warning", "log_to_driver": True}
    if config.local:
        ray.init(
            num_cpus=config.num_cpus or os.cpu_count() or 1,
            # The object store holds the frames in flight only; Ray's minimum is 75 MiB.
            object_store_memory=max(config.object_store_mb, 80) * 1024 * 1024,
            include_dashboard=False,
            **common,
        )
    else:
        ray.init(address=config.address, **common)


def stop_ray() -> None:
    """Disconnect: a local cluster this process started stops with it, a joined one keeps running."""
    import ray

    if ray.is_initialized():
        ray.shutdown()
