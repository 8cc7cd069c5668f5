"""Image-space steps around the 3-D features: occlusion edges, smoothing, connected regions.

All of it works on the pixel grid with OpenCV and numpy (no per-pixel Python loops).
"""

from __future__ import annotations

import cv2
import numpy as np


def depth_edges(depth_m: np.ndarray, valid: np.ndarray, ratio: float) -> np.ndarray:
    """Pixels next to a depth jump larger than ``ratio`` x depth (occlusion edges, where a stereo
    camera's flying pixels sit), or next to an invalid pixel."""
    z = np.where(valid, depth_m, 0.0).astype(np.float32)
    pad = np.pad(z, 1, mode="edge")
    vpad = np.pad(valid, 1, mode="constant", constant_values=False)
    edge = np.zeros(z.shape, bool)
    h, w = z.shape
    for dy, dx in ((0, 1), (1, 0), (1, 2), (2, 1)):
        nz = pad[dy:dy + h, dx:dx + w]
        nv = vpad[dy:dy + h, dx:dx + w]
        edge |= ~nv | (np.abs(nz - z) > ratio * np.maximum(z, 1e-6))
    return edge & valid


def smooth_masked(values: np.ndarray, weight: np.ndarray, ksize: int, empty: float = 0.5) -> np.ndarray:
    """Normalised box filter: the mean of ``values`` over the window's pixels with weight > 0.

    Pixels without any weighted neighbour come out as ``empty``."""
    w = weight.astype(np.float32)
    num = cv2.boxFilter(values.astype(np.float32) * w, -1, (ksize, ksize), normalize=False,
                        borderType=cv2.BORDER_CONSTANT)
    den = cv2.boxFilter(w, -1, (ksize, ksize), normalize=False, borderType=cv2.BORDER_CONSTANT)
    return np.where(den > 1e-6, num / np.maximum(den, 1e-6), empty).astype(np.float32)


def pixel_area_m2(depth_m: np.ndarray, fx: float, fy: float) -> np.ndarray:
    """Surface area each pixel covers at its depth, for a fronto-parallel surface [m^2]."""
    return (depth_m.astype(np.float64) ** 2) / (float(fx) * float(fy))


def drop_small_regions(mask: np.ndarray, area: np.ndarray, min_area: float) -> np.ndarray:
    """``mask`` without its 8-connected regions whose summed ``area`` is below ``min_area``."""
    n, lab = cv2.connectedComponents(mask.astype(np.uint8), connectivity=8)
    if n <= 1:
        return mask.copy()
    sums = np.bincount(lab.reshape(-1), weights=area.reshape(-1), minlength=n)
    keep = sums >= min_area
    keep[0] = False
    return keep[lab]


def region_mean(mask: np.ndarray, values: np.ndarray) -> np.ndarray:
    """Each pixel of ``mask`` gets the mean of ``values`` over its 8-connected region (0 elsewhere)."""
    n, lab = cv2.connectedComponents(mask.astype(np.uint8), connectivity=8)
    if n <= 1:
        return np.zeros(mask.shape, np.float32)
    cnt = np.bincount(lab.reshape(-1), minlength=n)
    s = np.bincount(lab.reshape(-1), weights=values.reshape(-1).astype(np.float64), minlength=n)
    mean = (s / np.maximum(cnt, 1)).astype(np.float32)
    return np.where(mask, mean[lab], 0.0).astype(np.float32)


def fill_from_neighbours(index: np.ndarray, conf: np.ndarray, holes: np.ndarray, none: int,
                         iterations: int = 2, sources: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Give each pixel of ``holes`` the label of an adjacent labelled pixel (the most confident),
    growing at most ``iterations`` pixels: edge pixels take the label of the surface they border.
    ``sources`` limits which labelled pixels may give their label (grown pixels join them)."""
    index, conf = index.copy(), conf.copy()
    kernel = np.ones((3, 3), np.uint8)
    src = (index != none) if sources is None else (sources & (index != none))
    for _ in range(iterations):
        todo = holes & (index == none)
        if not todo.any():
            break
        labelled = src.astype(np.float32)
        c = np.where(src, conf, -1.0).astype(np.float32)
        best_c = cv2.dilate(c, kernel)
        # the label that goes with the best confidence: dilate (conf, label) packed in one float
        packed = np.where(src, np.floor(conf * 1000.0) * 256.0 + index, -1.0).astype(np.float32)
        best = cv2.dilate(packed, kernel)
        take = todo & (cv2.dilate(labelled, kernel) > 0) & (best >= 0)
        index[take] = (best[take] % 256).astype(np.uint8)
        conf[take] = best_c[take]
        src = src | take
    return index, conf


def grow_within(seed: np.ndarray, allowed: np.ndarray, steps: int) -> np.ndarray:
    """The pixels of ``allowed`` reached from ``seed`` by at most ``steps`` 8-connected moves
    inside ``allowed`` (a geodesic dilation): a stem's dropout band or silhouette, but not the
    whole of a same-coloured wall that happens to touch it."""
    out = seed.copy()
    kernel = np.ones((3, 3), np.uint8)
    for _ in range(max(0, int(steps))):
        grown = (cv2.dilate(out.astype(np.uint8), kernel) > 0) & (allowed | out)
        if np.array_equal(grown, out):
            break
        out = grown
    return out


def local_thickness(mask: np.ndarray, radii_px: np.ndarray) -> np.ndarray:
    """Local half-thickness of ``mask`` in pixels: for each pixel, the largest radius in
    ``radii_px`` of a disk that lies inside the mask and covers the pixel (0 outside the mask).

    The opening by a disk of radius k is the set of pixels within k of a pixel at least k from
    the background, so each radius costs two distance transforms (no large kernels)."""
    m = mask.astype(np.uint8)
    dt = cv2.distanceTransform(m, cv2.DIST_L2, 5)
    out = np.zeros(mask.shape, np.float32)
    for k in np.sort(np.asarray(radii_px, np.float32)):
        centres = dt >= k
        if not centres.any():
            break
        d = cv2.distanceTransform((~centres).astype(np.uint8), cv2.DIST_L2, 5)
        out[(d <= k) & mask] = k
    return out


def wider_than(mask: np.ndarray, half_px: float) -> np.ndarray:
    """Pixels of ``mask`` covered by a disk of radius ``half_px`` that lies inside the mask (the
    opening by that disk): the parts of the region more than ``2 half_px`` across."""
    m = mask.astype(np.uint8)
    if not m.any():
        return np.zeros(mask.shape, bool)
    centres = cv2.distanceTransform(m, cv2.DIST_L2, 5) >= half_px
    if not centres.any():
        return np.zeros(mask.shape, bool)
    d = cv2.distanceTransform((~centres).astype(np.uint8), cv2.DIST_L2, 5)
    return (d <= half_px) & mask


def thickness_segments(mask: np.ndarray, kind: np.ndarray, thickness_px: np.ndarray,
                       bin_ratio: float = 1.3) -> tuple[np.ndarray, int]:
    """Split ``mask`` into parts of one ``kind`` (small ints) and near-constant local thickness.

    Local thickness is constant along a stem and jumps where a leaf or a petiole joins it, so
    8-connected components within one kind and one thickness bin (bins ``bin_ratio`` wide)
    are parts of one organ: a stem, a petiole, a leaf blade. A tapering stem may come out as a
    few consecutive parts, which is harmless. Returns (labels int32 with 0 off the mask, count + 1).
    """
    t = np.maximum(thickness_px, 1.0)
    b = np.floor(np.log(t) / np.log(bin_ratio)).astype(np.int32)
    key = np.where(mask, kind.astype(np.int32) * 256 + np.clip(b, 0, 255), -1)
    labels = np.zeros(mask.shape, np.int32)
    n = 1
    for k in np.unique(key[mask]):
        cnt, lab = cv2.connectedComponents((key == k).astype(np.uint8), connectivity=8)
        sel = lab > 0
        labels[sel] = lab[sel] + (n - 1)
        n += cnt - 1
    return labels, n


def group_median(labels: np.ndarray, values: np.ndarray, n: int) -> np.ndarray:
    """Median of ``values`` over each label 1..n-1 (index 0 and empty groups give 0)."""
    lab = labels.reshape(-1)
    sel = lab > 0
    lab, val = lab[sel], values.reshape(-1)[sel].astype(np.float64)
    out = np.zeros(n)
    if lab.size == 0:
        return out
    order = np.lexsort((val, lab))
    lab, val = lab[order], val[order]
    counts = np.bincount(lab, minlength=n)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    has = counts > 0
    lo = starts[has] + (counts[has] - 1) // 2
    hi = starts[has] + counts[has] // 2
    out[has] = 0.5 * (val[lo] + val[hi])
    return out


def group_mean(labels: np.ndarray, values: np.ndarray, n: int) -> np.ndarray:
    """Mean of ``values`` over each label 1..n-1 (0 for index 0 and empty groups)."""
    lab = labels.reshape(-1)
    cnt = np.bincount(lab, minlength=n)
    s = np.bincount(lab, weights=values.reshape(-1).astype(np.float64), minlength=n)
    out = s / np.maximum(cnt, 1)
    out[0] = 0.0
    return out


def fill_by_depth(index: np.ndarray, conf: np.ndarray, holes: np.ndarray, z: np.ndarray, sources: np.ndarray,
                  radius: int = 1, max_ratio: float = 0.03) -> tuple[np.ndarray, np.ndarray]:
    """Give each pixel of ``holes`` that has a depth the label of the most confident ``sources``
    pixel within ``radius`` whose depth agrees with its own (within ``max_ratio`` x depth): a
    pixel belongs to a surface its depth lies on. Beside a depth jump the most confident
    neighbour may be the other surface (a stem's label spread onto the stake behind it)."""
    index, conf = index.copy(), conf.copy()
    h, w = index.shape
    todo = holes & (z > 0)
    if not todo.any():
        return index, conf
    best = np.full((h, w), -1.0, np.float32)
    lab = np.full((h, w), 255, np.uint8)
    zp = np.pad(np.where(sources, z, np.nan).astype(np.float32), radius, constant_values=np.nan)
    ip = np.pad(index, radius)
    cp = np.pad(conf, radius)
    tol = max_ratio * z
    for dy in range(-radius, radius + 1):
        for dx in range(-radius, radius + 1):
            if dy == 0 and dx == 0:
                continue
            sl = (slice(radius + dy, radius + dy + h), slice(radius + dx, radius + dx + w))
            better = todo & (np.abs(zp[sl] - z) <= tol) & (cp[sl] > best)   # NaN: no source there
            best[better], lab[better] = cp[sl][better], ip[sl][better]
    take = todo & (best >= 0)
    index[take], conf[take] = lab[take], best[take]
    return index, conf



def dense(mask: np.ndarray, closed: np.ndarray, min_fill: float) -> np.ndarray:
    """The pixels of ``mask`` in those 8-connected regions of ``closed`` (``mask`` with its
    small gaps closed) that ``mask`` fills to at least ``min_fill``: a thin stem beyond the
    range is a solid line, the speckle of a wall whose colour sits on a threshold a sieve."""
    n, lab = cv2.connectedComponents(closed.astype(np.uint8), connectivity=8)
    if n <= 1:
        return np.zeros(mask.shape, bool)
    total = np.bincount(lab.reshape(-1), minlength=n).astype(np.float64)
    filled = np.bincount(lab.reshape(-1), weights=(mask & closed).reshape(-1).astype(np.float64), minlength=n)
    keep = filled >= min_fill * np.maximum(total, 1.0)
    keep[0] = False
    return keep[lab] & mask
