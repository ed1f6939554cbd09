"""``placerec export``: write a model folder (encoder.onnx, reranker.onnx, JSON sidecars) for serving.

    placerec export --checkpoint runs/cpu/best.pt --out models/cpu [--ranking fused]
    placerec export --variant test --random-init --seed 0 --out models/test    # untrained: tests, benches
    placerec export --checkpoint model/weights/cpu/checkpoint.pt --variant cpu_fast --out models/cpu_fast
        # a checkpoint's weights on another variant's input (the networks must be the same)

torch and onnx are imported inside the command only, so the serving CLI never loads them.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer

from service.cli.ranking_options import GlobalWeight, PoseOrder, VerifiedFirst, ranking_config


def export(
    out: Annotated[Path, typer.Option("--out", help="Model folder to write (created).")],
    checkpoint: Annotated[
        Path | None, typer.Option("--checkpoint", help="A placerec checkpoint (copied to OUT/checkpoint.pt).")
    ] = None,
    variant: Annotated[
        str | None,
        typer.Option(
            "--variant",
            help="A registered model variant: with --random-init untrained; with --checkpoint that "
            "checkpoint's weights on this variant's input (its networks must match).",
        ),
    ] = None,
    random_init: Annotated[
        bool,
        typer.Option("--random-init", help="Export an untrained VARIANT (sidecars say trained: false)."),
    ] = False,
    seed: Annotated[int, typer.Option(help="Seed of the random initialisation.")] = 0,
    force: Annotated[bool, typer.Option("--force", help="Re-export graphs that are already there.")] = False,
    verify: Annotated[
        bool, typer.Option(help="Compare ONNX Runtime with torch on synthetic frames while exporting.")
    ] = True,
    ranking: Annotated[
        str,
        typer.Option(
            help="How the service orders reranked candidates: 'local' (the reranker score, spec 11.6), "
            "'fused' (GLOBAL_WEIGHT * cosine + (1 - GLOBAL_WEIGHT) * reranker score, the authors' formula) "
            "or 'global' (retrieval order; the reranker is skipped)."
        ),
    ] = "local",
    global_weight: GlobalWeight = 0.5,
    verified_first: VerifiedFirst = "never",
    pose_order: PoseOrder = "verified",
) -> None:
    """Export a trained checkpoint, or an untrained variant, to a model folder; print a JSON summary."""
    if checkpoint is None and variant is None:
        raise typer.BadParameter("give --checkpoint, --variant, or both")
    if variant is not None and checkpoint is None and not random_init:
        raise typer.BadParameter("--variant exports an untrained model: say so with --random-init")
    if checkpoint is not None and random_init:
        raise typer.BadParameter("--random-init goes with --variant, not --checkpoint")

    from model.checkpoint import CheckpointError
    from model.export import ExportConfig, main
    from model.variants import VARIANTS

    if variant is not None and variant not in VARIANTS:
        raise typer.BadParameter(f"unknown variant {variant!r}; known: {', '.join(sorted(VARIANTS))}")
    order = ranking_config(ranking, global_weight, verified_first, pose_order)
    cfg = ExportConfig(
        out_dir=out,
        checkpoint=checkpoint,
        variant=variant,
        seed=seed,
        force=force,
        verify=verify,
        ranking=order,
    )
    try:
        folder = main(cfg)
    except (FileNotFoundError, CheckpointError) as err:
        typer.echo(f"error: {err}", err=True)
        raise typer.Exit(code=2) from err
    sidecar = json.loads((folder / "encoder.onnx.json").read_text(encoding="utf-8"))
    summary = {
        "out": str(folder),
        "model_name": sidecar["model_name"],
        "fingerprint": sidecar["fingerprint"],
        "trained": sidecar["trained"],
        "ranking": json.loads((folder / "reranker.onnx.json").read_text(encoding="utf-8")).get("ranking"),
        "files": sorted(p.name for p in folder.iterdir() if not p.name.startswith(".")),
    }
    typer.echo(json.dumps(summary, indent=2))
