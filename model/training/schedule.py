"""Learning rate: cosine annealing from lr to lr_min over a stage's planned steps, stepped every step.

lr(t) = lr_min + (lr - lr_min) (1 + cos(pi t / T)) / 2, t = 0..T (T = epochs x steps per epoch).
Per step rather than per epoch (the authors' warm-restart schedule per epoch, spec 5.1/9.9) because a
CPU run has few epochs; it reaches lr_min exactly at the planned end, as the paper states (1e-4 -> 1e-7).
"""

from __future__ import annotations

import math


def cosine_lr(step: int, total_steps: int, lr: float, lr_min: float) -> float:
    """The learning rate at `step` of `total_steps` (clamped to the end)."""
    if total_steps <= 0:
        return lr
    t = min(max(step, 0), total_steps) / total_steps
    return lr_min + (lr - lr_min) * 0.5 * (1.0 + math.cos(math.pi * t))
