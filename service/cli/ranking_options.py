"""The `--ranking` / `--global-weight` options that `placerec export` and `placerec eval` share."""

from __future__ import annotations

from typing import Annotated

import typer

from model.ranking import RankingConfig

GlobalWeight = Annotated[
    float, typer.Option(help="Weight of the global cosine in the fused score, in [0.1, 0.9].")
]


def ranking_config(mode: str, global_weight: float) -> RankingConfig:
    """The RankingConfig the two options name; typer.BadParameter (exit 2) for values it refuses."""
    try:
        return RankingConfig(mode=mode, global_weight=global_weight)  # type: ignore[arg-type]
    except ValueError as err:
        raise typer.BadParameter(str(err)) from err
