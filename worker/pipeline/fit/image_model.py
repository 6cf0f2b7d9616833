"""The camera model of the fit: how a ball (a sphere) is imaged, and pixels back to rays.

A small local adapter so the fit does not depend on the camera package's internals: the lens
distortion in numpy (``distort_normalised``, identical to OpenCV's), its inverse (``undistort_pixels``),
the ball's image centre and radius (``ball_image``), viewing rays (``rays_world``) and the distance
implied by an apparent radius (``distance_from_radius``).

Image model of the ball (``silhouette=True``): a sphere of radius R whose centre is at distance D from
the camera centre is seen under the half angle asin(R/D). Its outline on the undistorted image plane
is an ellipse whose centre lies OUTWARD of the projected sphere centre by a factor Z^2/(Z^2 - R^2)
(Z the camera-frame depth) and whose semi-axes are R sqrt(D^2 - R^2)/(Z^2 - R^2) (radial) and
R/sqrt(Z^2 - R^2) (tangential). Off axis this matters: at 3 m and 30 deg off-axis with f = 1035 px the
outline centre is 1.3 px outward and the mean radius 24 % larger than f R / Z, i.e. a depth error of
the same size if ignored. The ellipse's axis end points are mapped through the lens distortion; their
mean is the modelled detection centre and the mean of the two distorted semi-axes the modelled
detection radius (a circle fitted to the outline, which is what the detectors measure).
"""

from __future__ import annotations

import cv2
import numpy as np

from worker.pipeline.fit.observations import FitError
from worker.pipeline.types import CameraPose, Intrinsics

# Vertices of the polygon that stands for the ball's outline in the image model (a multiple of 4).
# The polygon's centroid converges as 1/V^2: 24 vertices are within 0.01 px of the exact outline.
OUTLINE_VERTICES = 24
_OUTLINE_PHI = 2.0 * np.pi * np.arange(OUTLINE_VERTICES) / OUTLINE_VERTICES
_OUTLINE_COS, _OUTLINE_SIN = np.cos(_OUTLINE_PHI), np.sin(_OUTLINE_PHI)


def distort_normalised(intr: Intrinsics, xy: np.ndarray) -> np.ndarray:
    """Pixels of undistorted normalised image points.

    Args:
        intr: the lens (pinhole: OpenCV k1 k2 p1 p2 [k3 [k4 k5 k6 [s1 s2 s3 s4]]]; fisheye k1..k4).
        xy: float64 (..., 2) normalised coordinates x = X/Z, y = Y/Z.

    Returns:
        float64 (..., 2) distorted pixel coordinates, identical to cv2.projectPoints /
        cv2.fisheye.projectPoints (checked in tests) but vectorised in numpy.
    """
    xy = np.asarray(xy, dtype=np.float64)
    x, y = xy[..., 0], xy[..., 1]
    d = list(intr.dist) + [0.0] * 12
    r2 = x * x + y * y
    if intr.model == "fisheye":
        k1, k2, k3, k4 = d[:4]
        r = np.sqrt(r2)
        th = np.arctan(r)
        th2 = th * th
        thd = th * (1 + th2 * (k1 + th2 * (k2 + th2 * (k3 + th2 * k4))))
        scale = np.where(r > 1e-12, thd / np.where(r > 1e-12, r, 1.0), 1.0)
        xd, yd = x * scale, y * scale
    else:
        if len(intr.dist) > 12:
            raise FitError("tilted-sensor distortion (14 coefficients) is not supported by the fit")
        k1, k2, p1, p2, k3, k4, k5, k6, s1, s2, s3, s4 = d[:12]
        radial = (1 + r2 * (k1 + r2 * (k2 + r2 * k3))) / (1 + r2 * (k4 + r2 * (k5 + r2 * k6)))
        xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x) + s1 * r2 + s2 * r2 * r2
        yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y + s3 * r2 + s4 * r2 * r2
    return np.stack([intr.fx * xd + intr.cx, intr.fy * yd + intr.cy], axis=-1)


def undistort_pixels(intr: Intrinsics, uv: np.ndarray) -> np.ndarray:
    """Normalised undistorted coordinates float64 (N, 2) of distorted pixels uv (N, 2)."""
    pts = np.asarray(uv, dtype=np.float64).reshape(-1, 1, 2)
    if pts.shape[0] == 0:
        return np.zeros((0, 2))
    if intr.model == "fisheye":
        out = cv2.fisheye.undistortPoints(pts, intr.K, intr.dist_array[:4])
    else:
        out = cv2.undistortPoints(pts, intr.K, intr.dist_array,
                                  criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-12))
    return out.reshape(-1, 2)


def ball_image(pose: CameraPose, points_world: np.ndarray, radius_m: float,
               silhouette: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Image centre and radius of a ball (sphere) whose centre is at ``points_world``.

    Args:
        pose: the camera.
        points_world: float64 (..., 3) ball centres, metres, world frame.
        radius_m: ball radius, metres.
        silhouette: model the sphere's outline (see the module docstring); False images the centre
            point and uses radius f R / Z (the pinhole rule of thumb).

    Returns:
        (uv float64 (..., 2) pixels, distorted; radius float64 (...,) pixels).
    """
    pw = np.asarray(points_world, dtype=np.float64)
    shape = pw.shape[:-1]
    R = pose.R
    pc = pw.reshape(-1, 3) @ R.T + np.asarray(pose.tvec, dtype=np.float64).reshape(1, 3)
    X, Y, Z = pc[:, 0], pc[:, 1], pc[:, 2]
    intr = pose.intrinsics
    f_mean = 0.5 * (intr.fx + intr.fy)
    Zs = np.where(Z > radius_m * 1.01, Z, radius_m * 1.01)  # keep the math finite behind the camera
    if not silhouette:
        uv = distort_normalised(intr, np.stack([X / Zs, Y / Zs], axis=-1))
        return uv.reshape(shape + (2,)), (f_mean * radius_m / Zs).reshape(shape)
    R2 = radius_m * radius_m
    D2 = X * X + Y * Y + Z * Z
    den = Zs * Zs - R2
    cx_n, cy_n = X * Zs / den, Y * Zs / den
    a = radius_m * np.sqrt(np.maximum(D2 - R2, 0.0)) / den      # radial semi-axis (normalised)
    b = radius_m / np.sqrt(den)                                  # tangential semi-axis
    rho = np.sqrt(X * X + Y * Y)
    ok = rho > 1e-12
    er_x = np.where(ok, X / np.where(ok, rho, 1.0), 1.0)
    er_y = np.where(ok, Y / np.where(ok, rho, 1.0), 0.0)
    # The outline as a polygon of OUTLINE_VERTICES points, distorted in one vectorised call. The lens
    # stretches the outline unevenly, so the centre a detector measures (area centroid, or a circle
    # fitted to the outline) is the polygon's area centroid, not the image of the ellipse centre:
    # 0.5 px apart at 35 deg off-axis with k1 = -0.15 (tests/pipeline/test_fit.py).
    ca, sa = _OUTLINE_COS[:, None], _OUTLINE_SIN[:, None]
    px_x = cx_n[None] + a[None] * ca * er_x[None] - b[None] * sa * er_y[None]
    px_y = cy_n[None] + a[None] * ca * er_y[None] + b[None] * sa * er_x[None]
    q = distort_normalised(intr, np.stack([px_x, px_y], axis=-1))      # (V, M, 2)
    ref = q[0]                                   # local origin: keeps the cross products small
    x0, y0 = q[..., 0] - ref[None, :, 0], q[..., 1] - ref[None, :, 1]
    x1, y1 = np.roll(x0, -1, axis=0), np.roll(y0, -1, axis=0)
    cross = x0 * y1 - x1 * y0
    area = 0.5 * np.sum(cross, axis=0)
    area = np.where(np.abs(area) > 1e-12, area, 1e-12)
    u = np.sum((x0 + x1) * cross, axis=0) / (6.0 * area) + ref[:, 0]
    v = np.sum((y0 + y1) * cross, axis=0) / (6.0 * area) + ref[:, 1]
    uv = np.stack([u, v], axis=-1)
    # Radius: the mean of the two distorted semi-axes (vertices 0/half and quarter/three quarters),
    # which is what a circle fitted to the outline measures (within 0.01 px, tests).
    h, k = OUTLINE_VERTICES // 2, OUTLINE_VERTICES // 4
    a_px = 0.5 * np.hypot(x0[0] - x0[h], y0[0] - y0[h])
    b_px = 0.5 * np.hypot(x0[k] - x0[h + k], y0[k] - y0[h + k])
    r_px = 0.5 * (a_px + b_px)
    return uv.reshape(shape + (2,)), r_px.reshape(shape)


def rays_world(pose: CameraPose, uv: np.ndarray) -> np.ndarray:
    """Unit viewing rays float64 (N, 3) in the world frame for distorted pixels uv (N, 2)."""
    xy = undistort_pixels(pose.intrinsics, uv)
    rays_c = np.concatenate([xy, np.ones((xy.shape[0], 1))], axis=1)
    rays_c /= np.linalg.norm(rays_c, axis=1, keepdims=True)
    return rays_c @ pose.R  # R^T applied to each row


def distance_from_radius(pose: CameraPose, uv: np.ndarray, radius_px: np.ndarray,
                         radius_m: float) -> np.ndarray:
    """Distance (N,) m from the camera centre to the ball centre implied by the apparent radius.

    Inverts the silhouette model to first order: the mean semi-axis of the outline is
    (R / D) (1 / cos th + 1 / cos^2 th) / 2 in normalised units, th the angle off the optical axis.
    """
    xy = undistort_pixels(pose.intrinsics, uv)
    cos_th = 1.0 / np.sqrt(1.0 + np.sum(xy * xy, axis=1))
    f_mean = 0.5 * (pose.intrinsics.fx + pose.intrinsics.fy)
    # radius in normalised units, corrected for the local lens scale (distortion) at the point
    eps = 1e-4
    p0 = distort_normalised(pose.intrinsics, xy)
    p1 = distort_normalised(pose.intrinsics, xy + np.array([eps, 0.0]))
    p2 = distort_normalised(pose.intrinsics, xy + np.array([0.0, eps]))
    scale = np.sqrt(np.abs((p1[:, 0] - p0[:, 0]) * (p2[:, 1] - p0[:, 1])
                           - (p1[:, 1] - p0[:, 1]) * (p2[:, 0] - p0[:, 0]))) / eps
    scale = np.where(np.isfinite(scale) & (scale > 0), scale, f_mean)
    r_n = np.asarray(radius_px, dtype=np.float64) / scale
    return radius_m / r_n * 0.5 * (1.0 / cos_th + 1.0 / cos_th**2)
