"""SCC (Self Context Cluster): a frame's 300 tap points -> 100 centre features that carry the whole frame.

Spec section 4 (the authors' ``cocs_cross.ClusterBlock``), per frame, one module shared by all frames:

    q = GN1(LeakyReLU_0.2(W_q f + b_q)),  v = GN1(LeakyReLU_0.2(W_v f + b_v))      [P x H*d]
    q_c[m] = mean_k q[nbr[m, k]],  v_c[m] likewise                                   [M x H*d]
    per head h (d-dim slices):  S = sigmoid(beta + alpha * cos(q_c, q))              [M x P]
        S_hat = S masked to each point's arg-max centre (every point feeds exactly one centre per head)
        c_m = (v_c[m] + sum_n S_hat[m, n] v_n) / (1 + sum_n S_hat[m, n])
    concat heads (head-major: channel h*d + e) -> MLP H*d -> int(C * mlp_ratio) -> H*d

alpha (init 1) and beta (init 0) are learned scalars shared by the heads. There is no residual and no
dispatch back to the points. The authors also build a ``norm1`` that the forward never uses (spec 9.16);
it is left out here, which is 2 * dense_dim (= 256) parameters fewer than their count.

Where the paper differs (spec 9.4): its Eq. 3 aggregates the *reference* branch's points into the
*source* branch's centres; the code, followed here, measures similarity on the q branch and aggregates
the v branch's points and centres.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from model.networks.mlp import Mlp
from model.networks.norms import CloudGroupNorm
from model.networks.unit_vectors import l2_normalize
from model.rerankers.base import gather_centres, init_linear_weights
from model.rerankers.config import RerankerConfig


class SCC(nn.Module):
    """Self Context Cluster (see the module docstring)."""

    def __init__(self, cfg: RerankerConfig) -> None:
        super().__init__()
        self.heads, self.head_dim = cfg.heads, cfg.head_dim
        width = cfg.centre_dim
        self.q = nn.Linear(cfg.dense_dim, width)
        self.v = nn.Linear(cfg.dense_dim, width)
        self.q_norm = CloudGroupNorm(width, eps=cfg.norm_eps)  # GroupNorm(1) over the frame's P x C values
        self.v_norm = CloudGroupNorm(width, eps=cfg.norm_eps)
        self.alpha = nn.Parameter(torch.ones(1))
        self.beta = nn.Parameter(torch.zeros(1))
        self.mlp = Mlp(width, cfg.mlp_hidden, width)
        init_linear_weights(self, cfg.init_std)

    def _branches(
        self, tap: torch.Tensor, centre_nbrs: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """q, v [B x H x P x d] and their centre means q_c, v_c [B x H x M x d]."""
        q = self.q_norm(F.leaky_relu(self.q(tap), 0.2))
        v = self.v_norm(F.leaky_relu(self.v(tap), 0.2))
        q_c, v_c = gather_centres(q, centre_nbrs), gather_centres(v, centre_nbrs)
        return tuple(self._split(x) for x in (q, v, q_c, v_c))  # type: ignore[return-value]

    def _split(self, x: torch.Tensor) -> torch.Tensor:
        """[B x L x H*d] -> [B x H x L x d] (head-major channels)."""
        b, n, _ = x.shape
        return x.view(b, n, self.heads, self.head_dim).transpose(1, 2)

    def assignment(self, q: torch.Tensor, q_c: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Similarity and hard assignment.

        q [B x H x P x d], q_c [B x H x M x d] -> (S [B x H x M x P] in (0, 1),
        S_hat [B x H x M x P]: S where the centre is the point's arg-max, else 0).
        The arg-max is taken on the logits alpha * cos, which order the centres as S does (beta is a
        common shift and the sigmoid is increasing): float32 sigmoid rounds logits that differ by less
        than its resolution (~6e-8, and far more once alpha grows in training) to one S, and which of
        such ties torch and ONNX Runtime pick would then depend on their last bit. Ties of the logits
        themselves (measure zero for real features) go to the lowest centre index.
        """
        logits = self.alpha * (l2_normalize(q_c) @ l2_normalize(q).transpose(-1, -2))
        sim = torch.sigmoid(self.beta + logits)
        best = logits.argmax(dim=-2, keepdim=True)  # [B x H x 1 x P]
        centres = torch.arange(sim.shape[-2], device=sim.device).view(1, 1, -1, 1)
        # A comparison with arange is a one-hot that exports to ONNX as Equal + Cast (no scatter).
        return sim, sim * (centres == best).to(sim.dtype)

    def similarity(self, tap: torch.Tensor, centre_nbrs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """tap [B x P x C], centre_nbrs [B x M x K] -> (S, S_hat), each [B x H x M x P] (see assignment)."""
        q, _, q_c, _ = self._branches(tap, centre_nbrs)
        return self.assignment(q, q_c)

    def forward(self, tap: torch.Tensor, centre_nbrs: torch.Tensor) -> torch.Tensor:
        """Centre features of each frame.

        tap [B x P x C]: encoder features of the P (300) level-2 points.
        centre_nbrs [B x M x K] int64: the K (20) nearest level-2 points of each of the M (100) level-3
            centres (the pyramid's edges[2]; a centre is not its own neighbour).
        Returns centres [B x M x H*d] (100 x 256).
        """
        q, v, q_c, v_c = self._branches(tap, centre_nbrs)
        _, s_hat = self.assignment(q, q_c)
        c = (v_c + s_hat @ v) / (1.0 + s_hat.sum(dim=-1, keepdim=True))  # [B x H x M x d]
        b, _, m, _ = c.shape
        return self.mlp(c.transpose(1, 2).reshape(b, m, self.heads * self.head_dim))
