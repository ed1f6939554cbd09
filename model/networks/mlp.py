"""The authors' Mlp (Linear, GELU, Linear; their Dropout(0) is a no-op and left out) and their Linear
initialisation. One implementation for the encoder and the rerankers."""

from __future__ import annotations

from torch import Tensor, nn


def init_linear(linear: nn.Linear, std: float = 0.02) -> None:
    """trunc-normal(std) weights and zero bias: what the authors apply to every nn.Linear (std 0.02)."""
    nn.init.trunc_normal_(linear.weight, std=std)
    if linear.bias is not None:
        nn.init.zeros_(linear.bias)


class Mlp(nn.Module):
    """x [... x Cin] -> Linear(Cin, hidden) -> exact (erf) GELU -> Linear(hidden, Cout) -> [... x Cout].

    fc1 and fc2 are public: CSCC's fast path reads l_c's weights directly (spec 11.3).
    """

    def __init__(self, in_channels: int, hidden: int, out_channels: int | None = None) -> None:
        super().__init__()
        self.fc1 = nn.Linear(in_channels, hidden)
        self.act = nn.GELU()
        self.fc2 = nn.Linear(hidden, in_channels if out_channels is None else out_channels)
        init_linear(self.fc1)
        init_linear(self.fc2)

    def forward(self, x: Tensor) -> Tensor:  # noqa: D102
        return self.fc2(self.act(self.fc1(x)))
