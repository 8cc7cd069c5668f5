"""A D405-like RGB-D camera by ray casting.

``D405Camera(width, height)`` has the D405's pinhole intrinsics at the resolutions the device
offers (1280x720 down to 424x240; about 87 x 58 degrees field of view at 16:9), 16-bit depth at
the D405's 10000 units per metre, the range limits and noise of ``sim.depth_model``, a colour
image shaded from the scene's materials and lights, and per-pixel ground-truth labels (0 none,
1 traversable stem, 2 obstacle leaf/petiole, 3 other). Camera frame: OpenCV (x right, y down,
z forward).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from common import d405
from common.messages import Intrinsics  # noqa: F401  (re-exported: sim.camera.Intrinsics)

from .depth_model import DepthNoiseConfig, degrade, ideal, min_z
from .errors import CameraError
from .materials import MATERIALS, MATERIAL_ID
from .scene import Scene
from . import shading

FX_FULL, D405_MODES, D405_DEPTH_SCALE = d405.FX_FULL, d405.MODES, d405.DEPTH_SCALE  # common/d405.py


def d405_intrinsics(width: int, height: int) -> Intrinsics:
    try:
        return d405.intrinsics(width, height)
    except d405.D405ModeError as exc:
        raise CameraError(str(exc)) from None


@dataclass
class D405SensorConfig:
    """The D405 sensor model beyond geometry: depth noise, depth units, colour noise and exposure."""

    depth: DepthNoiseConfig = field(default_factory=DepthNoiseConfig)
    depth_scale: float = D405_DEPTH_SCALE
    rgb_noise_dn: float = 2.0  # sensor read noise in 8-bit counts
    exposure_jitter: float = 0.04  # frame-to-frame auto-exposure wander (log gain sigma)
    vignette: float = 0.3  # brightness loss at the image corners
    exposure: float = 1.15  # overall gain before gamma


@dataclass
class RenderResult:
    rgb: np.ndarray  # uint8 HxWx3
    depth: np.ndarray  # uint16 HxW, depth_scale units per metre, 0 = invalid
    labels: np.ndarray  # uint8 HxW: 0 none, 1 traversable, 2 obstacle, 3 other
    depth_m: np.ndarray  # float32 HxW, the same depth in metres (0 = invalid)
    depth_gt_m: np.ndarray  # float32 HxW, exact z of the first surface (0 = no surface)
    material: np.ndarray  # uint8 HxW, index into sim.materials.MATERIAL_NAMES (0 = none)


class D405Camera:
    """Ray-casting D405. ``noise=False`` gives exact depth (range limits still apply)."""

    def __init__(self, width: int = d405.DEFAULT_MODE[0], height: int = d405.DEFAULT_MODE[1], noise: bool = True,
                 seed: int = 0, config: D405SensorConfig | None = None):
        self.intrinsics = d405_intrinsics(int(width), int(height))
        self.config = config or D405SensorConfig()
        self.noise = bool(noise)
        self.depth_scale = float(self.config.depth_scale)
        self.rng = np.random.default_rng(seed)
        k = self.intrinsics
        u, v = np.meshgrid(np.arange(k.width, dtype=np.float32), np.arange(k.height, dtype=np.float32))
        self._dirs = np.stack([(u - k.cx) / k.fx, (v - k.cy) / k.fy, np.ones_like(u)], -1).reshape(-1, 3)
        self._inv_norm = (1.0 / np.linalg.norm(self._dirs, axis=1)).astype(np.float32)
        r2 = ((u - k.cx) / k.width) ** 2 + ((v - k.cy) / k.height) ** 2
        self._vignette = (1.0 - self.config.vignette * r2 / r2.max()).reshape(-1).astype(np.float32)
        self._log_gain = 0.0
        self.use_numba = shading.HAVE_NUMBA
        self._mat_rgb, self._mat_f = shading.material_table()

    @property
    def min_z(self) -> float:
        return min_z(self.intrinsics.fx, self.config.depth)

    @property
    def max_z(self) -> float:
        return self.config.depth.max_range_m

    def render(self, scene: Scene, T_world_camera: np.ndarray) -> RenderResult:
        k = self.intrinsics
        H, W = k.height, k.width
        T = np.asarray(T_world_camera, np.float64)
        if T.shape != (4, 4) or not np.all(np.isfinite(T)):
            raise CameraError("T_world_camera must be a finite 4x4 matrix")
        R = T[:3, :3].astype(np.float32)
        rays = np.empty((H * W, 6), np.float32)
        if self.use_numba:
            dirs = np.empty((H * W, 3), np.float32)
            shading.make_rays(self._dirs, R, T[:3, 3].astype(np.float32), rays, dirs)
        else:
            dirs = self._dirs @ R.T
            rays[:, :3] = T[:3, 3]
            rays[:, 3:] = dirs
        ans = scene.cast(rays)
        z = ans["t_hit"].numpy()  # ray directions have unit z in the camera: t is depth z
        hit, tri = scene.hit_info(ans)
        hi = np.flatnonzero(hit)
        th = tri[hi]
        labels = np.zeros(H * W, np.uint8)
        labels[hi] = scene.tri_label[th]
        material = np.zeros(H * W, np.uint8)
        mat = scene.tri_material[th]
        material[hi] = mat
        uv = ans["primitive_uvs"].numpy()[hi]
        n = ans["primitive_normals"].numpy()[hi]
        if self.use_numba:
            rgb, cimg = self._shade_fast(scene, hi, th, uv, n, dirs)
        else:
            # Texture coordinates from the barycentrics.
            tt = scene.tri_tex[th]  # (k, 3, 2)
            tc = tt[:, 0] + uv[:, :1] * (tt[:, 1] - tt[:, 0]) + uv[:, 1:] * (tt[:, 2] - tt[:, 0])
            d = dirs[hi]
            d *= self._inv_norm[hi, None]
            cos = np.einsum("ij,ij->i", n, d)
            n[cos > 0] *= -1.0  # two-sided surfaces: shade the side facing the camera
            cos = np.abs(cos)
            rgb = self._shade(scene, hi, mat, tc, scene.tri_tint[th], n, d, cos)
            cimg = np.ones(H * W, np.float32)
            cimg[hi] = cos
        # Depth.
        zimg = np.full(H * W, np.inf, np.float32)
        zimg[hi] = z[hi]
        zimg = zimg.reshape(H, W)
        if self.noise:
            depth_m = degrade(zimg, cimg.reshape(H, W), k.fx, self.config.depth, self.rng, self.use_numba)
        else:
            depth_m = ideal(zimg, k.fx, self.config.depth)
        # depth_m is >= 0 and <= max range (well inside uint16 at any sane depth scale).
        depth = (np.minimum(depth_m * self.depth_scale, 65535.0) + 0.5).astype(np.uint16)
        gt = np.where(np.isfinite(zimg), zimg, 0.0).astype(np.float32)
        return RenderResult(rgb, depth, labels.reshape(H, W), depth_m, gt, material.reshape(H, W))

    def _shade_fast(self, scene: Scene, hi, th, uv, n, dirs):
        k = self.intrinsics
        L = scene.lighting
        cfg = self.config
        out = np.empty((k.width * k.height, 3), np.float32)
        out[:] = np.asarray(L.void, np.float32)
        cimg = np.ones(k.width * k.height, np.float32)
        kf = np.array([L.ambient, L.key, L.fill], np.float32)
        shading.shade_hits(out, cimg, hi, th, uv, n, dirs, self._inv_norm, scene.tri_tex, scene.tri_tint,
                           scene.tri_material, self._mat_rgb, self._mat_f, scene.textures.fine,
                           scene.textures.coarse, L.key_dir.astype(np.float32), L.fill_dir.astype(np.float32),
                           np.asarray(L.color, np.float32), kf)
        if self.noise:
            self._log_gain = 0.8 * self._log_gain + self.rng.normal(0, cfg.exposure_jitter)
        gv = (cfg.exposure * np.exp(self._log_gain)) * self._vignette
        use_noise = self.noise and cfg.rgb_noise_dn > 0
        bank = self._rgb_noise(out.size) if use_noise else np.zeros(1, np.float32)
        img = np.empty((k.width * k.height, 3), np.uint8)
        shading.finish(out, gv.astype(np.float32), bank, 0, use_noise, img)
        return img.reshape(k.height, k.width, 3), cimg

    def _shade(self, scene: Scene, hi, mat, tc, tint, n, d, cos) -> np.ndarray:
        k = self.intrinsics
        L = scene.lighting
        cfg = self.config
        light = np.asarray(L.color, np.float32)
        out = np.empty((k.width * k.height, 3), np.float32)
        out[:] = np.asarray(L.void, np.float32)  # rays that hit nothing
        kd = L.key_dir.astype(np.float32)
        key = n @ kd
        shade = L.ambient + L.key * np.maximum(key, 0) + L.fill * np.maximum(n @ L.fill_dir.astype(np.float32), 0)
        shade = shade[:, None] * light
        # Blinn-Phong half vector term n.h with h = (l - d)/|l - d| (d is the unit view ray).
        hn = (key + cos) / np.sqrt(np.maximum(2.0 - 2.0 * (d @ kd), 1e-6))
        col = np.empty((len(hi), 3), np.float32)
        for mid in np.flatnonzero(np.bincount(mat, minlength=1)):
            idx = np.flatnonzero(mat == mid)
            m = MATERIALS[_NAME[int(mid)]]
            if m.emissive > 0:
                col[idx] = m.emissive * light
                continue
            c = scene.textures.albedo(m, tc[idx, 0], tc[idx, 1], tint[idx])
            c *= shade[idx]
            if m.specular > 0:
                c += (m.specular * np.maximum(hn[idx], 0) ** m.shininess)[:, None]
            col[idx] = c
        out[hi] = col
        if self.noise:
            self._log_gain = 0.8 * self._log_gain + self.rng.normal(0, cfg.exposure_jitter)
        out *= (cfg.exposure * np.exp(self._log_gain) * self._vignette)[:, None]
        np.clip(out, 0, 1, out=out)
        np.sqrt(out, out=out)  # display gamma ~2
        out *= 255.0
        if self.noise and cfg.rgb_noise_dn > 0:
            out += self._rgb_noise(out.size).reshape(out.shape)
        np.clip(out, 0, 255, out=out)
        return out.astype(np.uint8).reshape(k.height, k.width, 3)

    def _rgb_noise(self, size: int) -> np.ndarray:
        """Sensor noise from a pre-drawn bank at a random offset (drawing fresh normals per pixel
        each frame costs more than the ray casting)."""
        if getattr(self, "_noise_bank", None) is None or len(self._noise_bank) < 2 * size:
            self._noise_bank = self.rng.standard_normal(2 * size + 1, dtype=np.float32) * self.config.rgb_noise_dn
        o = int(self.rng.integers(0, size))
        return self._noise_bank[o:o + size]


_NAME = {i: n for n, i in MATERIAL_ID.items()}
