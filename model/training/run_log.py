"""The JSON-lines training log (one object per line, flushed) and its PNG loss curves."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any


class RunLog:
    """Appends events to <run>/log.jsonl; each event is a dict with an "event" key."""

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)

    def write(self, event: str, **fields: Any) -> None:
        with self.path.open("a", encoding="utf-8") as fh:
            fh.write(json.dumps({"event": event, **fields}, sort_keys=True) + "\n")

    def read(self) -> list[dict[str, Any]]:
        if not self.path.is_file():
            return []
        return [json.loads(line) for line in self.path.read_text(encoding="utf-8").splitlines() if line]


def plot_curves(log: RunLog, out: Path) -> Path | None:
    """Loss per stage over steps and validation Recall@1 over steps -> out (PNG); None without steps."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    events = log.read()
    steps = [e for e in events if e["event"] == "step"]
    if not steps:
        return None
    vals = [e for e in events if e["event"] == "val"]
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    for stage in dict.fromkeys(e["stage"] for e in steps):
        xs = [e["total_step"] for e in steps if e["stage"] == stage]
        for key in ("global", "rerank"):
            ys = [e.get(key) for e in steps if e["stage"] == stage]
            if any(y is not None for y in ys):
                axes[0].plot(xs, ys, label=f"{stage}: {key} loss")
    axes[0].set_xlabel("step")
    axes[0].set_yscale("log")
    axes[0].set_title("training loss (mean over the last log interval)")
    axes[0].legend(fontsize=8)
    for key in ("global_r1", "rerank_r1"):
        pts = [(e["total_step"], e[key]) for e in vals if key in e]
        if pts:
            axes[1].plot(*zip(*pts, strict=True), marker="o", label=key)
    axes[1].set_xlabel("step")
    axes[1].set_ylim(0, 1)
    axes[1].set_title("validation Recall@1 (strict GT)")
    if vals:
        axes[1].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return out
