"""The replay pool: past training samples, so online training does not forget older views.

Each frame adds its samples (world frame, with the keyframe they are anchored to and the
travelled distance when they were taken). Before training, the pool is cut to the local map
(samples within ``local_radius_m`` of the sensor and ``local_travel_m`` of travel, like the
neural points they train) and to its capacity (oldest dropped first). A loop closure moves the
samples with their anchor keyframes, exactly as it moves the neural points.
"""

from __future__ import annotations

import numpy as np
import torch

from services.slam.pin.sampler import Samples


class ReplayPool:
    def __init__(self, capacity: int, device: torch.device) -> None:
        self.capacity = int(capacity)
        self.device = device
        self.clear()

    def clear(self) -> None:
        d = self.device
        self.points = torch.zeros((0, 3), device=d)
        self.labels = torch.zeros(0, device=d)
        self.kind = torch.zeros(0, dtype=torch.uint8, device=d)
        self.depth = torch.zeros(0, device=d)
        self.anchor = torch.zeros(0, dtype=torch.int64, device=d)
        self.travel = torch.zeros(0, device=d)

    def __len__(self) -> int:
        return len(self.points)

    def add(self, samples: Samples, anchor: int, travel: float) -> None:
        n = len(samples)
        self.points = torch.cat([self.points, samples.points])
        self.labels = torch.cat([self.labels, samples.labels])
        self.kind = torch.cat([self.kind, samples.kind])
        self.depth = torch.cat([self.depth, samples.depth])
        self.anchor = torch.cat([self.anchor, torch.full((n,), anchor, dtype=torch.int64, device=self.device)])
        self.travel = torch.cat([self.travel, torch.full((n,), float(travel), device=self.device)])
        if len(self) > self.capacity:
            self._keep(torch.arange(len(self) - self.capacity, len(self), device=self.device))

    def filter_local(self, centre: np.ndarray, radius: float, travel: float, window: float) -> None:
        c = torch.as_tensor(np.asarray(centre, np.float32), device=self.device)
        keep = (((self.points - c) ** 2).sum(1) <= radius * radius) & ((travel - self.travel) <= window)
        self._keep(torch.nonzero(keep).squeeze(1))

    def draw(self, n: int, generator: torch.Generator) -> Samples:
        if len(self) == 0 or n <= 0:
            return Samples(self.points[:0], self.labels[:0], self.kind[:0], self.depth[:0])
        idx = torch.randint(0, len(self), (n,), generator=generator).to(self.device)
        return Samples(self.points[idx], self.labels[idx], self.kind[idx], self.depth[idx])

    def move_with_anchors(self, corrections: dict[int, np.ndarray]) -> None:
        for kf, D in corrections.items():
            sel = self.anchor == int(kf)
            if not bool(sel.any()):
                continue
            R = torch.as_tensor(D[:3, :3], dtype=torch.float32, device=self.device)
            t = torch.as_tensor(D[:3, 3], dtype=torch.float32, device=self.device)
            self.points[sel] = self.points[sel] @ R.T + t

    def _keep(self, idx: torch.Tensor) -> None:
        self.points, self.labels, self.kind = self.points[idx], self.labels[idx], self.kind[idx]
        self.depth = self.depth[idx]
        self.anchor, self.travel = self.anchor[idx], self.travel[idx]
