"""CSCPRModel: the whole CSCPR model of one ModelConfig, the PoCo encoder plus the reranker.

    model = CSCPRModel(get_variant("cpu")).eval()
    emb = model.embed(collate(frames))                  # once per frame (ingestion or query)
    scores = model.rerank(emb.centres[0], emb.centres[1:])   # one query against N candidates

``embed`` is what the encoder ONNX graph computes (encoder + the reranker's per-frame part, SCC), and
``rerank`` what the reranker graph computes (the per-pair part, CSCC); see model.export.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import NamedTuple

from torch import Tensor, nn

from model.encoders.poco import PoCoEncoder
from model.networks.gather import flat_index, gather_rows
from model.rerankers import Reranker, build_reranker
from model.variants import ModelConfig

CENTRE_LEVEL = 3  # the reranker's centres are the points of pyramid level 3 (100 points)


class ModelEmbedding(NamedTuple):
    """What one frame contributes to a map (and a query to its search).

    descriptor [B x D] float32: the L2-normalised global descriptor (D = encoder.descriptor_dim, 256).
    centres [B x M x C] float32: the reranker's per-frame centre features (M = 100 level-3 centres,
        C = reranker.centre_dim: heads * head_dim).
    centre_xyz [B x M x 3] float32: camera-frame position (metres) of each centre, the level-3 points.
    """

    descriptor: Tensor
    centres: Tensor
    centre_xyz: Tensor


class CSCPRModel(nn.Module):
    """PoCo encoder + reranker (SCC/CSCC or an ablation), built from a ModelConfig."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        self.cfg = cfg
        self.encoder = PoCoEncoder(cfg.encoder)
        self.reranker: Reranker = build_reranker(cfg.reranker)

    @property
    def input_names(self) -> tuple[str, ...]:
        """The batch keys embed() reads (model.batch.BATCH_KEYS minus the unused ones), in forward order."""
        return tuple(self.encoder.input_names)

    def embed(self, batch: Mapping[str, Tensor]) -> ModelEmbedding:
        """Embed a collated batch of frames (model.batch.collate; keys beyond input_names are ignored).

        batch: points [B x 3000 x 9] float32, idx_s [B x n_s] int64, edges_s / self_edges_s int64
            (shapes in PoCoEncoder.forward).
        Returns ModelEmbedding(descriptor [B x 256], centres [B x 100 x C], centre_xyz [B x 100 x 3]).
        """
        out = self.encoder.forward_batch(batch)
        centres = self.reranker.frame_features(out.features, out.centre_neighbours)
        points = batch["points"]
        idx = flat_index(batch[f"idx_{CENTRE_LEVEL}"], int(points.shape[1]))
        centre_xyz = gather_rows(points[..., 0:3], idx)
        return ModelEmbedding(out.descriptor, centres, centre_xyz)

    def forward(self, batch: Mapping[str, Tensor]) -> ModelEmbedding:
        """= embed(batch)."""
        return self.embed(batch)

    def rerank(self, query_centres: Tensor, candidate_centres: Tensor) -> Tensor:
        """Local scores (higher = more likely the same place) of candidates for a query.

        query_centres [M x C] with candidate_centres [N x M x C] -> scores [N], or batched:
        query_centres [B x M x C] with candidate_centres [B x N x M x C] -> scores [B x N]; in (0, 1).
        """
        if query_centres.dim() == 2:
            return self.reranker.score(query_centres.unsqueeze(0), candidate_centres.unsqueeze(0)).squeeze(0)
        return self.reranker.score(query_centres, candidate_centres)
