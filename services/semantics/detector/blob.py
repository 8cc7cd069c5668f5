"""The weight-free pest detector: blobs on the plant whose colour or relief stands out of the
surface round them and whose size in millimetres fits a pest kind.

Why it carries over from the simulator to a camera: a pest is a small patch whose colour differs
from the surface round it (white whiteflies, black or pale-green aphids, yellow-and-black
beetles), or, for a leaf-green caterpillar, a tube standing out of the leaf by its own thickness;
and its size in metres is its size in pixels times depth over focal length, which no renderer
changes. So:

1. the surroundings' colour per pixel is a median over a window a few pest-widths wide, of the
   surfaces in depth range only (pixels out of range take the colour of the nearest one in
   range first: else a leaf before a far wall is one big contrast blob that swallows its
   pests), and a pixel in range is a colour candidate where its CIE L*a*b* colour differs from
   it by ``min_delta_e``; the surface's depth is a grey closing of the depth over the same
   window, and a pixel is a relief candidate where it stands out of it by more than the stereo
   noise;
2. each connected blob is sized by its extent along and across its principal axis at the
   surface depth round it, and must lie inside one surface: its ring (round a slender blob, a
   band of about two widths) is valid depth of small spread and one colour (leaf edges and the
   boundary of a dark and a light surface fail); a blob touching the image border has no
   measurable size and is dropped (the next view sees it whole);
3. its colour family (white, black, yellow, green; any other colour is no pest: a bamboo stake's
   grain, a brown spot) and its size and elongation pick the class whose size range (issue 25:
   aphid 1-3 mm, whitefly 1-2 mm, beetle 5-7 mm, caterpillar 10-60 mm, about a seventh as thick)
   it fits, widened by one pixel's worth at that depth; a green blob taller than an aphid colony
   or as slender as a caterpillar is a caterpillar or nothing; a relief blob is a caterpillar
   only if it is green and as high as it is wide, as a tube on a leaf is;
4. a colony-kind blob longer than a body must be roundish, as a clump of bodies is; blobs on a
   caterpillar are patches of its skin, not aphids; blobs of a colony kind (aphids, whiteflies)
   within ``colony_link_mm`` are one detection.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from common.messages import PEST_CLASSES
from services.semantics.detector.base import Detector, PestDetection, check_inputs
from services.semantics.detector.config import BlobConfig

COLONY_KINDS = ("aphid", "whitefly")  # kinds that come in groups of small bodies


@dataclass(frozen=True)
class Blob:
    """One connected candidate, measured."""

    kind: str
    box: tuple[int, int, int, int]
    centre_px: tuple[float, float]
    depth_m: float
    length_m: float
    confidence: float
    pixels: tuple[np.ndarray, np.ndarray] | None = None  # (ys, xs) of its pixels (what a caterpillar covers)


@dataclass(frozen=True)
class Measure:
    """A blob's pixels and sizes at the depth of the surface round it."""

    box: tuple[int, int, int, int]
    ys: np.ndarray
    xs: np.ndarray
    depth_m: float
    length_mm: float
    width_mm: float
    slack_mm: float
    ring: tuple[np.ndarray, np.ndarray] | None = None  # (ys, xs) of the valid surface round it


def extent_px(xs: np.ndarray, ys: np.ndarray) -> tuple[float, float]:
    """(length, width) of a pixel set in pixels: its extent along and across its principal axis,
    plus one pixel. Unlike second moments this is exact for any outline (a caterpillar is a
    tube, closer to a rectangle than to an ellipse, whose 4-sigma length is 15 % too long)."""
    if len(xs) < 2:
        return 1.0, 1.0
    pts = np.stack([xs, ys], 1).astype(float)
    pts -= pts.mean(0)
    _, vec = np.linalg.eigh(pts.T @ pts)
    along, across = pts @ vec[:, 1], pts @ vec[:, 0]
    return float(np.ptp(along)) + 1.0, float(np.ptp(across)) + 1.0


def _lab(rgb: np.ndarray) -> np.ndarray:
    import cv2

    return cv2.cvtColor(rgb.astype(np.float32) * np.float32(1 / 255), cv2.COLOR_RGB2Lab)


class BlobDetector(Detector):
    """Colour contrast and relief + metric size; see the module docstring."""

    name = "blob"
    classes = tuple(PEST_CLASSES)

    def __init__(self, config: BlobConfig | None = None) -> None:
        self.config = config or BlobConfig()
        self.config.validate()

    # -- the surroundings --------------------------------------------------------------------
    def window_px(self, fx: float, shape: tuple[int, int]) -> int:
        """The surroundings' window: ``background_mm`` on a surface at ``near_m``, odd, inside the image."""
        c = self.config
        w = int(round(fx * c.background_mm / 1000 / c.near_m)) | 1
        largest = min(shape) // 2 * 2 - 1
        return int(max(5, min(w, largest)))

    def contrast(self, rgb: np.ndarray, fx: float, valid: np.ndarray | None = None
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(Delta E from the surroundings, L*a*b* image, surroundings' L*a*b*). With ``valid``
        (depth in range) the surroundings are those of the surfaces in range only: every pixel
        out of range takes the colour of the nearest one in range before the median, so a leaf in
        front of a far wall is not one big contrast blob that swallows the pests on it."""
        import cv2

        src = np.ascontiguousarray(rgb)
        if valid is not None and valid.any() and not valid.all():
            _, lab_idx = cv2.distanceTransformWithLabels((~valid).astype(np.uint8), cv2.DIST_L2, 3,
                                                         labelType=cv2.DIST_LABEL_PIXEL)
            lut = np.zeros(int(lab_idx.max()) + 1, np.int64)
            lut[lab_idx[valid]] = np.flatnonzero(valid)
            src = src.reshape(-1, 3)[lut[lab_idx]].reshape(src.shape)
        bg = cv2.medianBlur(src, self.window_px(fx, rgb.shape[:2]))
        lab, lab_bg = _lab(rgb), _lab(bg)
        return np.linalg.norm(lab - lab_bg, axis=2), lab, lab_bg

    def relief(self, z: np.ndarray, valid: np.ndarray, fx: float) -> np.ndarray:
        """How far each pixel stands out of the surface [m]: a grey closing (max, then min) of
        the depth over the window fills every valley narrower than it, i.e. every body nearer
        than the surface round it. Invalid pixels count as 0 (they never make a bump)."""
        import cv2

        w = self.window_px(fx, z.shape) // 2 | 1  # half the colour window: wider than any body
        zz = np.where(valid, z, 0).astype(np.float32)
        kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (w, w))
        closed = cv2.morphologyEx(zz, cv2.MORPH_CLOSE, kernel)
        return np.where(valid, closed - zz, 0.0)

    def family(self, lab_px: np.ndarray, bg_l: float) -> str:
        """white | black | yellow | green | other, from a blob's L*a*b* pixels and its surroundings' L*."""
        c = self.config
        L, a, b = (float(x) for x in lab_px.mean(0))
        chroma = math.hypot(a, b)
        if chroma <= c.grey_max_chroma and L >= bg_l + c.min_lightness_step:
            return "white"
        if chroma <= c.grey_max_chroma and L <= bg_l - c.min_lightness_step:
            return "black"
        hue = np.degrees(np.arctan2(lab_px[:, 2], lab_px[:, 1]))
        yellow = (hue >= c.yellow_hue_deg[0]) & (hue <= c.yellow_hue_deg[1]) & \
            (np.hypot(lab_px[:, 1], lab_px[:, 2]) >= c.yellow_min_chroma)
        if yellow.mean() >= c.yellow_min_share:
            return "yellow"
        if c.green_hue_deg[0] <= math.degrees(math.atan2(b, a)) <= c.green_hue_deg[1] and chroma >= c.green_min_chroma:
            return "green"
        return "other"

    def _fit(self, kind: str, length_mm: float, slack_mm: float, group: bool) -> float:
        """1 inside the kind's body range, 0.7 up to its group extent (colonies), else 0."""
        s = self.config.size(kind)
        lo, hi = s.body_mm[0] - slack_mm, s.body_mm[1] + slack_mm
        if length_mm < lo:
            return 0.0
        if length_mm <= hi:
            return 1.0
        return 0.7 if group and length_mm <= s.group_mm + slack_mm else 0.0

    def classify(self, family: str, length_mm: float, slack_mm: float) -> tuple[str, float] | None:
        """(class, size fit in 0-1) of a colour blob, or None when its size fits no kind of its colour."""
        if family == "white":
            options = [("whitefly", self._fit("whitefly", length_mm, slack_mm, True))]
        elif family == "black":
            options = [("aphid", self._fit("aphid", length_mm, slack_mm, True))]
        elif family == "yellow":
            options = [("beetle", self._fit("beetle", length_mm, slack_mm, False)),
                       ("aphid", self._fit("aphid", length_mm, slack_mm, False))]
        elif family == "green":
            options = [("aphid", self._fit("aphid", length_mm, slack_mm, True))]
        elif family == "caterpillar":  # green, and tall or slender (see ``colour_blobs``)
            options = [("caterpillar", self._fit("caterpillar", length_mm, slack_mm, False))]
        else:
            return None
        best = max(options, key=lambda o: o[1])
        return best if best[1] > 0 else None

    # -- measuring ---------------------------------------------------------------------------
    def measure(self, comp: np.ndarray, i: int, stats_i, z: np.ndarray, valid: np.ndarray, fx: float,
                extra_mm: float = 0.0) -> Measure | None:
        """Size a component at the depth of the surface round it; None if it is not inside one
        surface, or if it touches the image border (a cut blob has no measurable size: the next
        view sees it whole)."""
        import cv2

        c = self.config
        H, W = comp.shape
        x, y, w, h, _ = (int(v) for v in stats_i)
        if x == 0 or y == 0 or x + w == W or y + h == H:
            return None
        ys, xs = np.nonzero(comp[y:y + h, x:x + w] == i)
        length_px, width_px = extent_px(xs, ys)
        # the surface round it: a band about half its size wide, but for a slender body about its
        # width (a caterpillar on a stem: the stem is beside it, the room half a length away)
        slender = length_px > c.ring_widths * width_px
        m = max(2, int(math.ceil(c.ring_widths * width_px / 2)) if slender else max(w, h) // 2)
        y0, y1, x0, x1 = max(0, y - m), min(H, y + h + m), max(0, x - m), min(W, x + w + m)
        sub_big = comp[y0:y1, x0:x1] == i
        ring = ~sub_big
        if slender:
            ring &= cv2.dilate(sub_big.astype(np.uint8), np.ones((2 * m + 1, 2 * m + 1), np.uint8)).astype(bool)
        ring_valid = valid[y0:y1, x0:x1] & ring
        if ring.sum() == 0 or ring_valid.sum() < c.ring_min_valid * ring.sum():
            return None  # not surrounded by one surface in range: an edge, a gap, the room
        zr = z[y0:y1, x0:x1][ring_valid]
        zs = float(np.median(zr))
        m_per_px = zs / fx
        size_mm = max(w, h) * m_per_px * 1000
        lo, hi = np.percentile(zr, [10, 90])
        if (hi - lo) * 1000 > c.ring_max_spread_mm + size_mm + extra_mm:
            return None  # the ring spans a depth step: two surfaces
        ry, rx = np.nonzero(ring_valid)
        return Measure((x, y, x + w, y + h), ys + y, xs + x, zs, length_px * m_per_px * 1000,
                       width_px * m_per_px * 1000, c.size_slack_px * m_per_px * 1000, (ry + y0, rx + x0))

    def colour_blobs(self, rgb: np.ndarray, z: np.ndarray, valid: np.ndarray, k,
                     bump: np.ndarray | None = None) -> list[Blob]:
        import cv2

        c = self.config
        if bump is None:
            bump = self.relief(z, valid, k.fx)
        cat = c.size("caterpillar")
        de, lab, lab_bg = self.contrast(rgb, k.fx, valid)
        mask = ((de > c.min_delta_e) & valid).astype(np.uint8)
        n, comp, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
        out = []
        for i in range(1, n):
            if stats[i][4] < c.min_pixels:
                continue
            ms = self.measure(comp, i, stats[i], z, valid, k.fx)
            if ms is None:
                continue
            pix = (ms.ys, ms.xs)
            ring_lab = lab[ms.ring]
            if np.mean(np.linalg.norm(ring_lab - np.median(ring_lab, 0), axis=1) <= c.min_delta_e) < c.ring_min_uniform:
                continue  # the ring is two colours: a blob along the edge between two surfaces
            own = valid[pix]
            if own.mean() < 0.5 or abs(float(np.median(z[pix][own])) - ms.depth_m) * 1000 > \
                    ms.length_mm + c.ring_max_spread_mm:
                continue  # its own depth is not the surface's: not on it
            fam = self.family(lab[pix], float(lab_bg[pix][:, 0].mean()))
            if fam == "green":  # an aphid colony lies flat; a caterpillar is thick or slender
                sigma = c.depth_sigma_m(ms.depth_m, k.fx)
                tall = float(np.percentile(bump[pix], 90)) > max(c.aphid_max_height_mm / 1000, c.bump_noise_sigmas * sigma)
                if tall or ms.length_mm >= cat.min_elongation * max(ms.width_mm, 1e-6):
                    fam = "caterpillar"
            got = self.classify(fam, ms.length_mm, ms.slack_mm)
            if got is None:
                continue
            kind, size_fit = got
            if kind in COLONY_KINDS and ms.length_mm > c.size(kind).body_mm[1] + ms.slack_mm and \
                    ms.length_mm > c.clump_max_elongation * max(ms.width_mm, ms.slack_mm):
                continue  # longer than a body and slender: a surface's edge or a stripe, not a clump of bodies
            margin = float(de[pix].mean()) / c.min_delta_e - 1.0
            conf = size_fit * (1.0 - 0.5 * math.exp(-2.0 * margin))
            out.append(Blob(kind, ms.box, (float(ms.xs.mean()), float(ms.ys.mean())), ms.depth_m,
                            ms.length_mm / 1000, conf, (ms.ys, ms.xs)))
        return out

    def relief_blobs(self, z: np.ndarray, valid: np.ndarray, k, bump: np.ndarray | None = None,
                     lab: np.ndarray | None = None) -> list[Blob]:
        """Caterpillars: bodies as high above the surface as they are wide, 10-60 mm long, and
        (given the L*a*b* image) green: a stem or a leaf edge standing out of the depth is not."""
        import cv2

        c = self.config
        if bump is None:
            bump = self.relief(z, valid, k.fx)
        sigma = c.depth_sigma_m(z, k.fx)
        mask = ((bump > np.maximum(c.bump_min_mm / 1000, c.bump_noise_sigmas * sigma)) & valid).astype(np.uint8)
        n, comp, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
        size = c.size("caterpillar")
        out = []
        for i in range(1, n):
            if stats[i][4] < max(c.min_pixels, 6):
                continue
            ms = self.measure(comp, i, stats[i], z, valid, k.fx, extra_mm=size.body_mm[1] * size.min_elongation)
            if ms is None:
                continue
            height_mm = float(np.percentile(bump[ms.ys, ms.xs], 90)) * 1000
            fit = self._fit("caterpillar", ms.length_mm, ms.slack_mm, False)
            elong = ms.length_mm / max(ms.width_mm, 1e-6)
            lo, hi = c.bump_height_per_width
            ratio = height_mm / max(ms.width_mm, 1e-6)
            if fit == 0 or elong < size.min_elongation or not lo <= ratio <= hi:
                continue
            if lab is not None and self.family(lab[ms.ys, ms.xs], float("nan")) != "green":
                continue
            conf = min(1.0, 0.5 + 0.1 * elong) * fit
            out.append(Blob("caterpillar", ms.box, (float(ms.xs.mean()), float(ms.ys.mean())), ms.depth_m,
                            ms.length_mm / 1000, conf, (ms.ys, ms.xs)))
        return out

    def blobs(self, rgb: np.ndarray, depth_m: np.ndarray | None, k) -> list[Blob]:
        """Every candidate blob that fits a pest kind (before colonies are merged)."""
        c = self.config
        z = np.asarray(depth_m, np.float32) if depth_m is not None else np.zeros(rgb.shape[:2], np.float32)
        valid = (z >= c.min_depth_m) & (z <= c.max_depth_m)
        bump = self.relief(z, valid, k.fx)
        found = self.colour_blobs(rgb, z, valid, k, bump) + self.relief_blobs(z, valid, k, bump, _lab(rgb))
        return self.without_caterpillar_parts(found, z.shape)

    def without_caterpillar_parts(self, blobs: list[Blob], shape: tuple[int, int]) -> list[Blob]:
        """One caterpillar is one detection: of blobs that overlap a caterpillar (its pixels grown
        by ``part_margin_px``), only the most confident caterpillar stays; a small blob on it
        is a patch of its skin, not an aphid."""
        import cv2

        cats = sorted((b for b in blobs if b.kind == "caterpillar"), key=lambda b: -b.confidence)
        if not cats:
            return blobs
        kept: list[Blob] = []
        covered = np.zeros(shape, np.uint8)
        for b in cats:
            if covered[b.pixels].mean() < 0.5:
                kept.append(b)
                covered[b.pixels] = 1
        r = 2 * self.config.part_margin_px + 1
        covered = cv2.dilate(covered, np.ones((r, r), np.uint8)).astype(bool)
        return kept + [b for b in blobs if b.kind != "caterpillar" and covered[b.pixels].mean() < 0.5]

    def colonies(self, blobs: list[Blob], k) -> list[PestDetection]:
        """Blobs of a colony kind within ``colony_link_mm`` of each other (on the surface) as one."""
        c = self.config
        parent = list(range(len(blobs)))

        def root(i: int) -> int:
            while parent[i] != i:
                parent[i] = parent[parent[i]]
                i = parent[i]
            return i

        for i, a in enumerate(blobs):
            if a.kind not in COLONY_KINDS:
                continue
            for j in range(i + 1, len(blobs)):
                b = blobs[j]
                if b.kind != a.kind:
                    continue
                zm = 0.5 * (a.depth_m + b.depth_m)
                gap_px = math.hypot(a.centre_px[0] - b.centre_px[0], a.centre_px[1] - b.centre_px[1])
                if gap_px * zm / k.fx * 1000 <= c.colony_link_mm and abs(a.depth_m - b.depth_m) < 0.02:
                    parent[root(j)] = root(i)
        groups: dict[int, list[Blob]] = {}
        for i, b in enumerate(blobs):
            groups.setdefault(root(i), []).append(b)
        out = []
        for g in groups.values():
            x0, y0 = min(b.box[0] for b in g), min(b.box[1] for b in g)
            x1, y1 = max(b.box[2] for b in g), max(b.box[3] for b in g)
            z = float(np.median([b.depth_m for b in g]))
            conf = 1.0 - float(np.prod([1.0 - b.confidence for b in g]))
            size = max(max(b.length_m for b in g), math.hypot(x1 - x0, y1 - y0) * z / k.fx)
            if conf >= c.min_confidence:
                out.append(PestDetection(g[0].kind, (float(x0), float(y0), float(x1), float(y1)),
                                         min(conf, 0.999), z, size))
        return out

    def detect(self, rgb, depth_m, intrinsics) -> list[PestDetection]:
        check_inputs(rgb, depth_m, intrinsics)
        return self.colonies(self.blobs(np.asarray(rgb), depth_m, intrinsics), intrinsics)
