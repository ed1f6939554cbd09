"""The authors' Mlp (Linear, GELU, Linear; dropout 0) and their Linear initialisation."""

from __future__ import annotations

from torch import Tensor, nn


def init_linear(linear: nn.Linear) -> None:
    """trunc-normal(std 0.02) weights and zero bias: what the authors apply to every nn.Linear."""
    nn.init.trunc_normal_(linear.weight, std=0.02)
    if linear.bias is not None:
        nn.init.zeros_(linear.bias)


class Mlp(nn.Module):
    """x [... x Cin] -> Linear(Cin, hidden) -> GELU -> Linear(hidden, Cout) -> [... x Cout]."""

    def __init__(self, in_channels: int, hidden: int, out_channels: int | None = None) -> None:
        super().__init__()
        self.fc1 = nn.Linear(in_channels, hidden)
        self.act = nn.GELU()
        self.fc2 = nn.Linear(hidden, in_channels if out_channels is None else out_channels)
        init_linear(self.fc1)
        init_linear(self.fc2)

    def forward(self, x: Tensor) -> Tensor:  # noqa: D102
        return self.fc2(self.act(self.fc1(x)))
