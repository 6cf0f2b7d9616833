"""Sub-pixel circle fitting (shared with tests): Kasa's algebraic fit, a robust geometric fit with
Tukey biweights, and the ball's edge points along rays (:func:`ray_edges`) that the classic detector
fits a circle to.
"""

from __future__ import annotations

import math

import cv2
import numpy as np


def _median(x: np.ndarray) -> float:
    """Median of a 1-D array (np.median's overhead dominates on the few dozen values used here)."""
    a = np.sort(x)
    n = len(a)
    return float(a[n // 2]) if n % 2 else float(0.5 * (a[n // 2 - 1] + a[n // 2]))


def fit_circle_algebraic(pts: np.ndarray) -> tuple[float, float, float]:
    """Kasa's least-squares circle through points. ``pts``: (N, 2) pixels -> (u, v, r)."""
    x, y = pts[:, 0], pts[:, 1]
    a = np.column_stack([x, y, np.ones_like(x)])
    b = x * x + y * y
    sol, *_ = np.linalg.lstsq(a, b, rcond=None)
    u, v = sol[0] / 2.0, sol[1] / 2.0
    r = math.sqrt(max(sol[2] + u * u + v * v, 1e-12))
    return float(u), float(v), float(r)


def fit_circle_robust(pts: np.ndarray, init: tuple[float, float, float] | None = None,
                      iterations: int = 8) -> tuple[float, float, float, np.ndarray, float]:
    """Geometric circle fit with Tukey biweights (iteratively reweighted Gauss-Newton).

    Points on a hand or a blur streak lie off the circle; the biweight gives them zero weight once
    their residual exceeds ~4.7 robust sigmas, so they cannot pull the centre.

    Args:
        pts: float (N, 2) edge points, pixels.
        init: starting (u, v, r); the algebraic fit when None.

    Returns:
        (u, v, r, inlier mask bool (N,), rms of the inliers' residuals in pixels).
    """
    u, v, r = init if init is not None else fit_circle_algebraic(pts)
    w = np.ones(len(pts))
    res = np.zeros(len(pts))
    for _ in range(iterations):
        dx, dy = pts[:, 0] - u, pts[:, 1] - v
        d = np.hypot(dx, dy) + 1e-12
        res = d - r
        sigma = max(1.4826 * _median(np.abs(res - _median(res))), 0.15)
        z = res / (4.685 * sigma)
        w = np.where(np.abs(z) < 1.0, (1.0 - z * z) ** 2, 0.0)
        if w.sum() < 3:
            break
        jac = np.column_stack([-dx / d, -dy / d, -np.ones_like(d)])
        jw = jac * w[:, None]
        try:
            step = np.linalg.solve(jw.T @ jac, -(jw.T @ res))
        except np.linalg.LinAlgError:
            break
        u, v, r = u + step[0], v + step[1], r + step[2]
        if np.abs(step).max() < 1e-3:
            break
    dx, dy = pts[:, 0] - u, pts[:, 1] - v
    res = np.hypot(dx, dy) - r
    inl = w > 0
    rms = float(np.sqrt(np.mean(res[inl] ** 2))) if inl.any() else float("inf")
    return float(u), float(v), float(r), inl, rms


def ray_edges(frame: np.ndarray, u: float, v: float, r: float, search: float,
               n_rays: int | None = None, step: float | None = None) -> tuple[np.ndarray, int] | None:
    """Edge points of a disk near (u, v, r) along rays, with sub-pixel precision.

    Along each ray, g(rho) = |colour(rho) - ball colour| (the ball colour is the ray's own median
    inside the disk). Where the ball meets any one other colour, g is linear in the pixel's coverage,
    so the edge is where g crosses half-way between its levels just inside and just outside: the
    outermost such crossing, since seams and spots inside the ball go up and come back. A motion-
    smeared edge is a ramp whose half-way point is still the edge. Rays without contrast (the
    background has the ball's colour there) are dropped.

    Returns:
        (points float (M, 2) pixels, number of rays cast), or None when the window is off-frame.
    """
    h, w = frame.shape[:2]
    ext = r * (1.0 + search + 0.35) + 3.0
    x0, x1 = max(0, int(math.floor(u - ext))), min(w, int(math.ceil(u + ext)) + 1)
    y0, y1 = max(0, int(math.floor(v - ext))), min(h, int(math.ceil(v + ext)) + 1)
    if x1 - x0 < 4 or y1 - y0 < 4:
        return None
    win = frame[y0:y1, x0:x1].astype(np.float32)
    if n_rays is None:
        n_rays = int(np.clip(math.pi * r, 24, 48))
    if step is None:
        step = 0.5 if r > 6 else 0.25
    rho = np.arange(max(0.3, 1.0 - search - 0.3) * r, (1.0 + search + 0.3) * r, step, dtype=np.float32)
    theta = np.linspace(0.0, 2.0 * math.pi, n_rays, endpoint=False, dtype=np.float32)
    ct, st = np.cos(theta)[:, None], np.sin(theta)[:, None]
    mx = (u - x0 + ct * rho[None, :]).astype(np.float32)
    my = (v - y0 + st * rho[None, :]).astype(np.float32)
    prof = cv2.remap(win, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    inside_ok = ((mx >= 0) & (mx <= x1 - x0 - 1) & (my >= 0) & (my <= y1 - y0 - 1)).all(axis=1)
    rr = rho / r
    in_sel = (rr >= 1.0 - search - 0.25) & (rr <= 1.0 - search)
    out_sel = (rr >= 1.0 + search) & (rr <= 1.0 + search + 0.25)
    if not in_sel.any() or not out_sel.any():
        return None
    # the ray's ball colour: a median, so a seam or a specular spot does not set it
    pin = np.sort(prof[:, in_sel], axis=1)
    c_in = pin[:, pin.shape[1] // 2]  # (K, 3)
    g = np.sqrt(((prof - c_in[:, None, :]) ** 2).sum(axis=2))  # (K, n)
    g_out = np.sort(g[:, out_sel], axis=1)[:, int(out_sel.sum()) // 2]
    n = len(rho)
    mid_ok = np.zeros(n - 1, dtype=bool)
    mid = 0.5 * (rho[1:] + rho[:-1])
    mid_ok[:] = (mid >= (1.0 - search) * r) & (mid <= (1.0 + search) * r)
    rows = np.arange(n_rays)

    def outermost_crossing(val: np.ndarray, level: np.ndarray | float,
                           allowed: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        lv = level[:, None] if isinstance(level, np.ndarray) else level
        below = val < lv
        trans = below[:, :-1] & ~below[:, 1:] & allowed
        has = trans.any(axis=1)
        j = (n - 2) - np.argmax(trans[:, ::-1], axis=1)
        return j, has

    j, has = outermost_crossing(g, 0.5 * g_out, mid_ok[None, :])
    # second pass, exactly linear in coverage: project the profile on the line between the colours
    # 1 px either side of the first crossing (close, so a lit sphere's darker limb is the inner
    # colour) and take the half-way crossing
    m = max(1, int(round(1.0 / step)))
    c_lo = prof[rows, np.clip(j - m, 0, n - 1)]
    c_hi = prof[rows, np.clip(j + 1 + m, 0, n - 1)]
    d = c_hi - c_lo
    nd2 = (d * d).sum(axis=1)
    f = ((prof - c_lo[:, None, :]) * d[:, None, :]).sum(axis=2) / np.maximum(nd2, 1e-9)[:, None]
    idx = np.arange(n - 1)[None, :]
    near = (idx >= (j - m)[:, None]) & (idx <= (j + m)[:, None]) & mid_ok[None, :]
    j2, has2 = outermost_crossing(f, 0.5, near)
    ok = has & has2 & inside_ok & (g_out >= 20.0) & (nd2 >= 10.0 ** 2)
    if not ok.any():
        return np.zeros((0, 2)), n_rays
    k = rows[ok]
    jj = j2[ok]
    fa, fb = f[k, jj], f[k, jj + 1]
    frac = np.clip((0.5 - fa) / np.maximum(fb - fa, 1e-9), 0.0, 1.0)
    rk = rho[jj] + frac * step
    pts = np.column_stack([u + ct[k, 0] * rk, v + st[k, 0] * rk])
    return pts.astype(np.float64), n_rays
