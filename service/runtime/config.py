"""RuntimeConfig: how the serving runtime runs the ONNX graphs (threads, providers, checks)."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class RuntimeConfig:
    """ONNX Runtime session settings, the same for the encoder and the reranker session.

    intra_op_threads: threads inside one operator. 1 by default: a service answers concurrent requests
        on several sessions' calls at once, and the reranker's small operators gain nothing from a second
        thread (bench/bench_rerank.py); 2 halves the encoder's latency on an idle 2-core machine.
    inter_op_threads: threads across independent operators (the graphs are sequential; 1).
    allow_spinning: let idle pool threads spin waiting for work. Off: spinning burns a core that other
        requests and the index need, for a few hundred microseconds saved per call.
    providers: execution providers, explicit (ONNX Runtime would otherwise pick whatever is installed).
    verify_sha256: hash each graph on loading and compare it with its sidecar's file_sha256.
    max_batch: embed_batch runs the encoder on at most this many frames per call (bounds memory).
    """

    intra_op_threads: int = 1
    inter_op_threads: int = 1
    allow_spinning: bool = False
    providers: tuple[str, ...] = ("CPUExecutionProvider",)
    verify_sha256: bool = True
    max_batch: int = 16

    def __post_init__(self) -> None:
        # 0 would mean "one thread per core" to ONNX Runtime: refuse it rather than oversubscribe silently.
        if self.intra_op_threads < 1 or self.inter_op_threads < 1:
            raise ValueError(
                f"thread counts must be >= 1, got intra_op_threads={self.intra_op_threads}, "
                f"inter_op_threads={self.inter_op_threads}"
            )
        if not self.providers:
            raise ValueError("providers must name at least one execution provider")
        if self.max_batch < 1:
            raise ValueError(f"max_batch must be >= 1, got {self.max_batch}")
