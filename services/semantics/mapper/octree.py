"""The semantic OcTree: log-odds vectors over the occupied classes, on 16-bit octree keys.

Storage follows the octree three levels above the leaves: a node of 8^3 leaf voxels (a
"block") is either dense (512 log-odds vectors and a known mask in a slab of preallocated
arrays) or pruned (all 512 leaves known and equal, one vector stored, as OctoMap collapses
identical children). Blocks are found by their packed key in a sorted int64 array
(``np.searchsorted``), so one scan costs a handful of vectorised passes over the voxels it
touches and one merge of the few new block keys. Coarser levels (inner nodes) are computed on
demand by max-pooling, as OctoMap's inner nodes hold the maximum of their children.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from services.semantics.mapper import compiled as kernels
from services.semantics.mapper import octree_keys as K
from services.semantics.mapper.config import OctreeConfig
from services.semantics.mapper.logodds import FREE, NONE, decide
from services.semantics.mapper.rays import FrameUpdate, Scan, compute_update, level_weight, weight_levels


SPARSE_BELOW = 64  # blocks with fewer observed leaves than this are updated leaf by leaf
FIXED_SCALE = 4096.0  # int16 storage: log-odds in steps of about 2^-12, within +-8
KNOWN_BYTES = K.BLOCK_VOXELS // 8  # the known mask of a block, one bit per leaf


@dataclass
class Changes:
    """Voxels whose state changed in one insert: full new state (not increments), and removals."""

    index: np.ndarray  # (N, 3) int32 signed voxel indices
    logodds: np.ndarray  # (N, K) float32
    removed: np.ndarray  # (M, 3) int32

    def __len__(self) -> int:
        return len(self.index)


@dataclass
class TreeStats:
    blocks: int
    dense_blocks: int
    pruned_blocks: int
    known_voxels: int
    occupied_voxels: int
    memory_bytes: int


class SemanticOctree:
    """A semantic OcTree at ``cfg.resolution`` over ``cfg.classes`` (free is the reference)."""

    def __init__(self, cfg: OctreeConfig | None = None) -> None:
        self.cfg = cfg or OctreeConfig()
        self.cfg.validate()
        self.nclasses = len(self.cfg.classes)
        self._psi = np.float32(self.cfg.psi)
        self._phi = np.float32(self.cfg.phi)
        self._lo = np.float32(self.cfg.clamp_min)
        self._hi = np.float32(self.cfg.clamp_max)
        self._prior = np.float32(self.cfg.prior)
        # storage: float32, or int16 fixed point in steps of 1 / FIXED_SCALE; the update runs in
        # the storage's own units (int32 sums for int16), so it is exact and the same everywhere
        self._fixed = self.cfg.storage_dtype == "int16"
        # units per log-odds: about FIXED_SCALE, chosen so that psi is a whole multiple of 32 units,
        # so that the hit weights 1/2 .. 1/32 (every third step) and the prior -psi sum exactly as
        # in floats (two half-weight hits on the prior tie with free, occupied as OctoMap's >=)
        self._scale = float(max(1, round(abs(self.cfg.psi) * FIXED_SCALE / 32)) * 32 / abs(self.cfg.psi))
        self._dtype = np.dtype(np.int16 if self._fixed else np.float32)
        self._work = np.int32 if self._fixed else np.float32
        self._lo_w, self._hi_w, self._prior_w = (self._units(x) for x in (self._lo, self._hi, self._prior))
        # the lower clamp as stored: a block whose leaves all hold it cannot be changed by a pass-through
        self._floor = np.float32(self._to_float(np.asarray([self._lo_w]))[0])
        self._lut_w = self._units(self._lut())
        self.clear()

    def _units(self, x):
        """Log-odds (a float or an array) in the storage's arithmetic units."""
        if self._fixed:
            return np.rint(np.asarray(x, np.float64) * self._scale).astype(np.int32)
        return np.asarray(x, np.float32) if np.ndim(x) else np.float32(x)

    def _to_float(self, a: np.ndarray) -> np.ndarray:
        """Stored (or work-unit) values as float32 log-odds (the nearest float to each step)."""
        if self._fixed:
            return (np.asarray(a, np.float64) * (1.0 / self._scale)).astype(np.float32)
        return np.asarray(a, np.float32)

    def _from_float(self, a: np.ndarray) -> np.ndarray:
        """Float log-odds as stored (int16: rounded to the nearest step)."""
        if self._fixed:
            q = np.rint(np.asarray(a, np.float64) * self._scale)
            return np.clip(q, -32768, 32767).astype(np.int16)
        return np.asarray(a, np.float32)

    # -- state ----------------------------------------------------------------------------------
    def clear(self) -> None:
        """Forget everything (a new epoch starts from an empty tree)."""
        k = self.nclasses
        self._keys = np.empty(0, np.int64)  # sorted packed block keys
        self._slot = np.empty(0, np.int64)  # dense slot per block, -1 = pruned
        self._uniform = np.empty((0, k), np.float32)  # the state of a pruned block's leaves
        self._stamp = np.empty(0, np.int64)  # insert counter at the block's last change
        self._data = np.zeros((0, k, K.BLOCK_VOXELS), self._dtype)  # class-major: per-class rows are contiguous
        self._known = np.zeros((0, KNOWN_BYTES), np.uint8)  # a bit per leaf (little-endian within a byte)
        self._free_slots = np.empty(0, np.int64)
        self._used = 0  # slots ever handed out (the slab's high-water mark)
        self.inserts = 0

    @property
    def resolution(self) -> float:
        return float(self.cfg.resolution)

    @property
    def classes(self) -> tuple[str, ...]:
        return tuple(self.cfg.classes)

    def _kn(self, slots: np.ndarray) -> np.ndarray:
        """(n, 512) bool known masks of the dense slots."""
        return np.unpackbits(self._known[slots], axis=1, bitorder="little").view(bool)

    def _kn_at(self, slots: np.ndarray, local: np.ndarray) -> np.ndarray:
        """Known bits of single leaves (slot, local number)."""
        local = np.asarray(local)
        return ((self._known[slots, local >> 3] >> (local & 7).astype(np.uint8)) & 1).astype(bool)

    def _mark(self, slots: np.ndarray, local: np.ndarray) -> None:
        """Sets the known bits of single leaves (pairs may share a byte: a buffered or)."""
        local = np.asarray(local)
        np.bitwise_or.at(self._known, (slots, local >> 3), np.left_shift(1, local & 7).astype(np.uint8))

    # -- insertion ------------------------------------------------------------------------------
    def insert_scan(self, scan: Scan, changes: bool = True) -> Changes | None:
        """Fuse one depth scan (hits, pass-throughs, one observation per voxel)."""
        return self.integrate(compute_update(scan, self.cfg, skip=self.settled), changes)

    def settled(self, blocks: np.ndarray) -> np.ndarray:
        """True for blocks that pass-throughs cannot change: pruned, every class at the lower
        clamp (OctoMap's early abort at the clamping threshold, for a whole block at once)."""
        pos, found = self._find(blocks)
        out = np.zeros(len(blocks), bool)
        fp = pos[found]
        out[found] = (self._slot[fp] < 0) & (self._uniform[fp] <= self._floor).all(axis=1)
        return out

    def integrate(self, up: FrameUpdate, changes: bool = True) -> Changes | None:
        """Apply the per-voxel observations of one scan (the Bayesian update, clamped)."""
        self.inserts += 1
        obs = up.obs
        touched = (obs != NONE).any(axis=1)
        blocks, obs = up.blocks[touched], obs[touched]
        out_idx: list[np.ndarray] = []
        out_val: list[np.ndarray] = []
        if len(blocks):
            pos, found = self._find(blocks)
            # a pruned block at the free clamp that only sees pass-throughs cannot change
            hits = (obs >= 0).any(axis=1)
            if found.any():
                fp = pos[found]
                pruned = self._slot[fp] < 0
                at_floor = (self._uniform[fp] <= self._floor).all(axis=1)
                skip = np.zeros(len(blocks), bool)
                skip[np.nonzero(found)[0][pruned & at_floor & ~hits[found]]] = True
                blocks, obs, pos, found = blocks[~skip], obs[~skip], pos[~skip], found[~skip]
            if len(blocks):
                if (~found).any():
                    self._add_blocks(blocks[~found])
                    pos, found = self._find(blocks)
                self._expand(pos[self._slot[pos] < 0])
                slots = self._slot[pos]
                idx, val = self._apply(slots, obs, changes)
                if changes and len(idx[0]):
                    origin = K.block_origin(blocks)
                    out_idx.append((origin[idx[0]] + K.local_offsets()[idx[1]]).astype(np.int32))
                    out_val.append(val)
                self._stamp[pos] = self.inserts
                if self.cfg.prune:
                    self._prune_uniform(pos[self._uniform_rows])
        removed = self._evict() if self.cfg.max_blocks else np.empty((0, 3), np.int32)
        if self._used > 256 and len(self._free_slots) > self._used // 2:
            self._compact()
        if not changes:
            return None
        if out_idx:
            index, val = out_idx[0], out_val[0]
        else:
            index, val = np.empty((0, 3), np.int32), np.empty((0, self.nclasses), np.float32)
        return Changes(index, val, removed)

    def _lut(self) -> np.ndarray:
        """Increment of class k for each observation code, indexed by the code's byte
        (``c + K * level`` a hit of class c with weight ``w = level_weight(level)``, 255 FREE, 254
        NONE). A hit of weight w is the certain hit with chance w and no information otherwise:
        ``w * psi`` to its class, ``w * phi`` to the others."""
        k = self.nclasses
        n = weight_levels(k)
        lut = np.zeros((k, 256), np.float32)
        lut[:, FREE & 0xFF] = self._phi
        for level in range(n):
            w = np.float32(level_weight(level))
            lut[:, k * level: k * (level + 1)] = w * self._phi
            lut[np.arange(k), k * level + np.arange(k)] = w * self._psi
        return lut

    def _apply(self, slots: np.ndarray, obs: np.ndarray, changes: bool):
        """Update the dense blocks ``slots``; return the changed leaves as (block row, local
        number) and their new state, and mark in ``_uniform_rows`` what became uniform.

        Compiled (numba), every block in one pass; in numpy, blocks with many observations are
        updated whole, in cache-sized chunks, and blocks where a few rays graze (most of them,
        with sparse depth) voxel by voxel."""
        if self.cfg.compiled and kernels.available():
            return self._apply_compiled(slots, obs, changes)
        lut = self._lut_w
        count = (obs != NONE).sum(axis=1)
        few = count < SPARSE_BELOW
        dense_rows = np.nonzero(~few)[0]
        rows: list[np.ndarray] = []
        locs: list[np.ndarray] = []
        vals: list[np.ndarray] = []
        uniform = np.zeros(len(slots), bool)
        if few.any():
            sr = np.nonzero(few)[0]
            r, l, v, u = self._apply_sparse(slots[sr], obs[sr], lut, changes)
            rows.append(sr[r])
            locs.append(l)
            vals.append(v)
            uniform[sr] = u
        slots_d, obs_d = slots[dense_rows], obs[dense_rows]
        step = max(1, self.cfg.chunk_voxels // K.BLOCK_VOXELS)
        for s in range(0, len(slots_d), step):
            sl = slots_d[s:s + step]
            code = obs_d[s:s + step].view(np.uint8)
            seen = code != (NONE & 0xFF)
            old = self._data[sl].astype(self._work)
            kn = self._kn(sl)
            new = np.empty_like(old)
            ch = seen & ~kn if changes else None
            first = (seen & ~kn).astype(self._work) * self._prior_w if self._prior else None
            for k in range(self.nclasses):  # a loop over classes, not voxels
                nk = new[:, k, :]
                np.add(old[:, k, :], lut[k][code], out=nk)
                if first is not None:  # a voxel's first observation starts from the prior
                    nk += first
                np.clip(nk, self._lo_w, self._hi_w, out=nk)
                if changes:
                    ch |= nk != old[:, k, :]
            kn |= seen
            self._data[sl] = new
            self._known[sl] = np.packbits(kn, axis=1, bitorder="little")
            if self.cfg.prune:
                uniform[dense_rows[s:s + step]] = kn.all(axis=1) & (new == new[:, :, :1]).all(axis=(1, 2))
            if changes:
                b, l = np.nonzero(ch)
                rows.append(dense_rows[s + b])
                locs.append(l)
                vals.append(self._to_float(new[b, :, l]))
        self._uniform_rows = uniform
        if not changes or not rows:
            e = np.empty(0, np.intp)
            return (e, e), np.empty((0, self.nclasses), np.float32)
        return (np.concatenate(rows), np.concatenate(locs)), np.concatenate(vals)

    def _apply_compiled(self, slots: np.ndarray, obs: np.ndarray, changes: bool):
        """``_apply`` with the compiled kernel (``compiled.update_blocks``): the same sums."""
        changed = np.zeros(obs.shape, bool)
        uniform = np.zeros(len(slots), bool)
        kernels.update_blocks(self._data, self._known, np.ascontiguousarray(slots, np.int64),
                              np.ascontiguousarray(obs).view(np.uint8), self._lut_w, self._prior_w, self._lo_w,
                              self._hi_w, NONE & 0xFF, changed, uniform, bool(self.cfg.prune))
        self._uniform_rows = uniform
        if not changes:
            e = np.empty(0, np.intp)
            return (e, e), np.empty((0, self.nclasses), np.float32)
        b, l = np.nonzero(changed)
        return (b, l), self._to_float(self._data[slots[b], :, l])

    def _apply_sparse(self, slots: np.ndarray, obs: np.ndarray, lut: np.ndarray, changes: bool):
        """Voxel-by-voxel update of the observed leaves of blocks ``slots``."""
        b, l = np.nonzero(obs != NONE)
        sl = slots[b]
        code = obs[b, l].view(np.uint8)
        old = self._data[sl, :, l].astype(self._work)  # (n, K)
        kn = self._kn_at(sl, l)
        new = old + lut[:, code].T
        if self._prior:
            new[~kn] += self._prior_w
        np.clip(new, self._lo_w, self._hi_w, out=new)
        self._data[sl, :, l] = new
        self._mark(sl, l)
        uniform = np.zeros(len(slots), bool)
        if self.cfg.prune:
            full = (self._known[slots] == 255).all(axis=1)  # rare: a block known whole, grazed again
            if full.any():
                d = self._data[slots[full]]
                uniform[full] = (d == d[:, :, :1]).all(axis=(1, 2))
        if not changes:
            e = np.empty(0, np.intp)
            return e, e, np.empty((0, self.nclasses), np.float32), uniform
        ch = ~kn | (new != old).any(axis=1)
        return b[ch], l[ch], self._to_float(new[ch]), uniform

    def _find(self, blocks: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        pos = np.searchsorted(self._keys, blocks)
        found = pos < len(self._keys)
        found[found] = self._keys[pos[found]] == blocks[found]
        return pos, found

    def _alloc(self, n: int) -> np.ndarray:
        take = min(n, len(self._free_slots))
        got = self._free_slots[len(self._free_slots) - take:]
        self._free_slots = self._free_slots[: len(self._free_slots) - take]
        need = n - take
        if self._used + need > len(self._data):
            # grown by a quarter: the slab's spare capacity stays within 25 % of what is used
            cap = max(64, len(self._data) + len(self._data) // 4, self._used + need)
            data = np.zeros((cap, self.nclasses, K.BLOCK_VOXELS), self._dtype)
            known = np.zeros((cap, KNOWN_BYTES), np.uint8)
            data[: self._used] = self._data[: self._used]
            known[: self._used] = self._known[: self._used]
            self._data, self._known = data, known
        fresh = np.arange(self._used, self._used + need, dtype=np.int64)
        self._used += need
        slots = np.concatenate([got, fresh])
        self._data[slots] = 0
        self._known[slots] = 0
        return slots

    def _add_blocks(self, new: np.ndarray) -> None:
        slots = self._alloc(len(new))
        keys = np.concatenate([self._keys, new])
        order = np.argsort(keys, kind="stable")
        self._keys = keys[order]
        self._slot = np.concatenate([self._slot, slots])[order]
        self._uniform = np.concatenate([self._uniform, np.zeros((len(new), self.nclasses), np.float32)])[order]
        self._stamp = np.concatenate([self._stamp, np.full(len(new), self.inserts, np.int64)])[order]

    def _expand(self, pos: np.ndarray) -> None:
        """Give pruned blocks their 512 leaves back (before an update that may differ per leaf)."""
        if len(pos) == 0:
            return
        slots = self._alloc(len(pos))
        self._data[slots] = self._from_float(self._uniform[pos])[:, :, None]
        self._known[slots] = 255
        self._slot[pos] = slots

    def _prune(self, pos: np.ndarray) -> None:
        """Collapse the dense blocks at ``pos`` whose leaves are all known and equal."""
        slots = self._slot[pos]
        kn = self._kn(slots)
        d = self._data[slots]
        self._prune_uniform(pos[kn.all(axis=1) & (d == d[:, :, :1]).all(axis=(1, 2))])

    def _prune_uniform(self, p: np.ndarray) -> None:
        if len(p) == 0:
            return
        self._uniform[p] = self._to_float(self._data[self._slot[p], :, 0])
        self._release(self._slot[p])
        self._slot[p] = -1

    def _compact(self) -> None:
        """Move the dense blocks to the front of a right-sized slab (after much pruning)."""
        dense = np.nonzero(self._slot >= 0)[0]
        used = self._slot[dense]
        n = len(used)
        cap = max(64, n + n // 4)
        data = np.zeros((cap, self.nclasses, K.BLOCK_VOXELS), self._dtype)
        known = np.zeros((cap, KNOWN_BYTES), np.uint8)
        data[:n] = self._data[used]
        known[:n] = self._known[used]
        self._data, self._known = data, known
        self._slot[dense] = np.arange(n)
        self._free_slots = np.empty(0, np.int64)
        self._used = n

    def _release(self, slots: np.ndarray) -> None:
        self._free_slots = np.concatenate([self._free_slots, slots.astype(np.int64)])

    def _evict(self) -> np.ndarray:
        """Drop the least recently changed blocks beyond ``max_blocks``; return their voxels."""
        extra = len(self._keys) - self.cfg.max_blocks
        if extra <= 0:
            return np.empty((0, 3), np.int32)
        order = np.argsort(self._stamp, kind="stable")[:extra]
        index, _ = self._voxels_of(np.sort(order))
        keep = np.ones(len(self._keys), bool)
        keep[order] = False
        dense = self._slot[order]
        self._release(dense[dense >= 0])
        self._keys, self._slot = self._keys[keep], self._slot[keep]
        self._uniform, self._stamp = self._uniform[keep], self._stamp[keep]
        return index

    # -- reading --------------------------------------------------------------------------------
    def _voxels_of(self, pos: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Known leaves (index, log-odds) of the blocks at table positions ``pos``."""
        slot = self._slot[pos]
        dense = slot >= 0
        dp = pos[dense]
        b, l = np.nonzero(self._kn(slot[dense]))
        idx_d = K.join(self._keys[dp][b], l)
        val_d = self._to_float(self._data[slot[dense]][b, :, l]) if len(b) else np.empty((0, self.nclasses), np.float32)
        pp = pos[~dense]
        nl = K.BLOCK_VOXELS
        idx_p = K.join(np.repeat(self._keys[pp], nl), np.tile(np.arange(nl), len(pp)))
        val_p = np.repeat(self._uniform[pp], nl, axis=0)
        return np.concatenate([idx_d, idx_p]), np.concatenate([val_d, val_p]).astype(np.float32)

    def voxels(self) -> tuple[np.ndarray, np.ndarray]:
        """Every known leaf: signed indices (N, 3) int32 and log-odds (N, K) float32, sorted by key."""
        idx, val = self._voxels_of(np.arange(len(self._keys)))
        order = np.argsort(K.pack_voxels(idx), kind="stable")
        return idx[order], val[order]

    def lookup(self, index: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Leaf log-odds (N, K) and known mask (N,) at signed voxel indices (N, 3)."""
        index = np.asarray(index).reshape(-1, 3)
        val = np.zeros((len(index), self.nclasses), np.float32)
        known = np.zeros(len(index), bool)
        ok = K.in_range(index)
        blk, loc = K.split(index[ok])
        pos, found = self._find(blk)
        sub = np.nonzero(ok)[0][found]
        pos, loc = pos[found], loc[found]
        slot = self._slot[pos]
        d = slot >= 0
        val[sub[d]] = self._to_float(self._data[slot[d], :, loc[d]])
        known[sub[d]] = self._kn_at(slot[d], loc[d])
        val[sub[~d]] = self._uniform[pos[~d]]
        known[sub[~d]] = True
        return val, known

    def query(self, points: np.ndarray, level: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """Log-odds (N, K) and known mask at points (N, 3) [m], at tree level ``level``.

        Level 0 is the leaves; level l is the inner node of edge ``resolution * 2**l``, whose
        state is the per-class maximum over its known leaves (OctoMap's max-child policy, which
        keeps an occupied leaf visible from above).
        """
        index = K.voxel_index(np.asarray(points).reshape(-1, 3), self.resolution)
        if level == 0:
            return self.lookup(index)
        cidx, cval = self.level_map(level)
        want = K.pack_voxels(index >> level)
        have = K.pack_voxels(cidx)
        pos = np.clip(np.searchsorted(have, want), 0, max(len(have) - 1, 0))
        known = (len(have) > 0) & (have[pos] == want) if len(have) else np.zeros(len(want), bool)
        val = np.zeros((len(want), self.nclasses), np.float32)
        val[known] = cval[pos[known]]
        return val, known

    def level_map(self, level: int) -> tuple[np.ndarray, np.ndarray]:
        """Every known node at ``level``: indices in units of ``resolution * 2**level`` and the
        per-class max of their leaves, sorted by key."""
        if not (0 <= level <= K.TREE_DEPTH):
            raise ValueError(f"level must be within 0..{K.TREE_DEPTH}")
        if level == 0:
            return self.voxels()
        slot = self._slot
        dense = np.nonzero(slot >= 0)[0]
        parts_i, parts_v = [], []
        if len(dense):
            d, l = np.nonzero(self._kn(slot[dense]))
            idx = K.join(self._keys[dense][d], l).astype(np.int64) >> level
            parts_i.append(idx)
            parts_v.append(self._to_float(self._data[slot[dense]][d, :, l]))
        pr = np.nonzero(slot < 0)[0]
        if len(pr):
            org = K.block_origin(self._keys[pr])
            if level >= K.BLOCK_BITS:
                parts_i.append(org >> level)
                parts_v.append(self._uniform[pr])
            else:
                n = 1 << (K.BLOCK_BITS - level)  # children per axis of a block at this level
                g = np.stack(np.meshgrid(*(np.arange(n),) * 3, indexing="ij"), -1).reshape(-1, 3)
                parts_i.append(((org >> level)[:, None, :] + g[None]).reshape(-1, 3))
                parts_v.append(np.repeat(self._uniform[pr], len(g), axis=0))
        if not parts_i:
            return np.empty((0, 3), np.int32), np.empty((0, self.nclasses), np.float32)
        idx = np.concatenate(parts_i)
        val = np.concatenate(parts_v)
        packed = K.pack_voxels(idx)
        order = np.argsort(packed, kind="stable")
        packed, val = packed[order], val[order]
        first = np.concatenate([[True], packed[1:] != packed[:-1]])
        starts = np.nonzero(first)[0]
        return K.unpack_voxels(packed[starts]), np.maximum.reduceat(val, starts, axis=0).astype(np.float32)

    def occupied(self, level: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """Centres (N, 3) [m] and decided class (N,) 1..K of the occupied nodes at ``level``."""
        idx, val = self.level_map(level)
        cls = decide(val)
        m = cls > 0
        size = self.resolution * (1 << level)
        return (idx[m].astype(np.float64) + 0.5) * size, cls[m]

    def stats(self) -> TreeStats:
        dense = int((self._slot >= 0).sum())
        pruned = len(self._keys) - dense
        slot = self._slot[self._slot >= 0]
        known = int(self._kn(slot).sum()) + pruned * K.BLOCK_VOXELS
        occ = int((decide(self._to_float(self._data[slot].transpose(0, 2, 1)[self._kn(slot)])) > 0).sum()) \
            if dense else 0
        occ += int((decide(self._uniform[self._slot < 0]) > 0).sum()) * K.BLOCK_VOXELS if pruned else 0
        return TreeStats(len(self._keys), dense, pruned, known, occ, self.memory_bytes())

    def memory_bytes(self) -> int:
        """Bytes held: the block table plus the dense slab (allocated capacity, not just used)."""
        return int(self._keys.nbytes + self._slot.nbytes + self._uniform.nbytes + self._stamp.nbytes
                   + self._data.nbytes + self._known.nbytes + self._free_slots.nbytes)

    # -- loading --------------------------------------------------------------------------------
    def set_voxels(self, index: np.ndarray, logodds: np.ndarray) -> None:
        """Overwrite leaves with given states (loading a snapshot into a tree)."""
        index = np.asarray(index, np.int32).reshape(-1, 3)
        logodds = np.asarray(logodds, np.float32).reshape(len(index), self.nclasses)
        if len(index) == 0:
            return
        blk, loc = K.split(index)
        ub = np.unique(blk)
        pos, found = self._find(ub)
        if (~found).any():
            self._add_blocks(ub[~found])
        pos, _ = self._find(ub)
        self._expand(pos[self._slot[pos] < 0])
        p, _ = self._find(blk)
        slot = self._slot[p]
        self._data[slot, :, loc] = self._from_float(logodds)
        self._mark(slot, loc)
        if self.cfg.prune:
            self._prune(pos)
