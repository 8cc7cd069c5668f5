"""The planner's copy of the map: a snapshot plus the deltas after it (``map/delta`` contract).

A delta carries the full new state of its voxels (replacement, not increments), so applying one
twice is harmless. A delta of another epoch that is not ``full``, or a jump in ``seq``, means
deltas were lost: the replica says so and the service re-fetches ``map/snapshot``.
No I/O.
"""

from __future__ import annotations

import numpy as np

_BIAS = 1 << 20


def _codes(keys: np.ndarray) -> np.ndarray:
    k = np.asarray(keys, dtype=np.int64).reshape(-1, 3) + _BIAS
    return (k[:, 0] << 42) | (k[:, 1] << 21) | k[:, 2]


class MapReplicaState:
    """Voxels (keys, log-odds) at (epoch, seq)."""

    def __init__(self) -> None:
        self.epoch = -1
        self.seq = -1
        self.resolution = 0.0
        self.classes: list[str] = []
        self.keys = np.zeros((0, 3), np.int32)
        self.logodds = np.zeros((0, 0), np.float32)
        self._codes = np.zeros(0, np.int64)

    @property
    def ready(self) -> bool:
        return self.epoch >= 0

    def load(self, epoch: int, seq: int, resolution: float, classes: list[str], keys: np.ndarray,
             logodds: np.ndarray) -> None:
        """Replace everything (a snapshot, or a ``full`` delta that opens an epoch)."""
        self.epoch, self.seq, self.resolution, self.classes = int(epoch), int(seq), float(resolution), list(classes)
        codes = _codes(keys)
        order = np.argsort(codes, kind="stable")
        self._codes, self.keys = codes[order], np.asarray(keys, np.int32).reshape(-1, 3)[order]
        self.logodds = np.asarray(logodds, np.float32).reshape(len(codes), len(classes))[order]

    def apply(self, delta) -> str:
        """Apply a ``MapDelta``. Returns "applied", "duplicate" (already have it) or "gap"."""
        if delta.full:
            self.load(delta.epoch, delta.seq, delta.resolution, delta.classes, delta.keys, delta.logodds)
            return "applied"
        if delta.epoch != self.epoch or list(delta.classes) != self.classes or delta.resolution != self.resolution:
            return "gap"
        if delta.seq <= self.seq:
            return "duplicate"
        if delta.seq != self.seq + 1:
            return "gap"
        new_codes = _codes(delta.keys)
        gone = new_codes if delta.removed is None else np.concatenate([new_codes, _codes(delta.removed)])
        keep = ~np.isin(self._codes, gone)
        codes = np.concatenate([self._codes[keep], new_codes])
        keys = np.concatenate([self.keys[keep], np.asarray(delta.keys, np.int32).reshape(-1, 3)])
        logodds = np.concatenate([self.logodds[keep], np.asarray(delta.logodds, np.float32)])
        order = np.argsort(codes, kind="stable")
        self._codes, self.keys, self.logodds = codes[order], keys[order], logodds[order]
        self.seq = int(delta.seq)
        return "applied"
