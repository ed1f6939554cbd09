"""TrainConfig: everything a training run depends on besides its data (stored in every checkpoint)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from model.training.augment import AugmentConfig
from model.training.losses import GlobalLossConfig, RerankLossKind
from model.training.mining import MiningConfig
from model.training.sampling import SamplingConfig

Recipe = Literal["joint", "two_stage", "reranker"]
RECIPES: tuple[str, ...] = ("joint", "two_stage", "reranker")


@dataclass(frozen=True)
class RerankStageConfig:
    """Stage 2 of two_stage (and the "reranker" recipe): the reranker alone on a frozen encoder.

    epochs: passes over the queries. batch_size: queries per step. positives / negatives: candidates per
    query, drawn from its global top `retrieval_top` among the training frames (spec 5.2: the stage-1
    retrieval decides the candidates; GT positives of the query, and admissible negatives; a query whose
    top holds too few of either falls back to random GT positives / admissible negatives).
    share: the part of --max-minutes given to stage 2 in two_stage.
    max_frames: run stage 2 on a seeded random subset of this many training frames (queries, their
    retrieval and candidates all within it; None = all): the encoder pass that caches their taps is
    the stage's main cost on a CPU.
    balance_datasets: draw each epoch's queries (with replacement, as many as there are) so that each
    dataset's share is proportional to the square root of its query count rather than to the count.
    A few real scenes beside many synthetic ones otherwise give the reranker ~6 % real queries (~22 %
    this way), and it learns to prefer synthetic-looking candidates; equal shares would instead give a
    3-frame dataset a third of all queries.
    """

    epochs: int = 4
    batch_size: int = 4
    positives: int = 3
    negatives: int = 5
    retrieval_top: int = 20
    share: float = 0.2
    max_frames: int | None = None
    balance_datasets: bool = False


@dataclass(frozen=True)
class TrainConfig:
    """recipe: "joint" (paper: L_g + rerank_weight * L_r end to end), "two_stage" (authors' README:
    global loss first, then the reranker alone on the frozen encoder), "reranker" (stage 2 only, on the
    encoder of an --init checkpoint; how the attention ablation is trained).
    epochs: global / joint epochs (one epoch = every query once). batch_size: samples per step (each 1 + 2P
    frames). lr -> lr_min: cosine per step. max_minutes: wall-clock budget of this invocation (None: none).
    max_steps: stop (as the budget does, with a checkpoint) once the run has made this many steps in all.
    val_every: epochs between validation recalls (0: only at the end of a stage).
    bn_batches: training-like batches whose BatchNorm statistics are averaged before validation, mining
    and the checkpoints meant for use (model.training.batch_norm).
    patience: early stopping: a stage ends once this many validations in a row have not lifted its
        validation metric by more than min_delta (0: never); the next stage then starts from the stage's
        best checkpoint, and after the last stage the run is finished with best.pt kept beside last.pt.
    freeze_batchnorm: keep every BatchNorm layer in eval mode while training, so it is a fixed affine map
    (running statistics never updated; its scale and shift still learn). For short runs with small
    batches: batch statistics over 2 samples couple the frames of a batch, and an untrained encoder's
    eval-mode descriptors retrieve better than its train-mode ones (see docs/model_card.md).
    """

    recipe: Recipe = "joint"
    epochs: int = 10
    batch_size: int = 2
    lr: float = 1e-4
    lr_min: float = 1e-7
    seed: int = 0
    max_minutes: float | None = None
    max_steps: int | None = None
    rerank_weight: float = 1.0
    rerank_loss: RerankLossKind = "bce"
    val_every: int = 1
    log_every: int = 10
    checkpoint_minutes: float = 5.0
    bn_batches: int = 12
    freeze_batchnorm: bool = False
    patience: int = 0
    min_delta: float = 0.0
    sampling: SamplingConfig = field(default_factory=SamplingConfig)
    mining: MiningConfig = field(default_factory=MiningConfig)
    loss: GlobalLossConfig = field(default_factory=GlobalLossConfig)
    augment: AugmentConfig = field(default_factory=AugmentConfig)
    stage2: RerankStageConfig = field(default_factory=RerankStageConfig)

    def __post_init__(self) -> None:
        if self.recipe not in RECIPES:
            raise ValueError(f"recipe must be one of {RECIPES}, got {self.recipe!r}")
        if self.epochs < 0 or self.batch_size < 1:
            raise ValueError("epochs must be >= 0 and batch_size >= 1")
        if self.patience < 0 or self.min_delta < 0:
            raise ValueError("patience and min_delta must be >= 0")
        if self.max_minutes is not None and self.max_minutes <= 0:
            raise ValueError("max_minutes must be positive")
