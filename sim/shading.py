"""Fast per-pixel shading (numba), used by ``sim.camera`` when numba is importable.

One pass over the ray hits does what the numpy path in ``camera.py`` does in a dozen array
passes: texture coordinates from the barycentrics, the material's procedural texture, two-sided
Lambert + Blinn-Phong lighting; a second pass applies exposure, vignetting, gamma and sensor
noise. The numpy path stays as the reference and the fallback; both follow ``materials.py``.
"""

from __future__ import annotations

import numpy as np

from .materials import MATERIAL_NAMES, MATERIALS

try:  # numba is optional: without it the numpy path renders the same scene, slower
    import numba

    HAVE_NUMBA = True
except ImportError:  # pragma: no cover - depends on the environment
    numba = None
    HAVE_NUMBA = False

KINDS = {"plain": 0, "noise": 1, "bark": 2, "rings": 3, "leaf": 4, "fabric": 5, "stripes": 6}


def material_table():
    """Material parameters as flat arrays indexed by material id (``MATERIAL_NAMES`` order)."""
    n = len(MATERIAL_NAMES)
    rgb = np.zeros((n, 3), np.float32)
    f = np.zeros((n, 8), np.float32)  # scale_u, scale_v, contrast, tint, specular, shininess, emissive, kind
    for i, name in enumerate(MATERIAL_NAMES):
        if name not in MATERIALS:
            continue
        m = MATERIALS[name]
        rgb[i] = m.rgb
        f[i] = (m.scale[0], m.scale[1], m.contrast, m.tint, m.specular, m.shininess, m.emissive, KINDS[m.texture])
    return rgb, f


if HAVE_NUMBA:

    @numba.njit(cache=True, fastmath=True)
    def _tile(tile, a, b):
        n = tile.shape[0]
        i = int(np.floor(a * n)) & (n - 1)
        j = int(np.floor(b * n)) & (n - 1)
        return tile[j, i]

    @numba.njit(cache=True, fastmath=True)
    def shade_hits(out, cos_out, hi, th, uv, nrm, dirs, inv_norm, tri_tex, tri_tint, tri_mat,
                   mat_rgb, mat_f, fine, coarse, key_dir, fill_dir, light, kf):
        """Write linear colour of each hit into ``out[hi[j]]`` and |cos incidence| into cos_out."""
        ambient, key_w, fill_w = kf[0], kf[1], kf[2]
        for j in range(hi.shape[0]):
            p = hi[j]
            t = th[j]
            u = uv[j, 0]
            v = uv[j, 1]
            tu = tri_tex[t, 0, 0] + u * (tri_tex[t, 1, 0] - tri_tex[t, 0, 0]) + v * (tri_tex[t, 2, 0] - tri_tex[t, 0, 0])
            tv = tri_tex[t, 0, 1] + u * (tri_tex[t, 1, 1] - tri_tex[t, 0, 1]) + v * (tri_tex[t, 2, 1] - tri_tex[t, 0, 1])
            s = inv_norm[p]
            dx, dy, dz = dirs[p, 0] * s, dirs[p, 1] * s, dirs[p, 2] * s
            nx, ny, nz = nrm[j, 0], nrm[j, 1], nrm[j, 2]
            c = nx * dx + ny * dy + nz * dz
            if c > 0:  # two-sided: shade the side facing the camera
                nx, ny, nz = -nx, -ny, -nz
            else:
                c = -c
            cos_out[p] = c
            m = tri_mat[t]
            emis = mat_f[m, 6]
            if emis > 0:
                out[p, 0] = emis * light[0]
                out[p, 1] = emis * light[1]
                out[p, 2] = emis * light[2]
                continue
            a = tu / mat_f[m, 0]
            b = tv / mat_f[m, 1]
            kind = int(mat_f[m, 7])
            if kind == 0:
                tex = 0.0
            elif kind == 1:
                tex = 0.7 * _tile(fine, a, b) + 0.3 * _tile(coarse, a * 0.25, b * 0.25)
            elif kind == 2:
                tex = 0.6 * _tile(fine, a * 3.0, b * 0.5) + 0.4 * _tile(coarse, a * 0.5, b * 0.3)
            elif kind == 3:
                ring = 0.9 if np.cos(2 * np.pi * b) > 0.85 else 0.0
                tex = 0.5 * _tile(fine, a, b * 0.3) - ring
            elif kind == 4:
                mid = np.exp(-(tv / 0.0012) ** 2)
                q = (tu - 1.3 * abs(tv)) / 0.012
                lat = 0.35 if (q - np.floor(q) < 0.1 and abs(tv) > 0.002) else 0.0
                tex = 0.8 * mid + lat + 0.4 * _tile(fine, a, tv / mat_f[m, 1])
            elif kind == 5:
                tex = 0.6 * np.sin(2 * np.pi * a) + 0.4 * _tile(fine, a * 4, b * 4)
            else:
                sq = 1.0 if np.sin(2 * np.pi * a) > 0 else -1.0
                tex = sq + 0.15 * _tile(fine, a * 4, b * 4)
            tint = tri_tint[t]
            g = 1.0 + mat_f[m, 2] * tex + mat_f[m, 3] * tint
            kd = nx * key_dir[0] + ny * key_dir[1] + nz * key_dir[2]
            fd = nx * fill_dir[0] + ny * fill_dir[1] + nz * fill_dir[2]
            sh = ambient + key_w * max(kd, 0.0) + fill_w * max(fd, 0.0)
            spec = 0.0
            if mat_f[m, 4] > 0:
                ld = dx * key_dir[0] + dy * key_dir[1] + dz * key_dir[2]
                hn = (kd + c) / np.sqrt(max(2.0 - 2.0 * ld, 1e-6))
                if hn > 0:
                    spec = mat_f[m, 4] * hn ** mat_f[m, 5]
            r = min(max(mat_rgb[m, 0] * g, 0.0), 1.5)
            gg = min(max(mat_rgb[m, 1] * g, 0.0), 1.5)
            bb = min(max(mat_rgb[m, 2] * g, 0.0), 1.5)
            if kind == 4:
                r *= 1.0 + 0.4 * mat_f[m, 3] * tint
            out[p, 0] = r * sh * light[0] + spec
            out[p, 1] = gg * sh * light[1] + spec
            out[p, 2] = bb * sh * light[2] + spec

    @numba.njit(cache=True, fastmath=True)
    def finish(out, gain_vig, noise, noise_off, use_noise, img):
        """Exposure and vignetting, display gamma ~2, sensor noise, to uint8."""
        n = out.shape[0]
        m = noise.shape[0]
        for p in range(n):
            gv = gain_vig[p]
            for c in range(3):
                x = out[p, c] * gv
                x = min(max(x, 0.0), 1.0)
                y = np.sqrt(x) * 255.0
                if use_noise:
                    y += noise[(noise_off + 3 * p + c) % m]
                y = min(max(y, 0.0), 255.0)
                img[p, c] = np.uint8(y)

    @numba.njit(cache=True, fastmath=True)
    def make_rays(dirs_cam, R, origin, rays, dirs_world):
        """World rays (origin, R @ d) for every pixel direction (OpenBLAS threads for a 3x3
        product cost more than the product)."""
        for i in range(dirs_cam.shape[0]):
            x, y, z = dirs_cam[i, 0], dirs_cam[i, 1], dirs_cam[i, 2]
            for r in range(3):
                w = R[r, 0] * x + R[r, 1] * y + R[r, 2] * z
                dirs_world[i, r] = w
                rays[i, 3 + r] = w
                rays[i, r] = origin[r]

    @numba.njit(cache=True, fastmath=True)
    def degrade_pixels(zf, zmax, zmin, cos, white, low, u, mix, drop_u, k_sigma, a_white, a_low,
                       edge_rel, p_fly, p_edge_drop, p_drop, grazing, zlo, zhi, zfly, out):
        """Element-wise part of ``depth_model.degrade`` (same model, one pass)."""
        H, W = zf.shape
        for i in range(H):
            for j in range(W):
                z = zf[i, j]
                if z >= 9.0:  # no hit
                    out[i, j] = 0.0
                    continue
                mx, mn = zmax[i, j], zmin[i, j]
                edge = abs(mx + mn - 2 * z) > edge_rel * mn or (mx - mn) > 4 * edge_rel * mn
                val = z + z * z * k_sigma * (a_white * white[i, j] + a_low * low[i, j])
                uu = u[i, j]
                if edge and uu < p_fly:  # mixed pixel, unless the far side is not matched
                    if mx <= zfly:
                        val = mn + mix[i, j] * (mx - mn)
                elif edge and uu < p_fly + p_edge_drop:
                    val = 0.0
                if drop_u[i, j] < p_drop or abs(cos[i, j]) < grazing:
                    val = 0.0
                out[i, j] = val if (val >= zlo and val <= zhi) else 0.0
