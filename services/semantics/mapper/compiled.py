"""The mapper's inner loops, compiled with numba when it is installed: the per-voxel
pass-through test of ``rays._Frame.voxels_free`` over whole mixed blocks, the log-odds update
of whole blocks (``SemanticOctree._apply``), and the class vote of each endpoint voxel.

Why: in numpy the test needs a hierarchy of octants (to keep the temporaries small) and a dozen
full-array passes per voxel; compiled, one loop over the 512 voxels of each mixed block does the
same float32 arithmetic in registers. The answer is the per-voxel test's, bit for bit: the
hierarchy never changes it (``tests/mapper/test_mapper_octree.py``), and the voxel centres are
summed in the same order and precision as ``rays._refine`` sums them.

``free_level`` l > 0 is the coarse free-space mode: each node of ``2^l`` voxels per edge is tested
once, at its centre's pixel with one voxel's footprint, against the depth of its farthest leaf
centre, and all its leaves are freed together (``rays._mixed_nodes``).
"""

from __future__ import annotations


import numpy as np

try:  # optional accelerator: the same test, compiled
    import numba
except ImportError:  # pragma: no cover - exercised where numba is absent
    numba = None


def available() -> bool:
    """True when the compiled kernel can run."""
    return numba is not None


def mixed_free(obs: np.ndarray, rows: np.ndarray, bs: np.ndarray, vcentre: np.ndarray, members: np.ndarray,
                flat_mx: np.ndarray, level_offset: np.ndarray, W: int, H: int, cu: np.float32, cv: np.float32,
                c_half: np.float32, node_dz: np.float32, free_code: int) -> None:
    """Marks ``free_code`` in ``obs[rows[i]]`` at the leaves (``members``, local numbers) of each node
    of mixed block ``i`` (corner ``bs[i]``, pixel-scaled camera frame) that passes the test.
    ``flat_mx``: the flattened max-filtered stack; ``level_offset``: its level starts by quarter
    pixels of the footprint's half edge (``rays.quarter_levels``).
    ``vcentre`` (nodes, 3, 2): each node's centre offset as (group corner, offset within the group),
    summed in that order; ``c_half``: half the node's edge times the focal; ``node_dz``: the depth
    from its centre to its farthest leaf centre (0 for single voxels)."""
    nv = vcentre.shape[0]
    per = members.shape[1]
    for i in range(rows.shape[0]):
        r = rows[i]
        bx, by, bz = bs[i, 0], bs[i, 1], bs[i, 2]
        for n in range(nv):
            xs = (bx + vcentre[n, 0, 0]) + vcentre[n, 0, 1]
            ys = (by + vcentre[n, 1, 0]) + vcentre[n, 1, 1]
            zc = (bz + vcentre[n, 2, 0]) + vcentre[n, 2, 1]
            if not zc > np.float32(1e-4):
                continue
            iz = np.float32(1.0) / zc
            u = xs * iz
            u = u + cu
            v = ys * iz
            v = v + cv
            ui = np.int32(u)
            vi = np.int32(v)
            half = iz * c_half
            fu = np.float32(u - np.float32(ui)) - np.float32(0.5)
            fv = np.float32(v - np.float32(vi)) - np.float32(0.5)
            if abs(fu) > half or abs(fv) > half:
                continue
            ui -= 1
            vi -= 1
            if ui < 0 or vi < 0 or ui >= W or vi >= H:
                continue
            q = np.int64(half * np.float32(4.0))  # the window level's bins end on quarter pixels
            if q > level_offset.shape[0] - 1:
                q = level_offset.shape[0] - 1
            if flat_mx[level_offset[q] + vi * W + ui] > zc + node_dz:
                for k in range(per):
                    obs[r, members[n, k]] = free_code


def update_blocks(data: np.ndarray, known: np.ndarray, slots: np.ndarray, code: np.ndarray, lut: np.ndarray,
                  prior, lo, hi, none_code: int, changed: np.ndarray, uniform: np.ndarray, prune: bool) -> None:
    """The Bayesian update of the observed leaves of the dense blocks ``slots`` in place, in the
    storage's units (float32, or int16 fixed point with an int32 ``lut``): ``data[s, k, l] +=
    lut[k, code]`` (plus ``prior`` at a leaf's first observation), clamped to ``[lo, hi]``; as
    ``SemanticOctree._apply`` does in numpy. ``changed[i, l]``: the leaf's state changed (a first
    observation counts); ``uniform[i]``: with ``prune``, every leaf of the block known and equal.
    ``known`` (slots, 64) uint8: one bit per leaf, little-endian within each byte."""
    nk = data.shape[1]
    nl = data.shape[2]
    for i in range(slots.shape[0]):
        s = slots[i]
        for l in range(nl):
            c = code[i, l]
            if c == none_code:
                continue
            bit = np.uint8(1 << (l & 7))
            first = (known[s, l >> 3] & bit) == 0
            ch = first
            for k in range(nk):
                old = data[s, k, l]
                v = old + lut[k, c]
                if first:
                    v = v + prior
                if v < lo:
                    v = lo
                elif v > hi:
                    v = hi
                if v != old:
                    ch = True
                data[s, k, l] = v
            known[s, l >> 3] |= bit
            changed[i, l] = ch
        if prune:
            u = True
            for j in range(known.shape[1]):
                if known[s, j] != 255:
                    u = False
                    break
            if u:
                for k in range(nk):
                    v0 = data[s, k, 0]
                    for l in range(1, nl):
                        if data[s, k, l] != v0:
                            u = False
                            break
                    if not u:
                        break
            uniform[i] = u


def vote_endpoints(o: np.ndarray, vox: np.ndarray, cls: np.ndarray, lev: np.ndarray, ncls: int) -> int:
    """Writes each endpoint voxel's hit code ``c + ncls * level`` into ``o[vox]``: ``c`` the class
    most of its endpoints have (ties to the lower index), ``level`` the lowest weight step among
    that class's endpoints, as ``rays.compute_update`` does with a sort in numpy. One pass through
    an open-addressing table of the voxels instead of sorting the endpoints. Returns the voxels hit."""
    n = vox.shape[0]
    size = 16
    while size < 2 * n:
        size *= 2
    mask = size - 1
    keys = np.full(size, -1, np.int64)
    counts = np.zeros((size, ncls), np.int32)
    best = np.full((size, ncls), 32767, np.int16)
    used = np.empty(n, np.int64)
    nused = 0
    for i in range(n):
        v = vox[i]
        h = (v * 0x9E3779B1) & mask
        while keys[h] != -1 and keys[h] != v:
            h = (h + 1) & mask
        if keys[h] == -1:
            keys[h] = v
            used[nused] = h
            nused += 1
        c = cls[i]
        counts[h, c] += 1
        if lev[i] < best[h, c]:
            best[h, c] = lev[i]
    for j in range(nused):
        h = used[j]
        win = 0
        for c in range(1, ncls):
            if counts[h, c] > counts[h, win]:
                win = c
        o[keys[h]] = win + ncls * best[h, win]
    return nused


if numba is not None:
    mixed_free = numba.njit(cache=True, nogil=True)(mixed_free)
    update_blocks = numba.njit(cache=True, nogil=True)(update_blocks)
    vote_endpoints = numba.njit(cache=True, nogil=True)(vote_endpoints)
