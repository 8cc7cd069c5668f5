"""Surface materials: albedo, procedural texture and gloss of each kind of surface.

Textures are evaluated per pixel from the hit's texture coordinates (metres on the surface), so
a stem's bark keeps its scale whatever the distance. Periodic noise tiles come from a seeded
power-law spectrum: cheap, tileable and different per scene seed.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Material:
    rgb: tuple[float, float, float]  # linear albedo 0..1
    texture: str = "noise"  # noise | bark | rings | leaf | fabric | stripes | plain
    scale: tuple[float, float] = (0.02, 0.02)  # texture tile size (u, v) in metres
    contrast: float = 0.25  # texture amplitude (relative)
    tint: float = 0.12  # per-organ colour variation (relative, applied per triangle tint)
    specular: float = 0.0  # Blinn-Phong weight
    shininess: float = 20.0
    emissive: float = 0.0  # > 0: the surface is a light, this is its radiance (0..1+)
    segment_class: str = ""  # the paper's CLIP vocabulary name for this surface


MATERIALS: dict[str, Material] = {
    # stems (traversable)
    "bark_dracaena": Material((0.55, 0.45, 0.32), "rings", (0.03, 0.012), 0.35, 0.08, 0.05, 10, segment_class="trunk"),
    "bark_olea": Material((0.52, 0.44, 0.33), "bark", (0.02, 0.05), 0.35, 0.10, 0.05, 10, segment_class="trunk"),
    "stem_monstera": Material((0.16, 0.30, 0.12), "bark", (0.03, 0.08), 0.18, 0.08, 0.15, 25, segment_class="trunk"),
    "bark_ficus": Material((0.40, 0.34, 0.27), "bark", (0.02, 0.04), 0.30, 0.10, 0.05, 10, segment_class="trunk"),
    # wood-filled PLA: a white print is grey like the lab walls, and no colour cue could tell it
    # from them (the paper does not say which filament its bench used)
    "pla": Material((0.58, 0.44, 0.30), "noise", (0.01, 0.01), 0.04, 0.02, 0.25, 30, segment_class="trunk"),
    # leaves and petioles (obstacles)
    "leaf_dracaena": Material((0.16, 0.36, 0.10), "leaf", (0.02, 0.02), 0.25, 0.20, 0.25, 30, segment_class="leaves"),
    "leaf_olive": Material((0.30, 0.38, 0.22), "leaf", (0.01, 0.01), 0.15, 0.25, 0.15, 20, segment_class="leaves"),
    "leaf_monstera": Material((0.08, 0.26, 0.07), "leaf", (0.05, 0.05), 0.18, 0.15, 0.45, 40, segment_class="leaves"),
    "leaf_ficus": Material((0.12, 0.30, 0.07), "leaf", (0.04, 0.04), 0.25, 0.15, 0.45, 40, segment_class="leaves"),
    "petiole_monstera": Material((0.17, 0.32, 0.12), "bark", (0.03, 0.08), 0.15, 0.10, 0.2, 25, segment_class="leaves"),
    "petiole_ficus": Material((0.25, 0.35, 0.15), "noise", (0.02, 0.02), 0.15, 0.10, 0.1, 20, segment_class="leaves"),
    # other
    "pot_black": Material((0.05, 0.05, 0.05), "noise", (0.05, 0.05), 0.2, 0.0, 0.35, 30),
    "pot_white": Material((0.80, 0.79, 0.76), "noise", (0.05, 0.05), 0.06, 0.0, 0.3, 30),
    "pot_grey": Material((0.45, 0.46, 0.47), "noise", (0.05, 0.05), 0.1, 0.0, 0.2, 30),
    "soil": Material((0.20, 0.14, 0.09), "noise", (0.015, 0.015), 0.6, 0.0),
    "stake": Material((0.45, 0.62, 0.25), "plain", contrast=0.0, specular=0.3),
    "moss": Material((0.30, 0.24, 0.14), "noise", (0.01, 0.01), 0.6, 0.0),
    "bench_base": Material((0.2, 0.35, 0.7), "plain", contrast=0.0, specular=0.2),
    "wall": Material((0.72, 0.72, 0.70), "noise", (0.3, 0.3), 0.05, 0.0, segment_class="wall"),
    "curtain": Material((0.16, 0.16, 0.18), "fabric", (0.05, 0.6), 0.35, 0.0, 0.1, 8, segment_class="curtain"),
    "grate": Material((0.30, 0.31, 0.33), "plain", contrast=0.0, specular=0.4, shininess=15, segment_class="grate"),
    "floor": Material((0.42, 0.40, 0.37), "noise", (0.2, 0.2), 0.15, 0.0),
    "light": Material((1.0, 0.98, 0.92), "plain", contrast=0.0, emissive=1.6, segment_class="light"),
    # crops (issue 20), appended so the ids above stay what they were
    "leaf_tomato": Material((0.14, 0.32, 0.09), "leaf", (0.02, 0.02), 0.25, 0.18, 0.15, 20, segment_class="leaves"),
    "leaf_pepper": Material((0.10, 0.30, 0.07), "leaf", (0.03, 0.03), 0.22, 0.15, 0.40, 35, segment_class="leaves"),
    "leaf_cucumber": Material((0.15, 0.34, 0.10), "leaf", (0.04, 0.04), 0.28, 0.15, 0.10, 15, segment_class="leaves"),
    "petiole_crop": Material((0.22, 0.38, 0.14), "noise", (0.02, 0.02), 0.15, 0.10, 0.1, 20, segment_class="leaves"),
    "tendril": Material((0.30, 0.42, 0.16), "plain", contrast=0.0, tint=0.1, specular=0.1, segment_class="leaves"),
    "bamboo": Material((0.62, 0.52, 0.30), "rings", (0.02, 0.25), 0.25, 0.08, 0.25, 25, segment_class="stake"),
    "twine": Material((0.66, 0.58, 0.42), "fabric", (0.004, 0.004), 0.3, 0.05, segment_class="tie"),
    "string": Material((0.80, 0.78, 0.72), "noise", (0.005, 0.005), 0.1, 0.0, segment_class="string"),
    "post_wood": Material((0.46, 0.35, 0.22), "bark", (0.03, 0.10), 0.35, 0.08, 0.05, 10, segment_class="post"),
    "pot_terracotta": Material((0.55, 0.28, 0.16), "noise", (0.05, 0.05), 0.12, 0.0, 0.1, 20),
    "wall_plain": Material((0.78, 0.77, 0.74), "noise", (0.4, 0.4), 0.04, 0.0, segment_class="wall"),
    "curtain_striped": Material((0.45, 0.42, 0.40), "stripes", (0.06, 0.6), 0.75, 0.0, 0.05, 8,
                                segment_class="curtain"),
}

# Crop stems from green to brown: ``stem_colour`` in [0, 1] picks one of these levels (a stem's
# colour says little about what it is; the presets span the range so that nothing can rely on it).
STEM_GREEN, STEM_BROWN = (0.20, 0.40, 0.12), (0.40, 0.29, 0.17)
STEM_LEVELS = 5
for _k in range(STEM_LEVELS):
    _w = _k / (STEM_LEVELS - 1)
    MATERIALS[f"stem_crop_{_k}"] = Material(tuple(g + _w * (b - g) for g, b in zip(STEM_GREEN, STEM_BROWN)),
                                            "bark", (0.02, 0.06), 0.20, 0.08, 0.15, 20, segment_class="trunk")

# pests (issue 25, sim/pests.py), appended so the ids above stay what they were: pale yellow-green
# and glossy black aphids, white whiteflies, yellow beetles with black stripes along the body,
# green caterpillars
MATERIALS.update({
    "pest_aphid_green": Material((0.42, 0.60, 0.14), "noise", (0.002, 0.002), 0.10, 0.05, 0.20, 30),
    "pest_aphid_black": Material((0.035, 0.030, 0.030), "noise", (0.002, 0.002), 0.10, 0.05, 0.35, 40),
    "pest_whitefly": Material((0.90, 0.90, 0.86), "plain", contrast=0.0, tint=0.03, specular=0.10),
    "pest_beetle": Material((0.55, 0.45, 0.05), "stripes", (0.0016, 1.0), 0.90, 0.03, 0.30, 30),
    "pest_caterpillar": Material((0.22, 0.48, 0.10), "noise", (0.004, 0.004), 0.12, 0.10, 0.25, 25),
})

MATERIAL_NAMES: list[str] = ["none"] + list(MATERIALS)
MATERIAL_ID: dict[str, int] = {n: i for i, n in enumerate(MATERIAL_NAMES)}


def noise_tile(rng: np.random.Generator, size: int = 128, beta: float = 1.6) -> np.ndarray:
    """Periodic power-law noise in [-1, 1] (size x size float32)."""
    fx = np.fft.fftfreq(size)[:, None]
    fy = np.fft.rfftfreq(size)[None, :]
    f = np.sqrt(fx ** 2 + fy ** 2)
    f[0, 0] = 1.0
    spec = (rng.normal(size=f.shape) + 1j * rng.normal(size=f.shape)) / f ** beta
    spec[0, 0] = 0
    img = np.fft.irfft2(spec, s=(size, size))
    img /= np.abs(img).max() + 1e-12
    return img.astype(np.float32)


class TextureBank:
    """Seeded noise tiles shared by all materials of one scene."""

    def __init__(self, seed: int, size: int = 128):
        rng = np.random.default_rng(seed)
        self.size = size
        self.fine = noise_tile(rng, size, 1.2)
        self.coarse = noise_tile(rng, size, 2.2)

    def sample(self, tile: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        n = self.size  # a power of two: the bit mask wraps negative indices too
        i = (u * n).astype(np.int32) & (n - 1)
        j = (v * n).astype(np.int32) & (n - 1)
        return tile[j, i]

    def albedo(self, mat: Material, u: np.ndarray, v: np.ndarray, tint: np.ndarray) -> np.ndarray:
        """Per-pixel linear RGB (k,3) for ``k`` hits of one material at texture coords (u, v)."""
        su, sv = mat.scale
        a = u / su
        b = v / sv
        kind = mat.texture
        if kind == "plain":
            t = np.zeros_like(u)
        elif kind == "noise":
            t = 0.7 * self.sample(self.fine, a, b) + 0.3 * self.sample(self.coarse, a * 0.25, b * 0.25)
        elif kind == "bark":
            # Furrows run along the stem: noise stretched along v plus a coarse blotch layer.
            t = 0.6 * self.sample(self.fine, a * 3.0, b * 0.5) + 0.4 * self.sample(self.coarse, a * 0.5, b * 0.3)
        elif kind == "rings":
            # Dracaena leaf scars: thin dark rings every few centimetres around the cane.
            ring = np.cos(2 * np.pi * b) > 0.85
            t = 0.5 * self.sample(self.fine, a, b * 0.3) - 0.9 * ring
        elif kind == "leaf":
            # u = along the midrib, v = across it (metres): midrib and lateral veins lighter.
            mid = np.exp(-(v / 0.0012) ** 2)
            lat = (np.mod((u - 1.3 * np.abs(v)) / 0.012, 1.0) < 0.1) * (np.abs(v) > 0.002)
            t = 0.8 * mid + 0.35 * lat + 0.4 * self.sample(self.fine, a, v / sv)
        elif kind == "fabric":
            t = 0.6 * np.sin(2 * np.pi * a) + 0.4 * self.sample(self.fine, a * 4, b * 4)
        elif kind == "stripes":
            # Printed stripes across the width (u): a square wave plus a little weave noise.
            t = np.where(np.sin(2 * np.pi * a) > 0, 1.0, -1.0) + 0.15 * self.sample(self.fine, a * 4, b * 4)
        else:
            raise ValueError(f"unknown texture kind {kind!r}")
        base = np.asarray(mat.rgb, np.float32)
        shade = 1.0 + mat.contrast * t + mat.tint * tint
        out = base[None, :] * shade[:, None]
        if kind == "leaf":
            out[:, 0] *= 1.0 + 0.4 * mat.tint * tint  # some leaves yellower, some bluer
        return np.clip(out, 0.0, 1.5).astype(np.float32)
