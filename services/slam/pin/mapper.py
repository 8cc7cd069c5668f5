"""Online mapping: grow the neural points from a registered scan and train them for a few steps.

Per mapped frame (``Mapper.integrate``):

1. select the local map around the sensor and add a neural point to every voxel of the scan
   that has none;
2. draw samples along the scan's rays (``sampler``);
3. run a few Adam steps on the local features (and the decoder, during the first
   ``freeze_decoder_after`` frames). Each batch mixes the new frame's samples with samples
   replayed from the pool. Loss: BCE between sigmoid(SDF / sigma) and sigmoid(label / sigma)
   plus ``eikonal_weight`` (|grad SDF| - 1)^2 on surface samples, the BCE weighted by the range
   of each sample's ray (``loss_range_ref_m``: far, noisier rays count less);
4. write the features back, mark the points the scan touched as updated, and put the frame's
   samples into the replay pool.
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F

from services.slam.pin.config import PinConfig
from services.slam.pin.neural_points import LocalMap, NeuralPointMap
from services.slam.pin.registration import range_weights
from services.slam.pin.replay import ReplayPool
from services.slam.pin.sampler import SURFACE, Samples, sample_rays
from services.slam.pin.voxel_index import pack, voxel_coords


class Mapper:
    def __init__(self, config: PinConfig, neural_map: NeuralPointMap) -> None:
        self.config = config
        self.map = neural_map
        self.device = neural_map.device
        self.pool = ReplayPool(config.pool_capacity, self.device)
        self.generator = torch.Generator().manual_seed(config.seed + 1)
        self.frames_mapped = 0
        self.last_loss = float("nan")

    def reset(self) -> None:
        self.pool.clear()
        self.generator = torch.Generator().manual_seed(self.config.seed + 1)
        self.frames_mapped = 0
        self.last_loss = float("nan")

    def local_map(self, centre: np.ndarray, travel: float) -> LocalMap:
        c = self.config
        return self.map.local_map(self.map.select(centre, c.local_radius_m, travel, c.local_travel_m))

    def integrate(self, points_world: np.ndarray, origin: np.ndarray, frame: int, anchor: int,
                  travel: float, iterations: int | None = None) -> LocalMap:
        """Map one registered scan (world-frame points, camera centre). Returns the new local map."""
        c = self.config
        dev = self.device
        pts = torch.as_tensor(np.asarray(points_world, np.float32), device=dev)
        o = torch.as_tensor(np.asarray(origin, np.float32), device=dev)
        local = self.local_map(origin, travel)
        self.map.add_points(pts, local, frame, anchor, travel)
        local = self.local_map(origin, travel)

        samples = sample_rays(pts, o, c, self.generator)
        if len(samples) > c.samples_per_frame:
            samples = samples.subset(self._choice(len(samples), c.samples_per_frame))
        self.pool.filter_local(origin, c.local_radius_m, travel, c.local_travel_m)

        if self.frames_mapped >= c.freeze_decoder_after and not self.map.decoder.frozen():
            self.map.decoder.freeze()
        n_iter = c.iterations if iterations is None else iterations
        if self.frames_mapped == 0 and iterations is None:
            n_iter = c.first_iterations
        if n_iter > 0 and len(local):
            self._train(local, samples, n_iter)

        touched = local.index.lookup(pack(voxel_coords(pts, c.voxel_m)))
        touched = torch.unique(touched[touched >= 0])
        mask = torch.zeros(len(local), dtype=torch.bool, device=dev)
        mask[touched] = True
        self.map.store_features(local, frame, travel, mask)
        self.pool.add(samples, anchor, travel)
        self.frames_mapped += 1
        return local

    def _choice(self, n: int, k: int) -> torch.Tensor:
        return torch.randperm(n, generator=self.generator)[:k].to(self.device)

    def _train(self, local: LocalMap, new: Samples, iterations: int) -> None:
        c = self.config
        local.features.requires_grad_(True)
        params = [local.features]
        if not self.map.decoder.frozen():
            params += list(self.map.decoder.parameters())
        opt = torch.optim.Adam(params, lr=c.learning_rate)
        n_new = int(round(c.batch_size * (c.new_sample_fraction if len(self.pool) else 1.0)))
        surface_new = torch.nonzero(new.kind == SURFACE).squeeze(1)
        loss_value = float("nan")
        for _ in range(iterations):
            parts = [new.subset(self._choice(len(new), min(n_new, len(new))))]
            if len(self.pool):
                parts.append(self.pool.draw(c.batch_size - n_new, self.generator))
            x = torch.cat([p.points for p in parts])
            label = torch.cat([p.labels for p in parts])
            depth = torch.cat([p.depth for p in parts])
            q = self.map.query(local, x)
            ok = q.count >= c.min_neighbours
            if not bool(ok.any()):
                break
            logits = q.sdf[ok] / c.sigma_m
            target = torch.sigmoid(label[ok] / c.sigma_m)
            weight = range_weights(depth[ok], c.loss_range_ref_m, c.loss_range_power)
            loss = F.binary_cross_entropy_with_logits(logits, target, weight=weight)
            if c.eikonal_weight > 0 and len(surface_new):
                pick = surface_new[self._choice(len(surface_new), min(c.eikonal_samples, len(surface_new)))]
                xe = new.points[pick].detach().clone().requires_grad_(True)
                qe = self.map.query(local, xe)
                (g,) = torch.autograd.grad(qe.sdf.sum(), xe, create_graph=True)
                oke = qe.count >= c.min_neighbours
                if bool(oke.any()):
                    loss = loss + c.eikonal_weight * ((g[oke].norm(dim=1) - 1.0) ** 2).mean()
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            loss_value = float(loss.detach())
        local.features.requires_grad_(False)
        self.last_loss = loss_value
