"""Scan-to-implicit-map registration: Levenberg-Marquardt on SDF residuals, no correspondences.

For each source point p (camera frame) at the current pose T, the residual is the map's SDF at
T p (zero on the surface) and its Jacobian for a left perturbation ``T <- exp(xi) T``,
``xi = [v, w]``, is ``[g, (T p) x g]`` with g the analytic SDF gradient (autograd of the decoder
and the interpolation weights with respect to the query point). Each step solves

    (H + lambda diag(H)) xi = -b,   H = sum_i w_i J_i^T J_i / s^2 + P,   b = sum_i w_i J_i r_i / s^2 + P e

with Geman-McClure weights ``w_i = (k^2 / (k^2 + r_i^2))^2 (kg^2 / (kg^2 + (|g_i| - 1)^2))^2``
(large residuals and points where the field is not a distance field count little) times a range
weight ``min(1, z_ref / z_i)^p`` of the point's depth (``range_weights``: the stereo noise grows
as z^2, so far leaves count less than the near stem), and a
constant-velocity prior: ``e = log(T T_pred^-1)`` with information P from the prior sigmas.
Only queries with enough neural neighbours and a gradient norm within
``[min_grad_norm, max_grad_norm]`` are valid.

The result is not trusted (``ok = False``, with a reason) when too few source points are valid
(count or share), when the mean |SDF| grows by more than ``max_residual_growth`` in one step
(the optimisation is running away), or when the final robust RMS SDF (Geman-McClure weighted,
so leaf-edge outliers do not decide) is above ``max_residual_m``.
At most ``max_iterations`` steps (PIN-SLAM: 50).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from common.se3 import inv, se3_exp, se3_log
from services.slam.pin.config import PinConfig
from services.slam.pin.neural_points import LocalMap, NeuralPointMap
from services.slam.registration import degeneracy


@dataclass(frozen=True)
class PinRegistration:
    T: np.ndarray  # T_world_camera found (the start pose when not ok)
    ok: bool
    valid: int  # source points with a valid SDF at the final step
    valid_ratio: float
    residual: float  # robust RMS SDF of valid points (m)
    mean_abs: float  # mean |SDF| of valid points (m)
    iterations: int
    reason: str = ""
    conditioning: float = 0.0  # smallest eigenvalue of the normalised Hessian (see degeneracy)


def geman_mcclure(r: torch.Tensor, k: float) -> torch.Tensor:
    """IRLS weight of the Geman-McClure kernel with scale k: (k^2 / (k^2 + r^2))^2."""
    k2 = k * k
    return (k2 / (k2 + r * r)) ** 2


def range_weights(depth: torch.Tensor, ref_m: float, power: float) -> torch.Tensor:
    """Relative weights of points at ``depth``: 1 up to ``ref_m``, ``(ref_m / z) ** power``
    beyond (stereo depth noise grows as z^2), normalised to mean 1 so that the data keeps its
    weight against the motion prior. ``ref_m <= 0``: all ones."""
    if ref_m <= 0 or len(depth) == 0:
        return torch.ones_like(depth)
    w = (ref_m / depth.clamp_min(1e-6)).clamp(max=1.0) ** power
    return w / w.mean()


def register(neural_map: NeuralPointMap, local: LocalMap, source: np.ndarray, T_init: np.ndarray,
             config: PinConfig, T_pred: np.ndarray | None = None, use_prior: bool = True,
             kernel_scale: float = 1.0, max_residual_m: float | None = None,
             trace: list | None = None) -> PinRegistration:
    """Register ``source`` (camera-frame points, N x 3) against ``local``, starting at ``T_init``.

    ``trace``, when given, receives one ``(mean |SDF|, |step translation|, |step rotation|)``
    per iteration (for tests and tuning)."""
    c = config
    n = len(source)
    T = np.asarray(T_init, np.float64).copy()
    T_pred = T.copy() if T_pred is None else np.asarray(T_pred, np.float64)
    max_res = c.max_residual_m if max_residual_m is None else max_residual_m
    if n == 0 or len(local) == 0:
        return PinRegistration(T, False, 0, 0.0, float("inf"), float("inf"), 0,
                               "no source points" if n == 0 else "empty local map")
    dev = neural_map.device
    src = torch.as_tensor(np.asarray(source, np.float64), device=dev)
    P = np.diag([1 / c.prior_sigma_translation_m**2] * 3 + [1 / c.prior_sigma_rotation_rad**2] * 3)
    k = c.kernel_m * kernel_scale
    range_w = range_weights(src[:, 2], c.range_weight_ref_m, c.range_weight_power)
    inv_s2 = 1.0 / c.point_sigma_m**2
    last = float("inf")
    sel = torch.zeros(0, dtype=torch.bool)
    g_unit = torch.zeros((0, 3))
    valid_n, ratio, rms, mean_abs = 0, 0.0, float("inf"), float("inf")
    for it in range(1, c.max_iterations + 1):
        Tt = torch.as_tensor(T, device=dev)
        pts64 = src @ Tt[:3, :3].T + Tt[:3, 3]
        sdf, grad, cnt = neural_map.query_with_gradient(local, pts64.to(torch.float32))
        gn = grad.norm(dim=1)
        valid = (cnt >= c.min_neighbours) & (gn > c.min_grad_norm) & (gn < c.max_grad_norm)
        valid_n = int(valid.sum())
        ratio = valid_n / n
        if valid_n < c.min_valid_points or ratio < c.min_valid_ratio:
            return PinRegistration(np.asarray(T_init, float).copy(), False, valid_n, ratio, rms, mean_abs, it,
                                   f"too few valid points ({valid_n}, {100 * ratio:.0f} %)")
        r = sdf[valid].double()
        g = grad[valid].double()
        p = pts64[valid]
        w = geman_mcclure(r, k) * geman_mcclure(gn[valid].double() - 1.0, c.kernel_grad) * range_w[valid]
        mean_abs = float(r.abs().mean())
        rms = float(torch.sqrt((w * r * r).sum() / w.sum().clamp_min(1e-12)))
        if last < float("inf") and (mean_abs - last) / max(last, 1e-12) > c.max_residual_growth:
            return PinRegistration(np.asarray(T_init, float).copy(), False, valid_n, ratio, rms, mean_abs, it,
                                   f"residual grew from {last * 1e3:.2f} to {mean_abs * 1e3:.2f} mm")
        last = min(last, mean_abs)
        sel, g_unit = valid, g / gn[valid].double()[:, None]
        J = torch.cat([g, torch.cross(p, g, dim=1)], dim=1)
        Jw = J * w[:, None]
        H = (Jw.T @ J).cpu().numpy() * inv_s2
        b = (Jw.T @ r).cpu().numpy() * inv_s2
        if use_prior:
            e = se3_log(T @ inv(T_pred))
            H = H + P
            b = b + P @ e
        H_lm = H + c.lm_lambda * np.diag(np.diag(H))
        try:
            xi = -np.linalg.solve(H_lm, b)
        except np.linalg.LinAlgError:
            return PinRegistration(np.asarray(T_init, float).copy(), False, valid_n, ratio, rms, mean_abs, it,
                                   "singular normal equations")
        T = se3_exp(xi) @ T
        if trace is not None:
            trace.append((mean_abs, float(np.linalg.norm(xi[:3])), float(np.linalg.norm(xi[3:]))))
        if np.linalg.norm(xi[:3]) < c.converge_translation_m and np.linalg.norm(xi[3:]) < c.converge_rotation_rad:
            break
    if rms > max_res:
        return PinRegistration(np.asarray(T_init, float).copy(), False, valid_n, ratio, rms, mean_abs, it,
                               f"final robust residual {rms * 1e3:.2f} mm above {max_res * 1e3:.2f} mm")
    # Conditioning as the fast backend reports it: SDF gradients are the surface normals.
    normals_cam = (g_unit @ torch.as_tensor(T[:3, :3], device=dev)).cpu().numpy()
    cond = degeneracy(np.asarray(source)[sel.cpu().numpy()], normals_cam)
    return PinRegistration(T, True, valid_n, ratio, rms, mean_abs, it, conditioning=cond)
