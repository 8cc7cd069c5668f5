"""A consumer's copy of the map, kept from ``map/snapshot`` plus the ``map/delta`` stream.

The contract (the design brief, section 2; kept outside this repository): a delta carries the full new state of its voxels, so
applying one twice is harmless; deltas of an epoch are numbered 1, 2, 3, ... after the full
delta that opens it (seq 0); a jump in seq, or a delta of an epoch whose opening we missed,
means something was lost, and the consumer re-fetches ``map/snapshot``. Deltas that arrive
while the replica waits for that snapshot are kept (bounded) and replayed on top of it, so
nothing between the snapshot and the live stream is lost.

Pure logic (no bus, no I/O) on the wire format of ``common.messages.MapDelta`` only, so both the
mapper's tests and its consumers (the planner, the CLI viewer) use it without importing the mapper.
"""

from __future__ import annotations

import numpy as np

from common.counters import Counters

PACK_BITS = 21  # bits per axis of a packed key: the map's signed 16-bit indices fit with room to spare

APPLIED, DUPLICATE, STALE, GAP = "applied", "duplicate", "stale", "gap"


class ReplicaStats(Counters):
    """Deltas applied, dropped as duplicates or stale, sequence gaps, and snapshots taken."""

    NAMES = ("applied", "duplicates", "stale", "gaps", "snapshots")


def pack_voxels(index: np.ndarray) -> np.ndarray:
    """One sortable int64 per signed voxel index (N, 3), ordered by x, then y, then z."""
    u = np.asarray(index, np.int64) + (1 << (PACK_BITS - 1))
    return (u[..., 0] << (2 * PACK_BITS)) | (u[..., 1] << PACK_BITS) | u[..., 2]


def centres(index: np.ndarray, resolution: float) -> np.ndarray:
    """Voxel centres (N, 3) of signed voxel indices: the wire format's ``(i + 0.5) * resolution``."""
    return (np.asarray(index, np.float64) + 0.5) * resolution


def decide(h: np.ndarray) -> np.ndarray:
    """Most likely class per voxel, 0 free and 1..K occupied: the argmax of the softmax is the argmax
    of ``[0, h]`` (no exponentials); a tie with free counts as occupied, as OctoMap's
    ``isNodeOccupied``, so for one class this is exactly OctoMap's decision."""
    h = np.asarray(h)
    return np.where(h.max(axis=1) >= 0, h.argmax(axis=1) + 1, 0).astype(np.int8)


class MapReplica:
    """Voxels (signed keys, log-odds) at (epoch, seq); ``needs_resync`` after a gap."""

    def __init__(self, max_pending: int = 64) -> None:
        self.epoch = -1
        self.seq = -1
        self.resolution = 0.0
        self.classes: list[str] = []
        self.keys = np.zeros((0, 3), np.int32)
        self.logodds = np.zeros((0, 0), np.float32)
        self._codes = np.zeros(0, np.int64)
        self.needs_resync = True  # nothing loaded yet: a late joiner starts from a snapshot
        self.max_pending = max_pending
        self._pending: list = []
        self.stats = ReplicaStats()

    @property
    def ready(self) -> bool:
        return self.epoch >= 0

    def __len__(self) -> int:
        return len(self._codes)

    # -- loading --------------------------------------------------------------------------------
    def _load(self, epoch: int, seq: int, resolution: float, classes: list[str], keys: np.ndarray,
              logodds: np.ndarray) -> None:
        keys = np.asarray(keys, np.int32).reshape(-1, 3)
        codes = pack_voxels(keys)
        order = np.argsort(codes, kind="stable")
        self.epoch, self.seq = int(epoch), int(seq)
        self.resolution, self.classes = float(resolution), list(classes)
        self._codes, self.keys = codes[order], keys[order]
        self.logodds = np.asarray(logodds, np.float32).reshape(len(codes), len(self.classes))[order]

    def apply_snapshot(self, snap) -> str:
        """Replace everything with a ``MapSnapshot``, then replay the deltas kept since the gap."""
        if self.ready and (snap.epoch, snap.seq) < (self.epoch, self.seq) and not self.needs_resync:
            self.stats.stale += 1
            return STALE  # older than what we already hold
        self._load(snap.epoch, snap.seq, snap.resolution, snap.classes, snap.keys, snap.logodds)
        self.stats.snapshots += 1
        self.needs_resync = False
        pending, self._pending = sorted(self._pending, key=lambda d: (d.epoch, d.seq)), []
        for d in pending:
            if d.epoch == self.epoch and d.seq > self.seq:
                self.apply_delta(d)
        return APPLIED

    def apply_delta(self, delta) -> str:
        """Apply a ``MapDelta``: returns applied, duplicate, stale (an older epoch) or gap."""
        if delta.full:
            self._load(delta.epoch, delta.seq, delta.resolution, delta.classes, delta.keys, delta.logodds)
            self.needs_resync = False
            self._pending.clear()
            self.stats.applied += 1
            return APPLIED
        if self.ready and delta.epoch < self.epoch:
            self.stats.stale += 1
            return STALE
        if self.ready and delta.epoch == self.epoch and delta.seq <= self.seq:
            self.stats.duplicates += 1
            return DUPLICATE
        if (not self.ready or self.needs_resync or delta.epoch != self.epoch or delta.seq != self.seq + 1
                or list(delta.classes) != self.classes or delta.resolution != self.resolution):
            self.needs_resync = True
            self._pending.append(delta)
            del self._pending[:-self.max_pending]
            self.stats.gaps += 1
            return GAP
        self._merge(np.asarray(delta.keys, np.int32).reshape(-1, 3),
                    np.asarray(delta.logodds, np.float32).reshape(len(delta.keys), len(self.classes)),
                    None if delta.removed is None else np.asarray(delta.removed, np.int32).reshape(-1, 3))
        self.seq = int(delta.seq)
        self.stats.applied += 1
        return APPLIED

    def _merge(self, keys: np.ndarray, logodds: np.ndarray, removed: np.ndarray | None) -> None:
        if removed is not None and len(removed):
            gone = pack_voxels(removed)
            keep = ~np.isin(self._codes, gone)
            self._codes, self.keys, self.logodds = self._codes[keep], self.keys[keep], self.logodds[keep]
        if len(keys) == 0:
            return
        codes = pack_voxels(keys)
        order = np.argsort(codes, kind="stable")
        codes, keys, logodds = codes[order], keys[order], logodds[order]
        pos = np.searchsorted(self._codes, codes)
        found = pos < len(self._codes)
        found[found] = self._codes[pos[found]] == codes[found]
        self.logodds[pos[found]] = logodds[found]
        new = ~found
        if new.any():
            at = pos[new]
            self._codes = np.insert(self._codes, at, codes[new])
            self.keys = np.insert(self.keys, at, keys[new], axis=0)
            self.logodds = np.insert(self.logodds, at, logodds[new], axis=0)

    # -- reading --------------------------------------------------------------------------------
    def voxels(self) -> tuple[np.ndarray, np.ndarray]:
        """Signed keys (N, 3) int32 and log-odds (N, K) float32, sorted like the tree's export."""
        return self.keys, self.logodds

    def lookup(self, keys: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Log-odds (N, K) and known mask (N,) at signed voxel keys."""
        codes = pack_voxels(np.asarray(keys).reshape(-1, 3))
        pos = np.clip(np.searchsorted(self._codes, codes), 0, max(len(self._codes) - 1, 0))
        known = (self._codes[pos] == codes) if len(self._codes) else np.zeros(len(codes), bool)
        val = np.zeros((len(codes), len(self.classes)), np.float32)
        val[known] = self.logodds[pos[known]]
        return val, known

    def occupied(self) -> tuple[np.ndarray, np.ndarray]:
        """Centres (N, 3) [m] and decided class 1..K of every occupied voxel."""
        cls = decide(self.logodds) if len(self.logodds) else np.zeros(0, np.int8)
        m = cls > 0
        return centres(self.keys[m], self.resolution), cls[m]

    def centroids(self, name: str) -> np.ndarray:
        """Centres (N, 3) [m] of the voxels whose most likely class is ``name``."""
        if name not in self.classes:
            raise KeyError(f"{name!r} is not a map class ({', '.join(self.classes)})")
        pts, cls = self.occupied()
        return pts[cls == self.classes.index(name) + 1]
