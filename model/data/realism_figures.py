"""Comparison PNGs and the run behind ``placerec dataset realism`` (real vs synthetic frame statistics).

    from model.data.realism_figures import RealismRun, run_realism
    report = run_realism(RealismRun(real=(("tum", Path(".../fr1_rpy")),), synthetic_scenes=6, out=Path("out")))

Writes ``realism.json`` (per-source figures, the comparison rows of model.data.realism.compare, and
the 'before' synthetic figures when a previous report is given) and four PNGs: noise vs range,
missing depth by cause, colour and geometry, camera. ``photoreal`` sources (rendered data in a
recording's layout, as ICL-NUIM in Redwood's) are drawn and reported but kept out of the real range.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from model.data.realism import CAUSES, RealismConfig, compare, measure_sequence, summarise

REPORT_FILE = "realism.json"


@dataclass(frozen=True)
class RealismRun:
    """real: (reader name, folder) pairs; photoreal: the same for rendered sequences (reported apart);
    synthetic_scenes / synthetic_frames: scenes of seed ``seed`` and frames measured per scene; frames:
    frames measured per real sequence; before: a previous realism.json whose synthetic figures are
    drawn as 'before'."""

    real: tuple[tuple[str, Path], ...]
    out: Path
    photoreal: tuple[tuple[str, Path], ...] = ()
    synthetic_scenes: int = 6
    synthetic_frames: int = 15
    frames: int = 30
    seed: int = 0
    before: Path | None = None
    cfg: RealismConfig = field(default_factory=RealismConfig)


def _label(kind: str, path: Path) -> str:
    return f"{kind}:{path.name}"


def run_realism(run: RealismRun) -> dict[str, object]:
    """Measure every source, compare, write the JSON and the PNGs under run.out; returns the report."""
    from model.data.sources import open_source
    from model.data.synthetic import SyntheticConfig, synthetic_scenes

    started = time.perf_counter()
    real: dict[str, dict] = {}
    photoreal: dict[str, dict] = {}
    for group, pairs in ((real, run.real), (photoreal, run.photoreal)):
        for kind, path in pairs:
            source = open_source(kind, path)
            group[_label(kind, path)] = summarise([measure_sequence(source, run.frames, run.cfg)], run.cfg)
    samples = []
    for source in synthetic_scenes(run.synthetic_scenes, run.seed, SyntheticConfig()):
        # Motion in walk time (the trajectory's clock): the frames' timestamps i / fps are a playback
        # rate that squeezes the whole tour into frames / fps seconds.
        times = source.trajectory.times
        samples.append(measure_sequence(source, run.synthetic_frames, run.cfg, source.poses, times))
    synthetic = {"synthetic": summarise(samples, run.cfg)} if samples else {}
    compared = dict(synthetic)
    before = None
    if run.before is not None:
        before = json.loads(Path(run.before).read_text())["synthetic"]
        if before is not None:
            compared["synthetic_before"] = before
    report = {
        "real": real,
        "photoreal": photoreal,
        "synthetic": synthetic.get("synthetic"),
        "synthetic_before": before,
        "comparison": compare(real, compared | photoreal) if real else [],
        "seed": run.seed,
        "synthetic_scenes": run.synthetic_scenes,
        "seconds": round(time.perf_counter() - started, 1),
    }
    out = Path(run.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / REPORT_FILE).write_text(json.dumps(report, indent=1, default=_json_default))
    report["figures"] = [str(p) for p in write_figures(report, out)]
    return report


def _json_default(value: object) -> object:
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    raise TypeError(f"not JSON serialisable: {type(value)}")


def _series(report: dict[str, object]) -> list[tuple[str, dict, dict[str, object]]]:
    """(label, figures, line style) of every source to draw: real solid, photoreal dotted, synthetic thick."""
    out = [(name, f, {"ls": "-", "lw": 1.2}) for name, f in report["real"].items()]
    out += [(name, f, {"ls": ":", "lw": 1.2}) for name, f in report["photoreal"].items()]
    if report.get("synthetic_before"):
        out.append(
            ("synthetic (before)", report["synthetic_before"], {"ls": "--", "lw": 2.2, "color": "0.5"})
        )
    if report.get("synthetic"):
        out.append(("synthetic", report["synthetic"], {"ls": "-", "lw": 2.6, "color": "k"}))
    return out


def write_figures(report: dict[str, object], out: Path) -> list[Path]:
    """The four comparison PNGs (small: 100 dpi)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    series = _series(report)
    names = [s[0] for s in series]
    paths = []

    # 1. Noise vs range.
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    for name, f, style in series:
        noise = f["depth"]["noise_mm_by_range"]
        bins = np.asarray(noise["bins_m"])
        mid = 0.5 * (bins[:-1] + bins[1:])
        y = np.array([np.nan if v is None else v for v in noise["median"]])
        ax.plot(mid, y, marker="o", ms=3, label=name, **style)
    ax.set_ylabel("axial noise, median (mm)")
    ax.set_xlabel("depth (m); noise = plane-fit residual / cos(incidence)")
    ax.set_yscale("log")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    ax.set_title("depth noise vs range")
    paths.append(_save(fig, out / "noise_vs_range.png", plt))

    # 2. Missing depth: share by cause (stacked) and missing rate on each kind of pixel.
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 4.2))
    x = np.arange(len(series))
    bottom = np.zeros(len(series))
    for cause in CAUSES:
        share = np.array(
            [f["depth"]["missing_fraction"] * f["depth"]["missing_by_cause"][cause] for _, f, _ in series]
        )
        a1.bar(x, share, bottom=bottom, label=cause)
        bottom += share
    a1.set_xticks(x, names, rotation=30, ha="right", fontsize=7)
    a1.set_ylabel("share of pixels without depth")
    a1.set_title("missing depth, by cause")
    a1.legend(fontsize=7)
    width = 0.8 / len(series)
    for k, (name, f, _) in enumerate(series):
        rates = [f["depth"]["missing_rate_on"][c] for c in CAUSES]
        a2.bar(np.arange(len(CAUSES)) + k * width, rates, width, label=name)
    a2.set_xticks(np.arange(len(CAUSES)) + 0.4 - width / 2, CAUSES, fontsize=8)
    a2.set_ylabel("missing rate on such pixels")
    a2.set_title("where depth is missing")
    a2.legend(fontsize=6)
    paths.append(_save(fig, out / "missing_depth.png", plt))

    # 3. Colour and geometry scalars, one panel each.
    panels = (
        ("luminance mean", ("colour", "luminance_mean")),
        ("luminance std", ("colour", "luminance_std")),
        ("saturation", ("colour", "saturation_mean")),
        ("gradient energy", ("colour", "gradient_energy")),
        ("dark share", ("colour", "dark_share")),
        ("saturated share", ("colour", "saturated_share")),
        ("depth-edge density", ("clutter", "depth_edge_density")),
        ("planar share", ("clutter", "planar_share")),
        ("horizontal normals", ("normals", "horizontal_share")),
        ("vertical normals", ("normals", "vertical_share")),
        ("median range (m)", ("depth", "range_m", "p50")),
        ("room extent, major (m)", ("room", "extent_m", "major")),
    )
    paths.append(_bar_panels(series, panels, out / "colour_geometry.png", plt, tuple(report["photoreal"])))

    # 4. Camera.
    panels = (
        ("camera height (m)", ("camera", "height_m")),
        ("pitch (deg)", ("camera", "pitch_deg")),
        ("speed (m/s)", ("camera", "speed_m_s")),
        ("turn rate (deg/s)", ("camera", "turn_deg_s")),
    )
    fig, axes = plt.subplots(1, 4, figsize=(13, 3.6))
    for ax, (title, path) in zip(axes, panels, strict=True):
        for k, (_, f, _) in enumerate(series):
            q = f
            for key in path:
                q = q.get(key) if isinstance(q, dict) else None
            if not q:
                continue
            ax.errorbar(
                [k], [q["p50"]], yerr=[[q["p50"] - q["p10"]], [q["p90"] - q["p50"]]], fmt="o", capsize=3
            )
        ax.set_xticks(range(len(series)), names, rotation=35, ha="right", fontsize=6)
        ax.set_title(f"{title}: p10-p50-p90", fontsize=9)
        ax.grid(alpha=0.3)
    paths.append(_save(fig, out / "camera.png", plt))
    return paths


def _bar_panels(series, panels, path: Path, plt, report_photoreal=()) -> Path:  # noqa: ANN001 - matplotlib
    cols = 4
    rows = (len(panels) + cols - 1) // cols
    fig, axes = plt.subplots(rows, cols, figsize=(13, 2.9 * rows))
    names = [s[0] for s in series]
    for ax, (title, keys) in zip(axes.reshape(-1), panels, strict=False):
        values = []
        for _, f, _ in series:
            q = f
            for key in keys:
                q = q.get(key) if isinstance(q, dict) else None
            values.append(np.nan if q is None else q)
        photoreal = set(report_photoreal)
        colours = [
            "k"
            if n == "synthetic"
            else "0.6"
            if n.startswith("synthetic")
            else "C2"
            if n in photoreal
            else "C0"
            for n in names
        ]
        ax.bar(range(len(series)), values, color=colours)
        ax.set_xticks(range(len(series)), names, rotation=35, ha="right", fontsize=6)
        ax.set_title(title, fontsize=9)
    for ax in axes.reshape(-1)[len(panels) :]:
        ax.axis("off")
    return _save(fig, path, plt)


def _save(fig, path: Path, plt) -> Path:  # noqa: ANN001 - matplotlib objects
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path
