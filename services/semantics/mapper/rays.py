"""What one depth scan says about each voxel: hit (with a class), passed through (free), or nothing.

Every valid depth pixel is a ray from the camera centre to its endpoint. The endpoint voxel gets
a hit of the pixel's map class (or nothing, for a pixel with no confident label); every voxel the
ray passes through before it gets a pass-through. As in OctoMap's ``insertPointCloud`` each voxel
gets at most one observation per scan, and a voxel that holds an endpoint is never also freed by
the same scan (occupied wins; this keeps thin surfaces seen at grazing angles).

The traversal is evaluated per voxel instead of per ray step (a gather, as projective TSDF
integrators do): a voxel is passed through when a valid ray inside its image footprint reaches
beyond the voxel centre (where pixels are sparser than voxels, the nearest pixel's ray must also
cross the voxel). The footprint test reads a stack of max-filtered depth images, one per window
radius (steps of 1.33x-1.5x), so it is one vectorised test per voxel instead of ~10 ray steps per
voxel per ray. Candidates are found hierarchically: the 8^3 blocks of the frustum's bounding box,
then their octants, are classified out / full / mixed with conservative bounds on their image
rectangle and depth range (a min-filtered stack gives "every ray in the rectangle goes beyond"),
and only mixed 2^3 cubes are tested voxel by voxel; the hierarchy never changes the answer
(``tests/mapper/test_mapper_octree.py``). The agreement with OctoMap's 3D-DDA ray casting on the
same scans is tested in ``tests/mapper/test_mapper_octomap.py``.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass

import cv2
import numpy as np

from services.semantics.mapper import octree_keys as K
from services.semantics.mapper import compiled as kernels
from services.semantics.mapper.config import OctreeConfig
from services.semantics.mapper.logodds import FREE, NONE

# window radii of the max/min-filtered depth stacks [px]: steps of 1.5x and 1.33x, so a voxel's
# window is at most ~1.4x wider than its footprint
RADII = (0, 1, 2, 3, 4, 6, 8, 12, 16, 24, 32, 48, 64, 96, 128)
_Z_EPS = 1e-4


class ScanError(ValueError):
    """A scan's arrays do not fit together (shapes, intrinsics, pose)."""


@dataclass
class Scan:
    """One depth image with its pose and per-pixel map classes.

    ``depth`` (H, W) metres (0 or non-finite = invalid). ``classes`` (H, W) integer map class per
    pixel, -1 where there is no confident label; ``None`` makes every endpoint a hit of class 0
    (a purely geometric scan, the binary configuration compared with OctoMap).
    """

    depth: np.ndarray
    fx: float
    fy: float
    cx: float
    cy: float
    T_world_camera: np.ndarray
    classes: np.ndarray | None = None
    seq: int = -1
    sigma_per_m2: float = 0.0
    """Depth noise model ``sigma_z = sigma_per_m2 * z^2`` [1/m] (stereo: ``sigma_d / (f B)``). > 0
    weights each hit by the chance that its surface lies in the hit voxel (``chord_weight``;
    ``hit_weight`` with ``OctreeConfig.hit_chord`` off) and lets
    ``OctreeConfig.free_sigma_k`` stop free space short of the noise band; 0: every hit is certain."""
    views: np.ndarray | None = None
    """(H, W) independent measurements each depth averages (the temporal filter's count; None or
    0: one): a pixel's noise is ``sigma_per_m2 * z^2 / sqrt(views)``."""

    def __post_init__(self) -> None:
        d = np.asarray(self.depth)
        if d.ndim != 2 or d.size == 0:
            raise ScanError(f"depth must be a non-empty HxW image, got shape {d.shape}")
        if not (self.fx > 0 and self.fy > 0):
            raise ScanError("fx and fy must be > 0")
        T = np.asarray(self.T_world_camera, np.float64)
        if T.shape != (4, 4) or not np.isfinite(T).all():
            raise ScanError("T_world_camera must be a finite 4x4 matrix")
        R = T[:3, :3]
        if not np.allclose(R.T @ R, np.eye(3), atol=1e-4):
            raise ScanError("T_world_camera's rotation is not orthonormal")
        self.T_world_camera = T
        if not (np.isfinite(self.sigma_per_m2) and self.sigma_per_m2 >= 0):
            raise ScanError(f"sigma_per_m2 must be finite and >= 0, got {self.sigma_per_m2}")
        if self.classes is not None and np.asarray(self.classes).shape != d.shape:
            raise ScanError(f"classes {np.asarray(self.classes).shape} and depth {d.shape} differ")
        if self.views is not None and np.asarray(self.views).shape != d.shape:
            raise ScanError(f"views {np.asarray(self.views).shape} and depth {d.shape} differ")


@dataclass
class FrameUpdate:
    """The observation of each voxel in the touched blocks of one scan.

    ``blocks`` (B,) sorted packed block keys; ``obs`` (B, 512) int8 per voxel: a hit code
    ``class + K * level`` >= 0 (class 0..K-1, ``level`` the weight step: the hit's weight is
    ``level_weight(level)``, level 0 a certain hit), ``FREE`` (-1, pass-through) or
    ``NONE`` (-2, not observed).
    """

    blocks: np.ndarray
    obs: np.ndarray
    rays: int = 0
    hits: int = 0
    origin: np.ndarray | None = None

    @property
    def observed(self) -> int:
        return int((self.obs != NONE).sum())


def weight_levels(nclasses: int) -> int:
    """Steps of the hit weight that fit the int8 hit codes next to the classes (16 for <= 7)."""
    return max(1, min(16, 127 // max(1, nclasses)))


def hit_weight(z: np.ndarray, sigma_per_m2: float, resolution: float, views: np.ndarray | None = None) -> np.ndarray:
    """The chance that a surface measured at depth ``z`` lies within the half voxel around the
    measurement along the ray, ``erf(res / (2 sqrt(2) sigma_z))``: 1 for a sharp sensor, about
    ``res / (sqrt(2 pi) sigma_z)`` where the noise spans several voxels. ``views``: measurements
    averaged into each depth (``sigma_z / sqrt(views)``)."""
    from scipy.special import erf

    if sigma_per_m2 <= 0:
        return np.ones(np.shape(z))
    sig = sigma_per_m2 * np.square(np.asarray(z, np.float64))
    if views is not None:
        sig = sig / np.sqrt(np.maximum(np.asarray(views, np.float64), 1.0))
    return erf(resolution / (2.0 * np.sqrt(2.0) * np.maximum(sig, 1e-12)))


def chord_weight(cam: np.ndarray, R: np.ndarray, t: np.ndarray, idx: np.ndarray, sigma_per_m2: float,
                 resolution: float, views: np.ndarray | None = None) -> np.ndarray:
    """The chance that the surface a ray measured lies on the ray's own chord through the hit
    voxel: ``Phi((s1 - s) / sigma_s) - Phi((s0 - s) / sigma_s)``, ``s`` the endpoint's range along
    the ray, ``[s0, s1]`` where the ray enters and leaves voxel ``idx``, ``sigma_s`` the depth noise
    along the ray. An endpoint just inside a voxel face is as likely the neighbour's surface.
    ``cam`` (N, 3) endpoints in the camera frame, ``R``, ``t`` the camera pose."""
    from scipy.special import ndtr

    n = len(cam)
    if sigma_per_m2 <= 0 or n == 0:
        return np.ones(n)
    rng = np.linalg.norm(cam, axis=1)
    d = (cam / rng[:, None]) @ R.T  # unit ray directions in the world
    lo = idx.astype(np.float64) * resolution - t
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / d
        a, b = lo * inv, (lo + resolution) * inv
    a = np.where(np.isfinite(a), a, -np.inf)
    b = np.where(np.isfinite(b), b, np.inf)
    s0 = np.minimum(a, b).max(axis=1)
    s1 = np.maximum(a, b).min(axis=1)
    sig = sigma_per_m2 * np.square(cam[:, 2]) * (rng / cam[:, 2])
    if views is not None:
        sig = sig / np.sqrt(np.maximum(np.asarray(views, np.float64), 1.0))
    sig = np.maximum(sig, 1e-12)
    return np.clip(ndtr((s1 - rng) / sig) - ndtr((s0 - rng) / sig), 0.0, 1.0)


def level_weight(level: np.ndarray | int) -> np.ndarray:
    """The weight of a hit's step: ``2^(-level / 3)`` (steps of 26 %, 1 down to 1/32), so rounding a
    far hit's small weight up to its step inflates it by at most 26 %, as it does a near one's."""
    return np.exp2(-np.asarray(level, np.float64) / 3.0)


def hit_levels(w: np.ndarray, nclasses: int) -> np.ndarray:
    """Weight step of each hit (0: weight 1); rounded towards more weight, the last step at least."""
    n = weight_levels(nclasses)
    lv = np.floor(-3.0 * np.log2(np.maximum(np.asarray(w, np.float64), 1e-12)) + 1e-9)
    return np.clip(lv, 0, n - 1).astype(np.int16)


def _level_table() -> np.ndarray:
    """Window level for each value of a positive float32's top 10 bits (exponent e and the
    first mantissa bit b): the smallest radius in ``RADII`` that is >= r, for r in
    [2^e, 1.5 * 2^e) (b = 0) or [1.5 * 2^e, 2^(e+1)) (b = 1)."""
    code = np.arange(512)
    e = (code >> 1) - 127
    b = code & 1
    lv = np.where(e >= 1, 2 * e + 1 + b, e + 2)
    return np.clip(lv, 0, len(RADII) - 1).astype(np.intp)


_LEVELS = _level_table()


def quarter_levels() -> np.ndarray:
    """``_level_of`` tabulated on quarter pixels (r in [q/4, (q+1)/4), q < 1024; beyond, the last
    level): every bin of ``_level_table`` above 1/4 px starts on a multiple of 1/4 (1/4, 1/2, 1,
    2, 3, 4, 6, ...) and all below share level 0, so ``table[int(4 r)]`` is the same level
    without reading the float's bits (what the compiled kernels cannot do cheaply)."""
    q = (np.arange(1024, dtype=np.float32) + np.float32(0.5)) / np.float32(4.0)
    return _level_of(q).astype(np.int64)


_CHUNK = 1 << 16  # voxels per vectorised pass of the per-voxel test (fits the L2 cache)


def _level_of(r: np.ndarray) -> np.ndarray:
    """Index into ``RADII`` of the smallest window radius >= r (r > 0 pixels, float32), read
    off the float's bits with one table lookup."""
    return _LEVELS[(np.asarray(r, np.float32).view(np.int32) >> 22) & 511]


_QUARTER = quarter_levels()  # the compiled kernels' window levels


_STACKS = threading.local()  # per thread: (image shape, (max, min) buffers) of the last reused call


def depth_stacks(dfree: np.ndarray, reuse: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """(max, min) stacks (len(RADII), H, W) float32: the largest and smallest free depth within
    each window radius around each pixel (invalid pixels count as depth 0).

    ``reuse``: fill the buffers of the previous call of this image size instead of new ones (two
    stacks are 2 x 15 images: at 640x480 36 MB, which would be page-faulted in afresh for every
    scan, per thread); the previous result is then overwritten, so only a caller that is done with
    it may ask."""
    shape = (len(RADII),) + dfree.shape
    last = getattr(_STACKS, "last", None) if reuse else None
    if last is not None and last[0] == dfree.shape:
        mx, mn = last[1]
    else:
        mx, mn = np.empty(shape, np.float32), np.empty(shape, np.float32)
        if reuse:
            _STACKS.last = (dfree.shape, (mx, mn))
    mx[0] = dfree
    mn[0] = dfree
    prev_r = 0
    for i, r in enumerate(RADII[1:], start=1):
        # growing the previous image by the difference in radius gives the new radius
        k = _growth_kernel(r - prev_r)
        cv2.dilate(mx[i - 1], k, dst=mx[i])
        cv2.erode(mn[i - 1], k, dst=mn[i])
        prev_r = r
    return mx, mn


def _growth_kernel(d: int) -> np.ndarray:
    """The kernel that grows a window of radius ``a >= d`` to ``a + d``: the square for one pixel,
    beyond it only the 3x3 taps ``{-d, 0, d}^2`` (the three windows of radius ``a`` they centre
    tile the new one, since ``d <= a``), so each step costs 9 reads a pixel, not ``(2d + 1)^2``;
    the maximum is the same, bit for bit (``tests/mapper/test_mapper_octree.py``)."""
    if d <= 1:
        return np.ones((2 * d + 1,) * 2, np.uint8)
    k = np.zeros((2 * d + 1,) * 2, np.uint8)
    k[np.ix_([0, d, 2 * d], [0, d, 2 * d])] = 1
    return k


class _Frame:
    """Per-scan constants of the pass-through test."""

    def __init__(self, scan: Scan, cfg: OctreeConfig, dfree: np.ndarray) -> None:
        self.res = float(cfg.resolution)
        T = scan.T_world_camera
        self.R, self.t = T[:3, :3], T[:3, 3]
        self.H, self.W = dfree.shape
        self.fx, self.fy, self.cx, self.cy = float(scan.fx), float(scan.fy), float(scan.cx), float(scan.cy)
        margin = np.float32(cfg.free_margin * self.res)
        mx, mn = depth_stacks(dfree, reuse=True)  # compute_update is done with them when it returns
        # with the margin taken off, "a ray reaches past depth z" is one comparison
        self.mx, self.mn = (mx - margin, mn - margin) if margin else (mx, mn)
        self.flat_mx = self.mx.reshape(-1)
        self.c_half = np.float32(0.5 * self.res * max(self.fx, self.fy) * cfg.footprint_scale)
        self.zmax = float(dfree.max())
        self.radii = np.asarray(RADII, np.float32)
        self.level_offset = (_LEVELS * (self.H * self.W)).astype(np.int32)  # start of each level
        self.quarter_offset = _QUARTER * (self.H * self.W)  # the same, by quarter pixels (compiled)

    def classify(self, px: np.ndarray, py: np.ndarray, pz: np.ndarray,
                 half_edge: float) -> tuple[np.ndarray, np.ndarray]:
        """``_classify`` in cache-sized chunks."""
        if len(pz) <= _CHUNK:
            return self._classify(px, py, pz, half_edge)
        out = np.empty(len(pz), bool)
        full = np.empty(len(pz), bool)
        for s in range(0, len(pz), _CHUNK):
            sl = slice(s, s + _CHUNK)
            out[sl], full[sl] = self._classify(px[sl], py[sl], pz[sl], half_edge)
        return out, full

    def _classify(self, px: np.ndarray, py: np.ndarray, pz: np.ndarray,
                  half_edge: float) -> tuple[np.ndarray, np.ndarray]:
        """(out, full) masks of cubes with centres (px, py, pz) [m, camera frame, float32].

        out: no voxel inside can pass the per-voxel test; full: every voxel inside passes it.
        Neither: the cube must be split. Both bounds are conservative, so splitting a cube
        down to its voxels gives exactly the per-voxel test's answer.
        """
        W, H = self.W, self.H
        f32 = np.float32
        ex, ey, ez = (half_edge * np.abs(self.R).sum(axis=0)).astype(f32)  # rotated cube's half extents
        zn = pz - ez
        zf = pz + ez
        ok = zn > _Z_EPS  # in front of the image plane (a straddling cube is split)
        izn = np.divide(f32(1), zn, where=ok, out=np.ones_like(zn))
        izf = np.divide(f32(1), zf, where=ok, out=np.ones_like(zf))
        x0 = px - ex
        x1 = px + ex
        y0 = py - ey
        y1 = py + ey
        u0 = np.minimum(x0 * izn, x0 * izf) * f32(self.fx) + f32(self.cx)
        u1 = np.maximum(x1 * izn, x1 * izf) * f32(self.fx) + f32(self.cx)
        v0 = np.minimum(y0 * izn, y0 * izf) * f32(self.fy) + f32(self.cy)
        v1 = np.maximum(y1 * izn, y1 * izf) * f32(self.fy) + f32(self.cy)
        off_image = (u1 < -0.5) | (u0 > W - 0.5) | (v1 < -0.5) | (v0 > H - 0.5) | (zn >= self.zmax)
        uc = np.clip((u0 + u1) * f32(0.5) + f32(0.5), 0, W - 1).astype(np.intp)
        vc = np.clip((v0 + v1) * f32(0.5) + f32(0.5), 0, H - 1).astype(np.intp)
        half = np.maximum(u1 - u0, v1 - v0) * f32(0.5) + f32(1.0)
        # out: no pixel within the rectangle grown by the widest voxel window reaches zn
        rwin = self.radii[_level_of(izn * self.c_half)]
        r_out = half + rwin
        reach = self.mx[_level_of(r_out), vc, uc] > zn
        out = (zf <= _Z_EPS) | (ok & (off_image | ((r_out <= RADII[-1]) & ~reach)))
        # full: the rectangle lies in the image and every pixel in it reaches past zf
        inside = (u0 >= -0.5) & (u1 < W - 0.5) & (v0 >= -0.5) & (v1 < H - 0.5) & (half <= RADII[-1])
        dense = izf * self.c_half >= 0.5  # every voxel covers a pixel centre (see voxels_free)
        full = ok & ~out & inside & dense & (self.mn[_level_of(half), vc, uc] > zf)
        return out, full

    def voxels_free(self, xs: np.ndarray, ys: np.ndarray, zc: np.ndarray) -> np.ndarray:
        """The per-voxel test for voxel centres (xs, ys, zc) in the pixel-scaled camera frame
        (x * fx, y * fy, z), 1-D float32 arrays: a valid ray within the voxel's image footprint
        reaches past it. Runs in cache-sized chunks."""
        out = np.empty(len(zc), bool)
        step = _CHUNK
        for s in range(0, len(zc), step):
            out[s:s + step] = self._voxels_free(xs[s:s + step], ys[s:s + step], zc[s:s + step])
        return out

    def _voxels_free(self, xs: np.ndarray, ys: np.ndarray, zc: np.ndarray,
                     dz: np.float32 = np.float32(0)) -> np.ndarray:
        """``dz``: the coarse free-space mode's node test, whose ray must reach past the node's
        farthest leaf centre, ``dz`` beyond its centre (0: the voxel's centre)."""
        f32 = np.float32
        front = zc > _Z_EPS
        iz = np.maximum(zc, f32(_Z_EPS))
        np.reciprocal(iz, out=iz)
        # +0.5 makes truncation round to the nearest pixel; +1 keeps the values that truncate
        # towards zero (u in -1.5..-0.5) off pixel 0
        u = xs * iz
        u += f32(self.cx + 1.5)
        v = ys * iz
        v += f32(self.cy + 1.5)
        ui = u.astype(np.int32)
        vi = v.astype(np.int32)
        half = iz * self.c_half  # half the voxel's projected edge [px]
        inside = front
        if len(half) and half.min() < 0.5:
            # where pixels are sparser than voxels, the nearest pixel's ray must cross the
            # voxel (within half an edge of its centre), as a traversed ray would
            u -= ui
            u -= f32(0.5)
            v -= vi
            v -= f32(0.5)
            inside &= (np.abs(u) <= half) & (np.abs(v) <= half)
        ui -= 1
        vi -= 1
        inside &= (ui.view(np.uint32) < self.W) & (vi.view(np.uint32) < self.H)
        np.clip(ui, 0, self.W - 1, out=ui)
        np.clip(vi, 0, self.H - 1, out=vi)
        vi *= self.W
        vi += ui
        vi += self.level_offset[(half.view(np.int32) >> 22) & 511]  # window level times H*W
        free = self.flat_mx[vi] > (zc + dz if dz else zc)
        free &= inside
        return free


def compute_update(scan: Scan, cfg: OctreeConfig, skip=None) -> FrameUpdate:
    """Turn one scan into per-voxel observations (no map access, no I/O).

    ``skip(blocks) -> bool mask``, if given, names blocks whose pass-throughs cannot change
    anything (the tree's clamped-free pruned blocks); they are not tested unless they hold an
    endpoint, and their voxels are reported as not observed.
    """
    res = float(cfg.resolution)
    depth = np.asarray(scan.depth, np.float32)
    valid = np.isfinite(depth) & (depth > cfg.min_range)
    reach = depth
    if scan.sigma_per_m2 > 0 and cfg.free_sigma_k > 0:  # free space ends before the noise band
        reach = depth - np.float32(cfg.free_sigma_k * scan.sigma_per_m2) * np.square(depth)
    dfree = np.where(valid, np.clip(reach, 0, np.float32(cfg.max_range)), np.float32(0)).astype(np.float32)
    hitpix = valid & (depth <= cfg.max_range)
    T = scan.T_world_camera
    R, t = T[:3, :3], T[:3, 3]
    nvalid = int(valid.sum())
    empty = FrameUpdate(np.empty(0, np.int64), np.empty((0, K.BLOCK_VOXELS), np.int8), nvalid, 0, t.copy())
    if nvalid == 0:
        return empty

    # -- endpoints: one voxel per valid pixel with depth <= max_range -------------------------
    # (the world point in float64, as OctoMap keys a float point with a double 1/resolution:
    # a surface lying on a voxel boundary falls on the same side in both)
    vv, uu = np.nonzero(hitpix)
    z = depth[vv, uu].astype(np.float64)
    xc = (uu - scan.cx) * (z / scan.fx)
    yc = (vv - scan.cy) * (z / scan.fy)
    eidx = np.empty((3, len(z)), np.int32)  # axis-major: every per-axis pass below is contiguous
    for i in range(3):
        eidx[i] = np.floor((xc * R[i, 0] + yc * R[i, 1] + z * R[i, 2] + t[i]) / res)
    # the key space is +-98 m at 3 mm: test the rows only when the extremes leave it
    ok = None if (len(z) == 0 or (int(eidx.min()) >= -K.KEY_OFFSET and int(eidx.max()) < K.KEY_OFFSET)) \
        else K.in_range(eidx.T)
    ecls = np.zeros(len(vv), np.int16) if scan.classes is None else np.asarray(scan.classes)[vv, uu].astype(np.int16)
    views = None if scan.views is None else np.asarray(scan.views)[vv, uu]
    if scan.sigma_per_m2 <= 0:
        elev = np.zeros(len(z), np.int16)
    elif cfg.hit_chord:
        cam = np.stack([xc, yc, z], 1)
        elev = hit_levels(chord_weight(cam, R, t, eidx.T, scan.sigma_per_m2, res, views), len(cfg.classes))
    else:
        elev = hit_levels(hit_weight(z, scan.sigma_per_m2, res, views), len(cfg.classes))
    if ok is not None and not ok.all():
        eidx, ecls, elev = eidx[:, ok], ecls[ok], elev[ok]
    eu = eidx.astype(np.int64) + K.KEY_OFFSET
    lo3 = eu & (K.BLOCK_EDGE - 1)
    elocal = (lo3[0] << (2 * K.BLOCK_BITS)) | (lo3[1] << K.BLOCK_BITS) | lo3[2]

    # -- blocks of the frustum's bounding box, classified out / full / mixed ------------------
    fr = _Frame(scan, cfg, dfree)
    bkeys, bstate, base, blo, dims = _frustum_blocks(fr)
    # endpoints lie inside the box: mark their blocks (a block with an endpoint always counts);
    # the box's blocks are in lexicographic order, so an endpoint's row is its block's place in it
    bi = (eu >> K.BLOCK_BITS) - np.asarray(blo).reshape(3, 1)
    erow = (bi[0] * dims[1] + bi[1]) * dims[2] + bi[2]
    if bi.shape[1] and any(int(bi[i].min()) < 0 or int(bi[i].max()) >= dims[i] for i in range(3)):
        # only by rounding at the box's edge: drop those few endpoints
        inbox = ((bi >= 0) & (bi < np.asarray(dims).reshape(3, 1))).all(axis=0)
        erow, elocal, ecls, elev = erow[inbox], elocal[inbox], ecls[inbox], elev[inbox]
    has_end = np.zeros(len(bkeys), bool)
    has_end[erow] = True
    if skip is not None and len(bkeys):
        bstate[np.asarray(skip(bkeys), bool) & ~has_end] = _OUT
    keep = (bstate != _OUT) | has_end
    if not keep.any():
        return empty
    blocks = bkeys[keep]
    remap = np.cumsum(keep) - 1  # row in ``blocks`` of each kept box block
    obs = np.full((len(blocks), K.BLOCK_VOXELS), NONE, np.int8)
    st = bstate[keep]
    obs[st == _FULL] = FREE
    m = st == _MIXED
    if cfg.free_level > 0 or (cfg.compiled and kernels.available()):
        _mixed_nodes(fr, obs, np.nonzero(m)[0], base[keep][m], 1 << cfg.free_level, cfg.compiled)
    else:
        _refine(fr, obs, np.nonzero(m)[0], base[keep][m], LEAF_EDGE)

    # -- endpoints win over pass-throughs; labelled endpoints vote for their voxel's class ----
    eflat = remap[erow] * K.BLOCK_VOXELS + elocal
    o = obs.reshape(-1)
    o[eflat] = NONE
    lab = ecls >= 0
    nhit = 0
    if lab.any():
        ncls = len(cfg.classes)
        if int(ecls[lab].max()) >= ncls:
            raise ScanError(f"class index {int(ecls[lab].max())} beyond the {ncls} map classes")
        if cfg.compiled and kernels.available():
            nhit = kernels.vote_endpoints(o, eflat[lab], ecls[lab], elev[lab], ncls)
            return FrameUpdate(blocks, obs, nvalid, nhit, t.copy())
        code = eflat[lab] * ncls + ecls[lab]
        code = code.astype(np.int32) if len(o) * ncls < 2**31 else code
        uc, inv, cnt = np.unique(code, return_inverse=True, return_counts=True)  # (voxel, class) pairs, sorted
        vox, cls = uc // ncls, uc % ncls
        # each pair's best-placed hit (its lowest weight step: the least noisy endpoint)
        lev = np.full(len(uc), np.iinfo(np.int16).max, np.int16)
        np.minimum.at(lev, inv.reshape(-1), elev[lab])
        # the most frequent class of each voxel; ties go to the lower class index
        order = np.lexsort((cls, -cnt, vox))
        first = np.ones(len(order), bool)
        first[1:] = vox[order][1:] != vox[order][:-1]
        win = order[first]
        o[vox[win]] = (cls[win] + ncls * lev[win]).astype(np.int8)
        nhit = len(win)
    return FrameUpdate(blocks, obs, nvalid, nhit, t.copy())


_OUT, _FULL, _MIXED = 0, 1, 2
LEAF_EDGE = 2  # cubes of this edge are tested voxel by voxel


def _frustum_blocks(fr: _Frame) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Sorted packed keys, states and camera-frame corners [m] of the blocks in the frustum's
    bounding box (the frustum cut at the scan's largest free depth), with the box's lowest block
    index and its size in blocks per axis (the keys run through it in lexicographic order)."""
    res, R, t, W, H = fr.res, fr.R, fr.t, fr.W, fr.H
    e3 = (np.empty(0, np.int64), np.empty(0, np.int8), np.empty((0, 3)), np.zeros(3, np.int64), np.zeros(3, np.int64))
    if fr.zmax <= 0:
        return e3
    us = np.array([-0.5, W - 0.5, -0.5, W - 0.5])
    vs = np.array([-0.5, -0.5, H - 0.5, H - 0.5])
    corners = np.stack([(us - fr.cx) / fr.fx * fr.zmax, (vs - fr.cy) / fr.fy * fr.zmax, np.full(4, fr.zmax)], 1)
    pts = np.vstack([corners @ R.T + t, t[None]])
    lo = np.clip(np.floor(pts.min(0) / res).astype(np.int64) - 1, -K.KEY_OFFSET, K.KEY_OFFSET - 1)
    hi = np.clip(np.floor(pts.max(0) / res).astype(np.int64) + 1, -K.KEY_OFFSET, K.KEY_OFFSET - 1)
    blo = (lo + K.KEY_OFFSET) >> K.BLOCK_BITS
    bhi = (hi + K.KEY_OFFSET) >> K.BLOCK_BITS
    axes = [np.arange(a, b + 1) for a, b in zip(blo, bhi)]
    bi = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)  # lexicographic = sorted keys
    corner_w = ((bi << K.BLOCK_BITS) - K.KEY_OFFSET) * res
    base = (corner_w - t) @ R  # block corner in the camera frame
    half = 0.5 * K.BLOCK_EDGE * res
    centre = (base + np.full(3, half) @ R).astype(np.float32)
    out, full = fr.classify(centre[:, 0].copy(), centre[:, 1].copy(), centre[:, 2].copy(), half)
    state = np.where(out, _OUT, np.where(full, _FULL, _MIXED)).astype(np.int8)
    return K.pack_blocks(bi), state, base, blo, bhi - blo + 1


def _pack(c: np.ndarray) -> np.ndarray:
    return (c[..., 0] << (2 * K.BLOCK_BITS)) | (c[..., 1] << K.BLOCK_BITS) | c[..., 2]


def _grid(n: int) -> np.ndarray:
    return np.stack(np.meshgrid(*(np.arange(n),) * 3, indexing="ij"), -1).reshape(-1, 3)


def _refine(fr: _Frame, obs: np.ndarray, rows: np.ndarray, base: np.ndarray, leaf_edge: int = 2) -> None:
    """Split mixed blocks into octants down to ``leaf_edge`` cubes, then test their voxels.

    A node is ``node = i * 512 + local`` (i: its block's position in ``rows``/``base``, local:
    the local number of its corner voxel) with its corner position in the camera frame;
    children are the parent plus fixed offsets (broadcasting, no gathers). The voxels are
    always tested in 2^3 groups, centred as (block corner + group corner) + voxel offset, so
    the floats, and the answer, do not depend on how deep the split went.
    """
    res, R = fr.res, fr.R
    f32 = np.float32
    nv = K.BLOCK_VOXELS
    o = obs.reshape(-1)
    rows = np.asarray(rows, np.int64)
    b = np.asarray(base, np.float64).reshape(-1, 3)
    node = np.arange(len(rows), dtype=np.int64) * nv
    cx, cy, cz = (b[:, i].astype(f32) for i in range(3))
    edge = K.BLOCK_EDGE

    def write(n: np.ndarray) -> None:
        o[rows[n >> (3 * K.BLOCK_BITS)] * nv + (n & (nv - 1))] = FREE

    while len(node) and edge > leaf_edge:
        edge //= 2
        g = _grid(2) * edge  # the 8 octants' corners, in voxels
        kid_off = ((g * res) @ R).astype(f32)
        node = (node[:, None] + _pack(g)[None, :]).reshape(-1)
        cx = (cx[:, None] + kid_off[None, :, 0]).reshape(-1)
        cy = (cy[:, None] + kid_off[None, :, 1]).reshape(-1)
        cz = (cz[:, None] + kid_off[None, :, 2]).reshape(-1)
        h = (np.full(3, 0.5 * edge * res) @ R).astype(f32)  # corner -> centre
        out, full = fr.classify(cx + h[0], cy + h[1], cz + h[2], 0.5 * edge * res)
        if full.any():
            write((node[full][:, None] + _pack(_grid(edge))[None, :]).reshape(-1))
        m = ~out & ~full
        node = node[m]
        if edge > leaf_edge:
            cx, cy, cz = cx[m], cy[m], cz[m]
    if len(node) == 0:
        return
    if edge > 2:  # split the rest into 2^3 groups without testing them
        node = (node[:, None] + _pack(_grid(edge // 2) * 2)[None, :]).reshape(-1)
    # group corners from the block corner and a table over the 512 local numbers
    bi, loc = node >> (3 * K.BLOCK_BITS), node & (nv - 1)
    scale = np.array([fr.fx, fr.fy, 1.0])
    corner = ((K.local_offsets() * res) @ R * scale).astype(f32)
    bs = (b * scale).astype(f32)
    gx = bs[bi, 0] + corner[loc, 0]
    gy = bs[bi, 1] + corner[loc, 1]
    gz = bs[bi, 2] + corner[loc, 2]
    g8 = _grid(2)
    voff = (((g8 + 0.5) * res) @ R * scale).astype(f32)  # voxel centres in a 2^3 group
    xs = (gx[:, None] + voff[None, :, 0]).reshape(-1)
    ys = (gy[:, None] + voff[None, :, 1]).reshape(-1)
    zs = (gz[:, None] + voff[None, :, 2]).reshape(-1)
    free = fr.voxels_free(xs, ys, zs).reshape(-1, 8)
    hit = np.nonzero(free)
    write(node[hit[0]] + _pack(g8)[hit[1]])


def _node_tables(fr: _Frame, node: int) -> tuple[np.ndarray, np.ndarray, np.float32, np.float32]:
    """Per node of ``node^3`` voxels in a block: its centre offset from the block corner in the
    pixel-scaled camera frame as (group corner, offset in the group) float32 (nodes, 3, 2), as
    ``_refine`` sums a voxel centre; its leaves' local numbers (nodes, node^3); half a voxel's
    edge times the focal (the footprint tested); and the depth from the node's centre to its
    farthest leaf centre."""
    res, R = fr.res, fr.R
    scale = np.array([fr.fx, fr.fy, 1.0])
    if node == 1:
        # the very expressions of ``_refine``, indexed per voxel, so every float is the same
        loc = K.local_offsets()
        corner = ((loc * res) @ R * scale).astype(np.float32)[_pack(loc & ~1)]
        voff = (((_grid(2) + 0.5) * res) @ R * scale).astype(np.float32)[(loc & 1) @ np.array([4, 2, 1])]
        members = np.arange(K.BLOCK_VOXELS, dtype=np.int32)[:, None]
        dz = np.float32(0)
    else:
        g = _grid(K.BLOCK_EDGE // node) * node
        corner = ((g * res) @ R * scale).astype(np.float32)
        voff = np.broadcast_to(((np.full(3, 0.5 * node) * res) @ R * scale).astype(np.float32), corner.shape)
        members = (_pack(g)[:, None] + _pack(_grid(node))[None, :]).astype(np.int32)
        dz = np.float32(0.5 * (node - 1) * res * np.abs(R[:, 2]).sum())
    vcentre = np.ascontiguousarray(np.stack([corner, voff], -1))
    return vcentre, members, np.float32(fr.c_half), dz


def _mixed_nodes(fr: _Frame, obs: np.ndarray, rows: np.ndarray, base: np.ndarray, node: int,
                 compiled: bool = True) -> None:
    """The per-voxel test (``node`` 1) or the coarse node test over every node of the mixed
    blocks ``rows``: compiled where numba is installed, else vectorised in chunks. A coarse node
    is tested once, at its centre's pixel with one voxel's footprint, and freed whole when a ray
    there reaches past its farthest leaf centre: free space does not reach behind a surface
    further than the exact test's (the exact mode's occupied voxels stay, >= 98 % measured)."""
    if len(rows) == 0:
        return
    vcentre, members, c_half, dz = _node_tables(fr, node)
    scale = np.array([fr.fx, fr.fy, 1.0])
    bs = np.ascontiguousarray((np.asarray(base, np.float64).reshape(-1, 3) * scale).astype(np.float32))
    rows = np.asarray(rows, np.int64)
    if compiled and kernels.available():
        kernels.mixed_free(obs, rows, bs, vcentre, members, fr.flat_mx, fr.quarter_offset, fr.W, fr.H,
                                  np.float32(fr.cx + 1.5), np.float32(fr.cy + 1.5), c_half, dz, np.int8(FREE))
        return
    nn = len(vcentre)
    per_chunk = max(1, _CHUNK // nn)
    for s in range(0, len(rows), per_chunk):
        r, b = rows[s:s + per_chunk], bs[s:s + per_chunk]
        xs = ((b[:, None, 0] + vcentre[None, :, 0, 0]) + vcentre[None, :, 0, 1]).reshape(-1)
        ys = ((b[:, None, 1] + vcentre[None, :, 1, 0]) + vcentre[None, :, 1, 1]).reshape(-1)
        zs = ((b[:, None, 2] + vcentre[None, :, 2, 0]) + vcentre[None, :, 2, 1]).reshape(-1)
        free = fr._voxels_free(xs, ys, zs, dz).reshape(len(r), nn)
        bi, ni = np.nonzero(free)
        obs[r[bi][:, None], members[ni]] = FREE
