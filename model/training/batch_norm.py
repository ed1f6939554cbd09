"""Precise batch-norm statistics: recompute the running mean and variance of every BatchNorm layer.

Training normalises with batch statistics; evaluation with running averages (momentum 0.1). While the
weights move quickly the averages lag several steps behind, and on this encoder (BatchNorm after every
point-wise Linear) the lag is enough to collapse the eval-mode descriptors: a model with zero triplet
loss in train mode had triplet 0.2 (= the margin) in eval mode until its statistics were recomputed.
So validation, mining and every checkpoint meant for use run on a copy whose statistics are the plain
average over a few training-like batches (as "precise BN" does), while the training model keeps its
own (so a resumed run is exactly the uninterrupted one).
"""

from __future__ import annotations

import copy
from collections.abc import Callable, Mapping

import torch
from torch import Tensor, nn

from model.cscpr import CSCPRModel


def batch_norms(model: nn.Module) -> list[nn.modules.batchnorm._BatchNorm]:
    """The BatchNorm layers of model."""
    return [m for m in model.modules() if isinstance(m, nn.modules.batchnorm._BatchNorm)]


@torch.no_grad()
def recalibrated(
    model: CSCPRModel, batches: int, make_batch: Callable[[int], Mapping[str, Tensor]]
) -> CSCPRModel:
    """A copy of model (in eval mode) whose BatchNorm running statistics are the cumulative average over
    `batches` encoder forwards of make_batch(i) in train mode; model itself is not touched."""
    twin = copy.deepcopy(model)
    layers = batch_norms(twin)
    if layers and batches > 0:
        for layer in layers:
            layer.reset_running_stats()
            layer.momentum = None  # cumulative average
        twin.train()
        for i in range(batches):
            twin.encoder.forward_batch(make_batch(i))
        for layer, original in zip(layers, batch_norms(model), strict=True):
            layer.momentum = original.momentum
    return twin.eval()
