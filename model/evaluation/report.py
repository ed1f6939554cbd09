"""The evaluation report: JSON (results + the config that produced them) and the Recall@K plot."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

_STYLE = {"strict": "-", "loose": "--"}


def write_report(report: dict[str, Any], out_dir: Path) -> tuple[Path, Path]:
    """out_dir/report.json and out_dir/recall.png; returns both paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / "report.json"
    path.write_text(json.dumps(report, indent=1, sort_keys=True) + "\n")
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for kind, block in report["results"].items():
        for name, values in block.items():
            if not isinstance(values, list) or not values:
                continue
            ks = list(range(1, len(values) + 1))
            ax.plot(
                ks,
                values,
                _STYLE.get(kind, "-"),
                marker="." if name != "chance" else None,
                label=f"{name} ({kind} GT)",
                color=None if name != "chance" else "grey",
            )
    ax.set_xlabel("K")
    ax.set_ylabel("Recall@K")
    ax.set_ylim(0, 1.02)
    proto = report["protocol"]
    ax.set_title(f"{proto['queries']} queries, {proto['database']} database frames", fontsize=9)
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    png = out_dir / "recall.png"
    fig.savefig(png, dpi=100)
    plt.close(fig)
    return path, png
