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


def plot_validation_curve(log: RunLog, out: Path) -> Path | None:
    """Dense validation Recall@1 against training time (hours of the run's elapsed_s, summed over its
    invocations), global and reranked, one line per overlap threshold; one panel per validation scene,
    the selection scene first -> out (PNG). None when the log holds no dense validation."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    vals = [e for e in log.read() if e["event"] == "val" and "scenes" in e]
    if not vals:
        return None
    select = vals[-1]["select"]
    names = [select, *sorted({n for e in vals for n in e["scenes"]} - {select})]
    fig, axes = plt.subplots(1, len(names), figsize=(5.5 * len(names), 4), squeeze=False)
    colours = {"20": "tab:blue", "40": "tab:orange", "60": "tab:green"}
    for ax, name in zip(axes[0], names, strict=True):
        for order, style in (("global", "-"), ("rerank", "--")):
            for t, colour in colours.items():
                pts = [
                    (e["elapsed_s"] / 3600.0, e["scenes"][name][t][order]["r1"])
                    for e in vals
                    if name in e["scenes"]
                    and order in e["scenes"][name][t]
                    and e["scenes"][name][t][order]["r1"] is not None
                ]
                if pts:
                    ax.plot(
                        *zip(*pts, strict=True),
                        style,
                        color=colour,
                        marker="o",
                        ms=3,
                        label=f"{order}, overlap > {t} %",
                    )
        role = "selection (early stopping)" if name == select else "reported beside"
        ax.set_title(f"{name}: dense-map validation R@1 ({role})", fontsize=9)
        ax.set_xlabel("training time, hours (all segments)")
        ax.set_ylabel("Recall@1")
        ax.set_ylim(0, 1.02)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return out
