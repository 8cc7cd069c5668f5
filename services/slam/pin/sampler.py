"""Training samples along depth rays: on the surface, in free space in front, behind the surface.

For a measured point at range d along the unit ray u (from the camera centre o), a sample at
range t is ``o + t u`` with the projective SDF label ``d - t`` (positive in front, negative
behind). Per ray:

- ``surface_samples`` with t uniform in ``d +- surface_range_m``: the band the BCE fits tightly;
- ``free_samples`` with t uniform in ``[free_begin_ratio d, d - surface_range_m]``: free space,
  whose labels saturate the sigmoid (they only say "outside");
- ``behind_samples`` with t uniform in ``[d + surface_range_m, d + surface_range_m + behind_m]``:
  just inside the object, so the SDF changes sign across the surface.

The projective label overestimates the true distance on oblique surfaces; within the narrow
surface band and through the saturating sigmoid this does not matter (PIN-SLAM does the same).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from services.slam.pin.config import PinConfig

SURFACE, FREE, BEHIND = 0, 1, 2


@dataclass(frozen=True)
class Samples:
    points: torch.Tensor  # (M, 3) world frame
    labels: torch.Tensor  # (M,) projective SDF, metres
    kind: torch.Tensor  # (M,) uint8: SURFACE, FREE or BEHIND
    depth: torch.Tensor  # (M,) measured range d of the sample's ray, metres (for loss weights)

    def __len__(self) -> int:
        return len(self.points)

    def subset(self, idx: torch.Tensor) -> "Samples":
        return Samples(self.points[idx], self.labels[idx], self.kind[idx], self.depth[idx])


def sample_rays(points_world: torch.Tensor, origin: torch.Tensor, config: PinConfig,
                generator: torch.Generator) -> Samples:
    """Samples for scan points ``(N, 3)`` (world frame) seen from ``origin (3,)``."""
    c = config
    dev = points_world.device
    ray = points_world - origin
    d = ray.norm(dim=1, keepdim=True).clamp_min(1e-6)
    u = ray / d
    n = len(points_world)

    def rand(m: int) -> torch.Tensor:
        return torch.rand((n, m), generator=generator).to(dev)

    parts_t, parts_kind = [], []
    ts = d + (2 * rand(c.surface_samples) - 1) * c.surface_range_m
    parts_t.append(ts)
    parts_kind.append(torch.full_like(ts, SURFACE, dtype=torch.uint8))
    if c.free_samples:
        lo = c.free_begin_ratio * d
        hi = (d - c.surface_range_m).clamp_min(lo)
        tf = lo + rand(c.free_samples) * (hi - lo)
        parts_t.append(tf)
        parts_kind.append(torch.full_like(tf, FREE, dtype=torch.uint8))
    if c.behind_samples:
        tb = d + c.surface_range_m + rand(c.behind_samples) * c.behind_m
        parts_t.append(tb)
        parts_kind.append(torch.full_like(tb, BEHIND, dtype=torch.uint8))
    t = torch.cat(parts_t, dim=1)  # (N, S)
    kind = torch.cat(parts_kind, dim=1)
    pts = origin + u[:, None, :] * t[..., None]
    labels = d - t
    depth = d.expand_as(t)
    return Samples(pts.reshape(-1, 3), labels.reshape(-1), kind.reshape(-1), depth.reshape(-1))
