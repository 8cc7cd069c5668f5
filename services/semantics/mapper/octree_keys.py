"""Integer octree keys, as OctoMap's: 16 bits per axis, voxel ``i = floor(x / resolution)``.

OctoMap stores ``i + 32768`` as an unsigned 16-bit key per axis (a tree of depth 16); the wire
format (``MapDelta.keys``) carries the signed index ``i`` itself, whose voxel centre is
``(i + 0.5) * resolution``. Internally the tree groups voxels into blocks of 8^3 (the octree
node three levels above the leaves): ``block = (i + 32768) >> 3`` per axis, packed into one
int64, and ``local = (i + 32768) & 7`` per axis, packed into 0..511.
"""

from __future__ import annotations

import numpy as np

from common.map_replica import PACK_BITS as _VB, centres, pack_voxels  # noqa: F401  (the wire format's packing)

KEY_BITS = 16
KEY_OFFSET = 1 << (KEY_BITS - 1)  # 32768, OctoMap's tree_max_val
BLOCK_BITS = 3  # 8 voxels per block edge
BLOCK_EDGE = 1 << BLOCK_BITS
BLOCK_VOXELS = BLOCK_EDGE**3  # 512
TREE_DEPTH = KEY_BITS
_BK = KEY_BITS - BLOCK_BITS  # 13 bits per axis in a block key


def voxel_index(points: np.ndarray, resolution: float) -> np.ndarray:
    """Signed voxel indices (N, 3) int32 of points (N, 3) in metres."""
    return np.floor(np.asarray(points, np.float64) / resolution).astype(np.int32)


def in_range(index: np.ndarray) -> np.ndarray:
    """True where a voxel index fits OctoMap's 16-bit key space."""
    return ((index >= -KEY_OFFSET) & (index < KEY_OFFSET)).all(axis=-1)


def octomap_key(index: np.ndarray) -> np.ndarray:
    """OctoMap's unsigned keys (N, 3) uint16 of signed voxel indices."""
    return (np.asarray(index, np.int64) + KEY_OFFSET).astype(np.uint16)


def unpack_voxels(packed: np.ndarray) -> np.ndarray:
    """Inverse of ``pack_voxels``: signed voxel indices (N, 3) int32."""
    p = np.asarray(packed, np.int64)
    m = (1 << _VB) - 1
    out = np.stack([(p >> (2 * _VB)) & m, (p >> _VB) & m, p & m], axis=-1)
    return (out - (1 << (_VB - 1))).astype(np.int32)


def split(index: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(packed block key int64, local voxel number 0..511 int32) of signed voxel indices."""
    u = np.asarray(index, np.int64) + KEY_OFFSET
    b = u >> BLOCK_BITS
    lo = u & (BLOCK_EDGE - 1)
    block = (b[..., 0] << (2 * _BK)) | (b[..., 1] << _BK) | b[..., 2]
    local = (lo[..., 0] << (2 * BLOCK_BITS)) | (lo[..., 1] << BLOCK_BITS) | lo[..., 2]
    return block, local.astype(np.int32)


def pack_blocks(block_index: np.ndarray) -> np.ndarray:
    """Packed block keys of unsigned block indices (N, 3) (``(i + 32768) >> 3``)."""
    b = np.asarray(block_index, np.int64)
    return (b[..., 0] << (2 * _BK)) | (b[..., 1] << _BK) | b[..., 2]


def block_origin(block: np.ndarray) -> np.ndarray:
    """Signed voxel index (N, 3) int64 of the lowest corner voxel of packed blocks."""
    b = np.asarray(block, np.int64)
    m = (1 << _BK) - 1
    bi = np.stack([(b >> (2 * _BK)) & m, (b >> _BK) & m, b & m], axis=-1)
    return (bi << BLOCK_BITS) - KEY_OFFSET


def local_offsets() -> np.ndarray:
    """(512, 3) int64 offsets of each local voxel number inside its block."""
    n = np.arange(BLOCK_VOXELS)
    return np.stack([n >> (2 * BLOCK_BITS), (n >> BLOCK_BITS) & (BLOCK_EDGE - 1), n & (BLOCK_EDGE - 1)], axis=-1)


def join(block: np.ndarray, local: np.ndarray) -> np.ndarray:
    """Signed voxel indices (N, 3) int32 of (packed block, local number) pairs."""
    return (block_origin(block) + local_offsets()[np.asarray(local)]).astype(np.int32)
