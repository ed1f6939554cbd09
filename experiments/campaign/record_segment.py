"""Append a finished segment of the campaign run to manifest.json, from the run's log.jsonl.

    python experiments/campaign/record_segment.py RUN_DIR --start ISO --stop ISO --code COMMIT [--note TEXT]
        [--suffix _run2]

A segment is the log between its `start`/`resume` event and the end (or the last event, for a killed one).
Recorded: start / stop (UTC, as given), the code commit it ran, steps before and after, the training time
(the run's elapsed_s) at both ends, its validations (the selection scene's R@1 per threshold and order),
the best selection metric so far and how it ended (budget, early stop, finished, killed). The log and the
curve are copied beside the manifest (log.jsonl, val_curve.png; log_run2.jsonl, val_curve_run2.png with
--suffix _run2, for a segment of another run folder), so `placerec train-curve` can redraw it.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parents[1]))

from model.training.run_log import RunLog, plot_validation_curve  # noqa: E402


def _figures(val: dict, scene: str) -> dict:
    block = val["scenes"][scene]
    return {
        t: {order: block[t][order]["r1"] for order in ("global", "rerank") if order in block[t]}
        for t in ("20", "40", "60")
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run", type=Path)
    parser.add_argument("--start", required=True)
    parser.add_argument("--stop", required=True)
    parser.add_argument("--code", required=True)
    parser.add_argument("--note", default="")
    parser.add_argument(
        "--suffix", default="", help="Copy the log / curve as log{SUFFIX}.jsonl (another run)."
    )
    args = parser.parse_args()
    events = RunLog(args.run / "log.jsonl").read()
    begins = [i for i, e in enumerate(events) if e["event"] in ("start", "resume")]
    seg = events[begins[-1] :]
    steps = [e for e in seg if "total_step" in e]
    vals = [e for e in seg if e["event"] == "val" and "scenes" in e]
    end = next((e for e in reversed(seg) if e["event"] == "end"), None)
    ended = "killed (no end event)" if end is None else "budget" if end["stopped_by_budget"] else "finished"
    if any(e["event"] == "early_stop" for e in seg):
        ended += ", early stop"
    first = seg[0]
    entry = {
        "segment": None,
        "run": str(args.run),
        "start_utc": args.start,
        "stop_utc": args.stop,
        "code_commit": args.code,
        "began_with": first["event"],
        "steps": [
            first.get("total_step", 0),
            steps[-1]["total_step"] if steps else first.get("total_step", 0),
        ],
        "training_time_s": [
            vals[0]["elapsed_s"] if vals and first["event"] == "start" else None,
            end["elapsed_s"] if end else (steps[-1].get("elapsed_s") if steps else None),
        ],
        "validations": [
            {
                "total_step": v["total_step"],
                "elapsed_s": v["elapsed_s"],
                "stage": v["stage"],
                "metric": v["metric"],
                "seconds": v["seconds"],
                **{name: _figures(v, name) for name in v["scenes"]},
            }
            for v in vals
        ],
        "best_metric": max((v["best"] for v in vals), default=None),
        "ended": ended,
        "note": args.note,
    }
    manifest_path = HERE / "manifest.json"
    manifest = json.loads(manifest_path.read_text())
    entry["segment"] = len(manifest["segments"]) + 1
    manifest["segments"].append(entry)
    manifest_path.write_text(json.dumps(manifest, indent=1) + "\n")
    log_copy = HERE / f"log{args.suffix}.jsonl"
    shutil.copyfile(args.run / "log.jsonl", log_copy)
    plot_validation_curve(RunLog(log_copy), HERE / f"val_curve{args.suffix}.png")
    print(json.dumps(entry, indent=1))


if __name__ == "__main__":
    main()
