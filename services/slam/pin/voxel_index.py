"""A voxel hash grid over neural points and its vectorised k-nearest-neighbour search (torch).

Each neural point lives in one voxel of side ``v``; the voxel's integer coordinates are packed
into one 64-bit key (21 bits per axis, so +-2^20 voxels, 4 km at 4 mm). Keys go into an
open-addressing hash table (multiplicative hash, linear probing, load factor <= 1/4, built and
queried with whole-tensor ops): a lookup is one or two gathers, and collisions are resolved by
probing, so no point is ever dropped (a fixed buffer without probing, as in PIN-SLAM, loses
the colliding ones). The table is rebuilt in milliseconds whenever the local map moves.

A query looks at the 3x3x3 voxels around its own and keeps the ``k`` nearest points found
there. With one point per voxel, every point within one voxel of the query is among the
candidates, so the result equals brute-force kNN restricted to that radius (tested).
"""

from __future__ import annotations

import torch

_BITS = 21
_OFFSET = 1 << (_BITS - 1)
_MASK = (1 << _BITS) - 1

# The 27 neighbour offsets, the query's own voxel first.
_OFFSETS = torch.tensor([[dx, dy, dz] for dx in (0, -1, 1) for dy in (0, -1, 1) for dz in (0, -1, 1)],
                        dtype=torch.int64)


def voxel_coords(points: torch.Tensor, voxel_m: float) -> torch.Tensor:
    """Integer voxel coordinates (N, 3) int64 of points (N, 3)."""
    return torch.floor(points / voxel_m).to(torch.int64)


def _hash(keys: torch.Tensor, mask: int) -> torch.Tensor:
    # Fibonacci hashing: the top bits of key * 2^64 / phi mix all three axes.
    return ((keys * -7046029254386353131) >> (64 - mask.bit_length())) & mask


def pack(coords: torch.Tensor) -> torch.Tensor:
    """Pack int64 voxel coordinates (..., 3) into one int64 key per voxel."""
    c = (coords + _OFFSET) & _MASK
    return (c[..., 0] << (2 * _BITS)) | (c[..., 1] << _BITS) | c[..., 2]


class VoxelIndex:
    """Sorted voxel keys of a set of points; ``lookup`` and ``knn`` over them.

    ``points`` are the indexed positions (M, 3); at most one per voxel is kept: where several
    fall into one voxel, the one with the highest ``priority`` wins (the newest, in the map).
    ``ids`` maps index slots back to the caller's point ids.
    """

    def __init__(self, points: torch.Tensor, voxel_m: float,
                 priority: torch.Tensor | None = None, ids: torch.Tensor | None = None) -> None:
        self.voxel_m = float(voxel_m)
        device = points.device
        n = len(points)
        ids = torch.arange(n, device=device) if ids is None else ids
        keys = pack(voxel_coords(points, voxel_m))
        if n and priority is not None:
            # Sort by priority descending first, then stable-sort by key: the first of each
            # run of equal keys is the highest-priority point.
            order = torch.argsort(priority, descending=True, stable=True)
            keys, ids, points = keys[order], ids[order], points[order]
        order = torch.argsort(keys, stable=True)
        keys, ids, points = keys[order], ids[order], points[order]
        if n:
            first = torch.ones(n, dtype=torch.bool, device=device)
            first[1:] = keys[1:] != keys[:-1]
            keys, ids, points = keys[first], ids[first], points[first]
        self.keys = keys
        self.ids = ids
        self.points = points

        self._build_table()

    def __len__(self) -> int:
        return len(self.keys)

    def _build_table(self) -> None:
        m = len(self.keys)
        size = 1 << max(4, int(4 * max(m, 1) - 1).bit_length())  # >= 4 m slots
        self._mask = size - 1
        self.table = torch.full((size,), -1, dtype=torch.int64, device=self.keys.device)
        pending = torch.arange(m, device=self.keys.device)
        home = _hash(self.keys, self._mask)
        probe = 0
        while len(pending):
            s = (home[pending] + probe) & self._mask
            free = self.table[s] < 0
            cand, cs = pending[free], s[free]
            self.table[cs] = cand  # where several claim one slot, one wins ...
            won = self.table[cs] == cand
            pending = torch.cat([pending[~free], cand[~won]])  # ... the others probe on
            probe += 1
        self._max_probe = probe

    def lookup(self, keys: torch.Tensor) -> torch.Tensor:
        """Slot of each key (any shape), -1 where the voxel holds no point."""
        flat = keys.reshape(-1)
        if len(self.keys) == 0:
            return torch.full_like(keys, -1)
        home = _hash(flat, self._mask)
        slot = self.table[home]  # first probe over everything: most keys end here
        out = torch.where(self.keys[slot.clamp(min=0)] == flat, slot, -1)
        todo = torch.nonzero((slot >= 0) & (out < 0)).squeeze(1)
        for probe in range(1, self._max_probe):
            if len(todo) == 0:
                break
            slot = self.table[(home[todo] + probe) & self._mask]
            hit = slot >= 0
            match = hit & (self.keys[slot.clamp(min=0)] == flat[todo])
            out[todo[match]] = slot[match]
            todo = todo[hit & ~match]  # an empty slot ends the probe sequence: absent
        return out.reshape(keys.shape)

    def contains(self, points: torch.Tensor) -> torch.Tensor:
        """Whether the voxel of each point already holds a point (N,) bool."""
        return self.lookup(pack(voxel_coords(points, self.voxel_m))) >= 0

    def knn(self, queries: torch.Tensor, k: int) -> tuple[torch.Tensor, torch.Tensor]:
        """The ``k`` nearest indexed points among the 27 voxels around each query.

        Returns ``(slots (N, k) int64, distances (N, k))``, nearest first; a missing neighbour
        has slot -1 and distance +inf. Differentiable in ``queries`` through the distances.
        """
        centre = voxel_coords(queries.detach(), self.voxel_m)
        cand = self.lookup(pack(centre[:, None, :] + _OFFSETS.to(queries.device)[None]))  # (N, 27)
        valid = cand >= 0
        safe = cand.clamp(min=0)
        if len(self.points) == 0:
            n = len(queries)
            return (torch.full((n, k), -1, dtype=torch.int64, device=queries.device),
                    torch.full((n, k), float("inf"), device=queries.device, dtype=queries.dtype))
        diff = queries[:, None, :] - self.points[safe]
        d2 = (diff * diff).sum(-1).detach()
        d2 = torch.where(valid, d2, torch.full_like(d2, float("inf")))
        d2k, sel = torch.topk(d2, k, dim=1, largest=False)
        slots = torch.gather(cand, 1, sel)
        slots = torch.where(torch.isfinite(d2k), slots, torch.full_like(slots, -1))
        # Distances recomputed from the selected points so that they carry gradients.
        nd = queries[:, None, :] - self.points[slots.clamp(min=0)]
        dist = torch.sqrt((nd * nd).sum(-1) + 1e-18)
        dist = torch.where(slots >= 0, dist, torch.full_like(dist, float("inf")))
        return slots, dist
