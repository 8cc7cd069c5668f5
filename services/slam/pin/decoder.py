"""The SDF decoder: one small MLP shared by every neural point.

Input per (query, neighbour) pair: the neighbour's latent feature and the query's offset from
the neighbour, expressed in the neighbour's own frame (its orientation quaternion) and divided
by the voxel size; output: that neighbour's SDF prediction in voxels. The backend multiplies by
the voxel size and blends the ``k`` predictions with inverse-distance weights. Because the
offset is taken in the point's frame, moving and rotating a point with its anchor keyframe
(loop closure) moves its piece of the SDF rigidly. Dimensionless in and out, so the same
architecture and initialisation work at 4 mm and at 4 cm voxels.
"""

from __future__ import annotations

import torch
from torch import nn


class SdfDecoder(nn.Module):
    """MLP ``[feature (F), offset (3)] -> hidden (64, SiLU) -> SDF / voxel`` (PIN-SLAM: one
    hidden layer of 64). SiLU keeps the SDF smooth, so its analytic gradient is continuous
    (registration converges better than on ReLU's kinks), at ReLU-like cost (softplus is ~4x slower on CPU)."""

    def __init__(self, feature_dim: int = 8, hidden_dim: int = 64) -> None:
        super().__init__()
        self.hidden = nn.Linear(feature_dim + 3, hidden_dim)
        self.out = nn.Linear(hidden_dim, 1)
        self.act = nn.SiLU()

    def forward(self, features: torch.Tensor, offsets: torch.Tensor) -> torch.Tensor:
        """``features (..., F)``, ``offsets (..., 3)`` (voxel units) -> SDF in voxels ``(...)``."""
        return self.out(self.act(self.hidden(torch.cat([features, offsets], dim=-1)))).squeeze(-1)

    def frozen(self) -> bool:
        return not any(p.requires_grad for p in self.parameters())

    def freeze(self) -> None:
        for p in self.parameters():
            p.requires_grad_(False)
