"""The `--ranking` / `--global-weight` options that `placerec export` and `placerec eval` share (and
export's `--verified-first` and `--pose-order`)."""

from __future__ import annotations

from typing import Annotated

import typer

from model.ranking import RankingConfig

GlobalWeight = Annotated[
    float, typer.Option(help="Weight of the global cosine in the fused score, in [0.1, 0.9].")
]


VerifiedFirst = Annotated[
    str,
    typer.Option(
        help="After the pose stage, list first the frame whose keypoints gave the pose: 'never', 'pose' "
        "(whenever there is a keypoint pose) or 'localized' (only for LOCALIZED answers)."
    ),
]


PoseOrder = Annotated[
    str,
    typer.Option(
        help="How that reorder goes: 'verified' (the verifying frame first) or 'overlap' (every retrieved "
        "frame by its estimated overlap with the query under the pose; needs --verified-first)."
    ),
]


def ranking_config(
    mode: str, global_weight: float, verified_first: str = "never", pose_order: str = "verified"
) -> RankingConfig:
    """The RankingConfig the options name; typer.BadParameter (exit 2) for values it refuses."""
    try:
        return RankingConfig(
            mode=mode,  # type: ignore[arg-type]
            global_weight=global_weight,
            verified_first=verified_first,  # type: ignore[arg-type]
            pose_order=pose_order,  # type: ignore[arg-type]
        )
    except ValueError as err:
        raise typer.BadParameter(str(err)) from err
