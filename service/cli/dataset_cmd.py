"""``placerec dataset build|stats``: generate an overlap-labelled place-recognition dataset, and describe one.

Heavy imports (the builder, networkx, matplotlib) happen inside the commands, so ``placerec --help``
stays fast. Bad input (a missing or malformed folder, an unknown scene name) exits with code 2 and a
one-line message, never a traceback.
"""

from __future__ import annotations

import json
import signal
from pathlib import Path
from typing import Annotated

import typer

app = typer.Typer(
    name="dataset",
    help="Build an RGB-D place-recognition dataset (keyframes, overlap labels, splits) and show its figures.",
    no_args_is_help=True,
)

_SOURCE_HELP = "Reader of the input folders (tum, 7scenes, redwood, scannet, arkit) or 'synthetic'."


def _raise_interrupt(_signum: int, _frame: object) -> None:
    raise KeyboardInterrupt


def _fail(error: Exception) -> typer.Exit:
    typer.echo(f"error: {error}", err=True)
    return typer.Exit(code=2)


def _parse_splits(values: list[str]) -> tuple[tuple[str, str], ...]:
    pairs = []
    for value in values:
        scene, sep, split = value.partition("=")
        if not sep or not scene or not split:
            raise typer.BadParameter(f"--split takes scene=train|val|test, got {value!r}")
        pairs.append((scene.strip(), split.strip()))
    return tuple(pairs)


def _parse_heads(values: list[str]) -> tuple[tuple[str, float], ...]:
    pairs = []
    for value in values:
        scene, sep, fraction = value.partition("=")
        try:
            pairs.append((scene.strip(), float(fraction)))
        except ValueError:
            sep = ""
        if not sep or not scene:
            raise typer.BadParameter(f"--head takes scene=fraction (e.g. rpy=0.6), got {value!r}")
    return tuple(pairs)


@app.command("build")
def build(
    inputs: Annotated[
        list[Path] | None, typer.Argument(help="Input folders, one scene each (none for --source synthetic).")
    ] = None,
    source: Annotated[str, typer.Option(help=_SOURCE_HELP)] = "tum",
    out: Annotated[
        Path, typer.Option(help="Dataset folder to write (finished scenes in it are skipped).")
    ] = Path("dataset"),
    scenes: Annotated[int, typer.Option(min=0, help="Number of procedural scenes (--source synthetic).")] = 0,
    frames: Annotated[
        int | None, typer.Option(min=1, help="Frames per synthetic scene (default: the generator's).")
    ] = None,
    seed: Annotated[int, typer.Option(help="Seeds the synthetic generator and the split shuffle.")] = 0,
    similar: Annotated[
        list[str] | None,
        typer.Option(help="Comma-separated scene names recorded at the same place (repeatable)."),
    ] = None,
    split: Annotated[
        list[str] | None, typer.Option(help="Put a scene in a split: scene=train|val|test (repeatable).")
    ] = None,
    head: Annotated[
        list[str] | None,
        typer.Option(help="Build only the first part of a scene in time order: scene=fraction (repeatable)."),
    ] = None,
    variant: Annotated[
        str | None,
        typer.Option(
            help="Preprocess the frames as this model variant does (model.variants; default: 3000 points)."
        ),
    ] = None,
    keyframe_threshold: Annotated[float, typer.Option(help="T_c: keep a frame below this overlap.")] = 0.5,
    keyframe_metric: Annotated[
        str, typer.Option(help="Keyframe overlap: iou (paper) or intersection_over_max (authors' code).")
    ] = "iou",
    min_voxels: Annotated[int, typer.Option(min=1, help="Skip frames with fewer 5 cm world voxels.")] = 200,
    positive_threshold: Annotated[float, typer.Option(help="T_p: positive when coverage > T_p.")] = 0.2,
    negative_threshold: Annotated[float, typer.Option(help="T_n: negative when coverage <= T_n.")] = 0.01,
    database_graph: Annotated[
        str, typer.Option(help="Database = dominating set of the 'positive' or 'nonnegative' graph.")
    ] = "positive",
    same_side: Annotated[
        bool, typer.Option(help="Count a shared voxel only when both frames see the same side of it.")
    ] = True,
    val_fraction: Annotated[float, typer.Option(help="Share of scene groups for validation.")] = 0.15,
    test_fraction: Annotated[float, typer.Option(help="Share of scene groups for testing.")] = 0.15,
    workers: Annotated[
        int, typer.Option(min=0, help="Processes building scenes in parallel (0: one per CPU core).")
    ] = 0,
    show_progress: Annotated[
        bool | None, typer.Option("--progress/--no-progress", help="Progress bars (default: on a terminal).")
    ] = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print the summary as JSON.")] = False,
) -> None:
    """Build a dataset: Algorithm 1 keyframes, 3000-point frame records, coverage labels, database, splits."""
    from model.data.build.config import BuildConfig, KeyframeConfig, LabelConfig, OverlapConfig, SplitConfig
    from model.data.build.errors import BuildError
    from model.data.build.pipeline import run
    from model.data.errors import DatasetFormatError, UnknownSourceError
    from model.geometry.errors import GeometryError
    from model.variants import get_variant

    groups = tuple(
        tuple(name.strip() for name in value.split(",") if name.strip()) for value in (similar or [])
    )
    try:
        cfg = BuildConfig(
            out=out,
            source=source,
            inputs=tuple(inputs or ()),
            synthetic_scenes=scenes,
            synthetic_frames=frames,
            seed=seed,
            similar=groups,
            overlap=OverlapConfig(same_side=same_side),
            keyframes=KeyframeConfig(
                threshold=keyframe_threshold, metric=keyframe_metric, min_voxels=min_voxels
            ),
            labels=LabelConfig(
                positive=positive_threshold, negative=negative_threshold, database_graph=database_graph
            ),
            splits=SplitConfig(
                seed=seed,
                val_fraction=val_fraction,
                test_fraction=test_fraction,
                assign=_parse_splits(split or []),
            ),
            workers=workers,
            progress=show_progress,
            head=_parse_heads(head or []),
            **({} if variant is None else {"preprocess": get_variant(variant).preprocess}),
        )
        # SIGTERM (a job scheduler, `kill`) unwinds like Ctrl-C, so temporary scene folders are removed
        # and worker processes stopped; finished scenes stay and a re-run continues from them.
        previous = signal.signal(signal.SIGTERM, _raise_interrupt)
        try:
            report = run(cfg)
        finally:
            signal.signal(signal.SIGTERM, previous)
    except (DatasetFormatError, BuildError, GeometryError, UnknownSourceError, KeyError) as error:
        raise _fail(error) from None
    except KeyboardInterrupt:
        typer.echo("interrupted; finished scenes are kept, re-run the command to continue", err=True)
        raise typer.Exit(code=130) from None
    _print_report(report, as_json)


def _print_report(report, as_json: bool) -> None:  # noqa: ANN001 - BuildReport, imported lazily
    from dataclasses import asdict

    splits = report.splits
    summary = {
        "out": str(report.out),
        "scenes": [asdict(r) for r in report.scenes],
        "step_seconds": {k: round(v, 2) for k, v in report.step_seconds.items()},
        "stage_seconds": {k: round(v, 2) for k, v in report.stage_seconds().items()},
        "splits": {name: list(getattr(splits, name)) for name in ("train", "val", "test")} if splits else {},
        "excluded": dict(splits.excluded) if splits else {},
    }
    if as_json:
        typer.echo(json.dumps(summary, indent=1))
        return
    for r in report.scenes:
        skipped = ", ".join(f"{k} {v}" for k, v in r.skipped_frames.items())
        typer.echo(
            f"{r.name}: {r.status}; {r.frames_in_source} frames -> {r.keyframes} keyframes, "
            f"{r.database} in database, {r.positives} positive pairs, {r.without_positive} without positive "
            f"(skipped: {skipped})"
        )
    total_frames = sum(r.frames_in_source for r in report.scenes)
    total_keyframes = sum(r.keyframes for r in report.scenes)
    typer.echo(f"total: {len(report.scenes)} scenes, {total_frames} frames -> {total_keyframes} keyframes")
    typer.echo("steps (s): " + ", ".join(f"{k} {v:.1f}" for k, v in report.step_seconds.items()))
    typer.echo("scene stages (s): " + ", ".join(f"{k} {v:.1f}" for k, v in report.stage_seconds().items()))
    if splits:
        typer.echo(
            "splits: "
            + "; ".join(f"{name} {list(getattr(splits, name))}" for name in ("train", "val", "test"))
        )
        if splits.excluded:
            typer.echo(f"excluded: {dict(splits.excluded)}")
    typer.echo(f"wrote {report.out}")


@app.command("stats")
def stats(
    root: Annotated[Path, typer.Argument(help="A dataset folder written by `placerec dataset build`.")],
    png: Annotated[
        Path | None, typer.Option(help="Histogram PNG to write (default: DIR/coverage_hist.png).")
    ] = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print the figures as JSON.")] = False,
) -> None:
    """Print a dataset's counts and write a histogram of its coverage values."""
    from model.data.build.errors import BuildError
    from model.data.build.stats import coverage_histogram, dataset_stats

    try:
        figures = dataset_stats(root)
        path = coverage_histogram(root, png)
    except BuildError as error:
        raise _fail(error) from None
    if as_json:
        typer.echo(json.dumps({**figures.to_json(), "histogram": str(path)}, indent=1))
        return
    typer.echo(f"scenes: {figures.scenes}")
    typer.echo(f"frames in sources: {figures.frames_in_sources}")
    typer.echo(f"frames (keyframes): {figures.frames}")
    typer.echo(f"database frames: {figures.database}")
    typer.echo(f"mean positives per frame: {figures.mean_positives:.2f}")
    typer.echo(f"mean negatives per frame: {figures.mean_negatives:.2f}")
    typer.echo(f"frames with no positive: {figures.no_positive_share:.1%}")
    typer.echo(
        f"coverage pairs: {figures.coverage_pairs} ({figures.coverage_zero_share:.1%} zero, "
        f"{figures.coverage_positive_share:.1%} > T_p, {figures.coverage_negative_share:.1%} <= T_n)"
    )
    for name, entry in figures.splits.items():
        typer.echo(
            f"split {name}: {entry['scenes']} scenes, {entry['frames']} frames, {entry['database']} database"
        )
    typer.echo(f"histogram: {path}")


def _parse_real(values: list[str]) -> tuple[tuple[str, Path], ...]:
    pairs = []
    for value in values:
        kind, sep, path = value.partition(":")
        if not sep or not kind or not path:
            raise typer.BadParameter(
                f"--real / --photoreal take SOURCE:PATH (e.g. tum:/data/fr1_rpy), got {value!r}"
            )
        pairs.append((kind.strip(), Path(path)))
    return tuple(pairs)


@app.command("realism")
def realism(
    real: Annotated[
        list[str] | None,
        typer.Option(help="A real sequence as SOURCE:PATH (tum, 7scenes, redwood, ...); repeatable."),
    ] = None,
    photoreal: Annotated[
        list[str] | None,
        typer.Option(help="A rendered sequence (e.g. ICL-NUIM) as SOURCE:PATH, reported apart; repeatable."),
    ] = None,
    synthetic_scenes: Annotated[int, typer.Option(min=0, help="Procedural scenes to measure.")] = 6,
    synthetic_frames: Annotated[int, typer.Option(min=1, help="Frames measured per synthetic scene.")] = 15,
    frames: Annotated[int, typer.Option(min=1, help="Frames measured per real sequence.")] = 30,
    seed: Annotated[int, typer.Option(help="Seed of the synthetic scenes.")] = 0,
    before: Annotated[
        Path | None,
        typer.Option(help="A previous realism.json: its synthetic figures are drawn as 'before'."),
    ] = None,
    out: Annotated[Path, typer.Option(help="Folder for realism.json and the PNGs.")] = Path("realism"),
    as_json: Annotated[bool, typer.Option("--json", help="Print the comparison rows as JSON.")] = False,
) -> None:
    """Measure real vs synthetic frame statistics (depth noise vs range, where depth is missing, normals,
    colour, clutter, room size, camera height and motion) and write realism.json and comparison PNGs."""
    from model.data.errors import DatasetFormatError, UnknownSourceError
    from model.data.realism_figures import RealismRun, run_realism

    try:
        report = run_realism(
            RealismRun(
                real=_parse_real(real or []),
                photoreal=_parse_real(photoreal or []),
                out=out,
                synthetic_scenes=synthetic_scenes,
                synthetic_frames=synthetic_frames,
                frames=frames,
                seed=seed,
                before=before,
            )
        )
    except (DatasetFormatError, UnknownSourceError, ValueError, OSError, KeyError) as error:
        raise _fail(error) from None
    rows = report["comparison"]
    if as_json:
        typer.echo(json.dumps(rows, indent=1))
        return
    for row in rows:
        lo_hi = row.get("real_range")
        real_txt = f"real {lo_hi[0]:.3g}..{lo_hi[1]:.3g}" if lo_hi else "real -"
        synth = row.get("synthetic")
        synth_txt = "-" if synth is None else f"{synth:.3g}"
        gap = row.get("gap_synthetic")
        gap_txt = "" if gap is None else f"  gap {gap:.2f}"
        typer.echo(f"{row['figure']:<36} {real_txt:<22} synthetic {synth_txt}{gap_txt}")
    typer.echo(f"wrote {out / 'realism.json'} and {len(report['figures'])} PNGs in {report['seconds']} s")
