"""The default, weight-free segmenter: the robot's own stem, then depth geometry, then colour.

Steps for one frame:

1. **Colour** (``colour.py``): foliage by ExG - ExR with a saturation gate, bark by a warm,
   not-green, moderately saturated hue, lamps by near-white pixels. Colour says *plant or not*
   and *bark or green*; it never vetoes a stem on its own where the geometry can judge.
2. **Occlusion edges.** Pixels beside a relative depth jump (where a stereo camera's flying
   pixels live) are left out of the geometry and take a neighbour's label at the end.
3. **The own stem** (``own_stem.py``): the camera mount (``common.robot_geometry``) puts the
   stem the robot stands on on a known image line entering the bottom edge; from there it is
   followed up the image as one tube (one radius at every depth, coasting behind occluders; its
   depth further up predicted from the inverse-depth trend of its rows, since a straight stem
   is a 3-D line; a string or tendril in front of it does not split a row). Its pixels are stem
   whatever their colour, with or without depth (without any, the mount gives the depth that
   turns its width into a radius).
4. **Features** (``features.py``): the plant pixels with depth are back-projected and, at a
   small (4 mm) and a middle (8 mm) ball radius, their curvature (centroid sag, 1/R on a stem
   of radius R, ~0 on a blade) and linearity are computed.
5. **Parts** (``regions.thickness_segments``): the plant is cut into organ-like parts of one
   colour class and near-constant local thickness (largest inscribed disk), so a stem, a
   petiole and a leaf blade fall into different parts. Each part gets medians of curvature,
   linearity, metric radius (thickness x depth / f) and depth, and its mean colour.
6. **Decision per part** (``stem_logodds``): continuity with the own stem (+8 log-odds for a
   part lying mostly on the tube, more than any colour term); cylinder evidence (curved at
   8 mm; or, when thinner than the ball, curved at 4 mm or linear at 8 mm), faded out for parts
   too narrow or too far for the stereo noise (``geometry_reliability``); a size term (the
   climbable 3.5-16.5 mm radius, judged on silhouette radius and 1/curvature together); a colour
   term (bark for, green weakly against, saturated browns such as soil and moss poles strongly
   against, thin green cylinders are petioles). Parts too small for a median fall back to colour.
7. **Supports** (``own_stem.supports_beside``): where the own stem is in view, a stem-like part
   not connected to it that runs parallel to it, beside its axis, in the other colour class
   (a bamboo stake by a green stem, a post, a string) is a support, not a stem; the parts are
   split by colour class first, so a stake touching the stem in the image is judged on its own.
8. **Output.** Stem parts are ``trunk``; other green parts ``leaves``; other bark-coloured
   parts (soil, a pole, a stake) ``wall``. Stem regions smaller than a short piece of the
   thinnest stem are dropped. Plant pixels without depth are labelled by colour alone (stem
   where on the own stem or in the dropped ring along a stem's silhouette; on the robot's own
   climb, beyond the range only where solid or bordering plant seen in range, not a wall's
   colour speckle), at a fixed lower confidence; lamps are ``light`` and every other surface
   ``wall``. Occlusion-edge pixels take the label of a neighbouring plant surface their depth
   lies on first, then of the most confident neighbour. Confidence is the class
   probability blended half-and-half with its region's mean, times the plant probability;
   pixels below ``min_confidence`` are left unlabelled (255).
"""

from __future__ import annotations

from typing import Optional

import cv2
import numpy as np

from services.semantics.segmenter import colour as col
from services.semantics.segmenter import regions
from services.semantics.segmenter.base import CameraIntrinsics, SegmentationResult, Segmenter, check_inputs
from services.semantics.segmenter.config import GeometricConfig
from services.semantics.segmenter.features import back_project, multiscale_features
from services.semantics.segmenter.own_stem import OwnStem, find_own_stem, supports_beside
from services.semantics.segmenter.vocabulary import LEAVES, NO_LABEL, TRUNK, VOCABULARY

LIGHT = VOCABULARY.index("light")
WALL = VOCABULARY.index("wall")
THICKNESS_RADII_PX = np.unique(np.round(1.2 ** np.arange(0, 26)))  # 1 px to ~110 px, 20 % steps


def _sigmoid(x: np.ndarray) -> np.ndarray:
    return 1.0 / (1.0 + np.exp(-np.clip(x, -30, 30)))


class GeometricSegmenter(Segmenter):
    """Colour indices for plant against background, multi-scale depth geometry for stem against leaf."""

    name = "geometric"

    def __init__(self, config: GeometricConfig | None = None) -> None:
        self.config = config or GeometricConfig()
        self.classes = VOCABULARY

    # -- cues ---------------------------------------------------------------------------------
    def colour_cues(self, rgb: Optional[np.ndarray], shape: tuple[int, int]):
        """(p_green, p_bark, saturation, light) per pixel; without RGB every pixel is plant of
        unknown colour."""
        c = self.config
        if rgb is None:
            half = np.full(shape, 0.5, np.float32)
            return half, half, np.zeros(shape, np.float32), np.zeros(shape, bool)
        ci = col.colour_indices(rgb)
        green = col.vegetation_score(ci, c.exgr_offset, c.min_saturation)
        bark = col.bark_score(ci, min_saturation=c.min_saturation)
        return green.astype(np.float32), bark.astype(np.float32), ci.saturation, col.light_mask(ci)

    def curvature(self, depth_m: np.ndarray, intrinsics: CameraIntrinsics, mask: np.ndarray):
        """Per-pixel curvature at the small and the middle radius [1/m] and linearity at the middle
        radius, as images (0 off ``mask``)."""
        c = self.config
        h, w = mask.shape
        small, middle, lin = (np.zeros((h, w), np.float32) for _ in range(3))
        pts = back_project(depth_m, intrinsics, mask)
        if len(pts) < 10:
            return small, middle, lin
        f_small, f_middle = multiscale_features(pts, (c.small_radius_m, c.middle_radius_m), c.voxel_fraction)
        small[mask], middle[mask], lin[mask] = f_small.curvature, f_middle.curvature, f_middle.linearity
        return small, middle, lin

    def thickness_px(self, plant: np.ndarray) -> np.ndarray:
        """Local half-thickness of the region in pixels (small holes closed first)."""
        closed = cv2.morphologyEx(plant.astype(np.uint8), cv2.MORPH_CLOSE, np.ones((5, 5), np.uint8)) > 0
        return np.where(plant, regions.local_thickness(closed, THICKNESS_RADII_PX), 0.0).astype(np.float32)

    def stem_logodds(self, k_small, k_middle, linearity, radius, width_px, green, bark, saturation,
                     reliability=1.0) -> np.ndarray:
        """Log-odds that a part is a climbable stem, from its geometry, size and colour.
        ``reliability`` (0-1) scales the geometric evidence (``geometry_reliability``)."""
        c = self.config
        # a cylinder: curved across at the middle radius; a thin one only at the small radius
        cyl = (k_middle - c.min_stem_curvature) / c.curvature_scale
        # a thin cylinder, narrower than the middle ball: curved at the small radius, or linear
        # (one long axis) at the middle one where the small ball has too few voxels for a
        # curvature; a round blob is neither. Narrow leaves and petioles are linear too, so
        # linearity counts only as far as the part is bark-coloured
        p_b = bark / np.maximum(bark + green, 1e-6)
        thin = np.maximum((k_small - 2.0 * c.min_stem_curvature) / c.curvature_scale,
                          p_b * (linearity - c.min_thin_linearity) / 0.1)
        cyl = np.clip(np.where(radius < c.middle_radius_m, np.maximum(cyl, thin), cyl), -c.max_geometry_logodds,
                      c.max_geometry_logodds)
        # geometry abstains where it cannot see a stem's curvature: parts a few pixels across
        # (too few voxels) and parts so far that the stereo noise exceeds a stem's sag
        cyl = cyl * np.clip((width_px - c.min_width_px) / c.min_width_px, 0.0, 1.0) * reliability
        # size: the robot climbs 3.5-16.5 mm radii. On a curved part "too thick" is judged on the
        # geometric mean of two independent estimates, the silhouette radius and 1/curvature
        k_max = np.maximum(k_middle, k_small)
        curved = k_max > 0.5 * c.min_stem_curvature
        r_size = np.where(curved, np.sqrt(np.maximum(radius, 0.0) / np.maximum(k_max, 1e-6)), radius)
        too_thick = np.maximum(0.0, r_size - c.max_stem_radius_m) / 0.0005
        too_thin = np.maximum(0.0, c.min_stem_radius_m - radius) / 0.0005
        size = -(too_thick + too_thin)
        # colour: grey-brown bark is stem-like, green leaf-like; saturated browns are soil, peat,
        # moss poles; thin green cylinders are petioles
        colour = np.where(p_b > 0.5, c.bark_weight * (2.0 * p_b - 1.0), c.green_weight * (2.0 * p_b - 1.0))
        peat = p_b * np.maximum(0.0, saturation - c.max_bark_saturation) / 0.005
        petiole = (1.0 - p_b) * np.maximum(0.0, c.min_green_stem_radius_m - radius) / 0.0005
        return np.clip(cyl + size + colour - peat - petiole, -12.0, 12.0)

    def geometry_reliability(self, depth_m: np.ndarray, fx: float) -> np.ndarray:
        """How far the curvature can be trusted at each depth (1 near, fading to 0 far).

        A stereo camera's depth noise is sigma_z = z^2 sigma_d / (f B); the geometry is trusted
        fully while sigma_z stays below ``max_depth_noise_m`` and not at all beyond twice that
        (for the D405 at 424x240: full trust to ~22 cm, none beyond ~31 cm)."""
        c = self.config
        sigma = c.depth_sigma_m(depth_m.astype(np.float64), float(fx))
        return np.clip(2.0 - sigma / c.max_depth_noise_m, 0.0, 1.0)

    def colour_logodds(self, green: np.ndarray, bark: np.ndarray, saturation: np.ndarray) -> np.ndarray:
        """Stem log-odds from colour alone, for pixels the geometry cannot judge (tiny parts, no
        depth). A pixel's saturation is noisier than a part's mean, so the peat rule is softer."""
        c = self.config
        p_b = bark / np.maximum(bark + green, 1e-6)
        return (c.bark_weight * (2.0 * p_b - 1.0)
                - p_b * np.maximum(0.0, saturation - c.max_bark_saturation) / 0.01)

    def parts(self, z: np.ndarray, intrinsics: CameraIntrinsics, core: np.ndarray, green: np.ndarray,
              bark: np.ndarray, saturation: np.ndarray) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """Cut ``core`` into organ-like parts and measure each: (labels, per-part features).

        Parts are of one colour class and near-constant local thickness
        (``regions.thickness_segments``). Features, one value per label (index 0 unused):
        ``pixels``, median ``k_small`` and ``k_middle`` curvature [1/m], median ``linearity`` at the
        middle radius, median ``radius`` [m] and
        half-width ``width_px`` [px],
        mean ``green`` and ``bark`` colour scores and HSV ``saturation``, median ``depth`` [m]."""
        k_small, k_middle, linearity = self.curvature(z, intrinsics, core)
        is_bark = bark > green
        tpx = self.thickness_px(core & is_bark) + self.thickness_px(core & ~is_bark)
        labels, n = regions.thickness_segments(core, is_bark, tpx)
        # a cylinder's silhouette is seen at the depth of its axis, R behind its front surface:
        # R = t z_front / (f - t). The occlusion-edge ring the geometry leaves out adds one pixel.
        t = np.where(core, tpx + 1.0, 0.0)
        radius = t * z / np.maximum(float(intrinsics.fx) - t, 1.0)
        feats = {
            "pixels": np.bincount(labels.reshape(-1), minlength=n).astype(np.float64),
            "k_small": regions.group_median(labels, k_small, n),
            "k_middle": regions.group_median(labels, k_middle, n),
            "linearity": regions.group_median(labels, linearity, n),
            "radius": regions.group_median(labels, radius, n),
            "width_px": regions.group_median(labels, t, n),
            "green": regions.group_mean(labels, green, n),
            "bark": regions.group_mean(labels, bark, n),
            "saturation": regions.group_mean(labels, saturation, n),
            "depth": regions.group_median(labels, z, n),
        }
        return labels, feats

    def stem_probability(self, z: np.ndarray, intrinsics: CameraIntrinsics, core: np.ndarray,
                         green: np.ndarray, bark: np.ndarray, saturation: np.ndarray,
                         own: Optional[np.ndarray] = None) -> tuple[np.ndarray, np.ndarray]:
        """Probability of stem per pixel of ``core``, decided per organ-like part: each part's
        median curvature, radius and mean colour give one log-odds for all its pixels, so a
        stem's silhouette pixels (whose balls are half empty) share the decision of its middle.
        Parts too small for a median fall back to the pixel's colour; the second image marks
        those pixels (their shape said nothing)."""
        c = self.config
        labels, f = self.parts(z, intrinsics, core, green, bark, saturation)
        part_logit = self.stem_logodds(f["k_small"], f["k_middle"], f["linearity"], f["radius"], f["width_px"],
                                       f["green"], f["bark"], f["saturation"],
                                       self.geometry_reliability(f["depth"], intrinsics.fx))
        colour_logit = self.colour_logodds(green, bark, regions.smooth_masked(saturation, core, 5))
        if own is not None and own.any():
            # continuity with the robot's own stem: a part lying mostly on it is that stem
            on = np.bincount(labels[own & core], minlength=len(f["pixels"])) / np.maximum(f["pixels"], 1.0)
            part_logit = part_logit + c.own_stem_logodds * (on > 0.5)
            colour_logit = np.where(own, colour_logit + c.own_stem_logodds, colour_logit)
        small = core & (f["pixels"][labels] < c.min_part_pixels)
        logit = np.where(small, colour_logit, part_logit[labels])
        return np.where(core, _sigmoid(logit), 0.0).astype(np.float32), small

    def own_stem(self, plant: np.ndarray, z: np.ndarray, usable: np.ndarray, intrinsics: CameraIntrinsics,
                 bark: Optional[np.ndarray] = None) -> OwnStem:
        """The robot's own stem in this image (``own_stem.find_own_stem``), from the mount."""
        return find_own_stem(plant, z, usable, intrinsics, self.config.own_stem, bark)

    @staticmethod
    def connected_to(mask: np.ndarray, seed: np.ndarray) -> np.ndarray:
        """The pixels of ``mask`` 8-connected to ``seed`` (occlusion-edge pixels are in neither,
        so surfaces at different depths never connect)."""
        n, lab = cv2.connectedComponents(mask.astype(np.uint8), connectivity=8)
        keep = np.zeros(n, bool)
        keep[np.unique(lab[seed & mask])] = True
        keep[0] = False
        return keep[lab]

    # -- the interface ------------------------------------------------------------------------
    def segment(self, rgb: Optional[np.ndarray], depth_m: Optional[np.ndarray],
                intrinsics: CameraIntrinsics) -> SegmentationResult:
        c = self.config
        h, w = check_inputs(rgb, depth_m, intrinsics)
        index = np.full((h, w), NO_LABEL, np.uint8)
        conf = np.zeros((h, w), np.float32)
        green, bark, saturation, light = self.colour_cues(rgb, (h, w))
        # without RGB every surface is plant of unknown colour and the geometry decides alone
        p_plant = np.maximum(green, bark) if rgb is not None else np.ones((h, w), np.float32)
        plant = (p_plant > 0.5) & ~light

        if depth_m is None:
            z = np.zeros((h, w), np.float32)
        else:
            z = np.nan_to_num(depth_m.astype(np.float32), nan=0.0, posinf=0.0, neginf=0.0)
        valid = (z >= c.min_depth_m) & (z <= c.max_depth_m)
        edges = regions.depth_edges(z, valid, c.depth_edge_ratio)
        core = plant & valid & ~edges
        own = self.own_stem(plant, z, valid & ~edges, intrinsics, (bark > green) if rgb is not None else None)
        if not own.found and rgb is not None and c.colour_class_window_px > 1:
            # bark or green judged over a small window: on a stem of an in-between colour (olive,
            # green turning brown) a pixel's class flickers, which cut the own stem's rows into
            # pieces too thin for a stem; colour must not veto the robot's own stem
            p_bark = bark / np.maximum(bark + green, 1e-6)
            bark_class = regions.smooth_masked(p_bark, plant, c.colour_class_window_px) > 0.5
            own = self.own_stem(plant, z, valid & ~edges, intrinsics, bark_class)

        p_stem, small = np.zeros((h, w), np.float32), np.zeros((h, w), bool)
        if core.any():
            p_stem, small = self.stem_probability(z, intrinsics, core, green, bark, saturation, own.mask)

        stem = core & ((p_stem > 0.5) | own.mask)
        # a part too small for its shape to be judged is stem only beside a stem whose shape was
        # judged: colour alone makes stems of a wall's speckle (a beige wall reads as bark)
        judged = stem & ~small
        stem = judged | (stem & regions.grow_within(judged, stem & small, c.max_colour_growth_px))
        p_stem = np.where(own.mask & core, np.maximum(p_stem, _sigmoid(np.float32(c.own_stem_logodds))), p_stem)
        support = np.zeros((h, w), bool)
        if own.found and c.own_stem_supports:
            support = supports_beside(stem, own, z, intrinsics, c.own_stem,
                                      (bark > green) if rgb is not None else None)
            stem &= ~support
        area = regions.pixel_area_m2(z, intrinsics.fx, intrinsics.fy)
        stem = regions.drop_small_regions(stem, area, c.min_stem_area_m2)
        not_stem = core & ~stem
        is_green = green >= bark
        leaf = not_stem & is_green
        other = not_stem & ~is_green
        p_region = regions.region_mean(stem, p_stem) + regions.region_mean(leaf | other, 1.0 - p_stem)
        p_pixel = np.where(stem, p_stem, 1.0 - p_stem)
        p_class = (0.5 * p_region + 0.5 * p_pixel) * p_plant
        index[stem], index[leaf], index[other] = TRUNK, LEAVES, WALL
        conf[core] = p_class[core]

        # plant pixels without usable depth: colour alone, and less sure of it
        rest = plant & ~valid
        if rgb is not None:
            colour_stem = self.colour_logodds(green, bark, regions.smooth_masked(saturation, plant, 5)) > 0
            if c.colour_stem_needs_depth and depth_m is not None:
                # without depth, colour says stem only where it continues a stem seen in depth
                # (or the own stem), or where the region is thin enough to be a stem beyond the
                # camera's range: a bark-coloured curtain or wall out there has no depth either,
                # and colour alone cannot tell it from bark, but it is wider than any stem
                continues = regions.grow_within(stem | own.mask, colour_stem & rest,
                                                c.max_colour_growth_px) & rest
                far_half_px = float(intrinsics.fx) * c.max_stem_radius_m / c.max_depth_m + 1.0
                # (judged on the region with its speckle closed: a wall whose colour sits on the
                # bark threshold is a sieve of single pixels, each of them "thin")
                far_stem = colour_stem & rest
                solid = cv2.morphologyEx(far_stem.astype(np.uint8), cv2.MORPH_CLOSE, np.ones((5, 5), np.uint8)) > 0
                far = far_stem & ~regions.wider_than(solid, far_half_px) & c.far_colour_stems
                if c.far_stem_min_fill > 0 and own.rows >= c.far_stem_min_tube_rows:
                    # on the robot's own climb (a long own-stem tube in view): a stem beyond the
                    # range is a solid thin line, the colour speckle of a wall or curtain out
                    # there a sieve; the dropouts along a branch's silhouette are a sieve too,
                    # but they border the branch's measured pixels, so those stay
                    beside = cv2.dilate(core.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
                    far = regions.dense(far, solid, c.far_stem_min_fill) | (far & beside)
                if c.far_stem_needs_stem and own.rows >= c.far_stem_min_tube_rows:
                    # a plant is one connected body: on the robot's own climb a stem beyond the
                    # range continues a stem seen in range (past its occlusion-edge ring)
                    seen = cv2.dilate((stem | own.mask).astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
                    far = self.connected_to(far | seen, seen) & far
                colour_stem = continues | far
            if support.any():
                # nor where it continues a support
                colour_stem &= ~self.connected_to(colour_stem & rest | support, support)
            colour_stem |= own.mask & rest          # the own stem where its depth is missing (too near)
            # the stereo camera drops pixels along a stem's silhouette: the undecided ring of
            # pixels without depth right beside a stem is that stem's edge
            ring = rest & (cv2.dilate((stem | own.mask).astype(np.uint8), np.ones((3, 3), np.uint8)) > 0)
            colour_stem |= ring
            index[rest] = np.where(colour_stem[rest], TRUNK, np.where(green[rest] >= bark[rest], LEAVES, WALL))
            conf[rest] = c.colour_only_confidence
        # background: lamps, and every other surface (with depth, or judged by its colour)
        index[light], conf[light] = LIGHT, 0.9
        bg = ~plant & ~light & (valid | (rgb is not None))
        index[bg], conf[bg] = WALL, 1.0 - p_plant[bg]
        # occlusion-edge plant pixels take the label of the surface they border
        holes = edges & plant
        index[holes], conf[holes] = NO_LABEL, 0.0
        plant_label = (index == TRUNK) | (index == LEAVES)
        # first by depth: an edge pixel takes the label of the neighbouring surface its depth lies on
        for _ in range(c.edge_fill_by_depth_px):   # a pixel a step: a thin stem's edge is reached from its middle
            index, conf = regions.fill_by_depth(index, conf, holes, z, ((index == TRUNK) | (index == LEAVES)) & valid,
                                                max_ratio=c.depth_edge_ratio)
        index, conf = regions.fill_from_neighbours(index, conf, holes, NO_LABEL, iterations=1, sources=plant_label)
        index, conf = regions.fill_from_neighbours(index, conf, holes, NO_LABEL, iterations=1)

        low = conf < c.min_confidence
        index[low], conf[low] = NO_LABEL, 0.0
        if c.min_trunk_area_m2 > 0:
            # the smallest piece of stem: pixels without depth count at the far end of the range
            # (as large as they can be), so only what is too small at any depth is dropped
            trunk = index == TRUNK
            area_any = regions.pixel_area_m2(np.where(valid, z, c.max_depth_m), intrinsics.fx, intrinsics.fy)
            tiny = trunk & ~regions.drop_small_regions(trunk, area_any, c.min_trunk_area_m2)
            index[tiny] = np.where(green[tiny] >= bark[tiny], LEAVES, WALL)
        return SegmentationResult(self.classes, index, conf.astype(np.float32))
