"""Projecting world points to distorted pixels, and pixels back to normalised coordinates and rays.

Camera frame: OpenCV's (x right, y down, z forward), ``X_cam = R X_world + t``; pixels: OpenCV's (u
right, v down, integer coordinates at pixel centres). See docs/coordinates.md.
"""

from __future__ import annotations

import functools

import cv2
import numpy as np

from worker.pipeline.camera.intrinsics import scale_intrinsics
from worker.pipeline.types import CameraPose, Intrinsics

_UNDISTORT_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12)


def object_points(world: np.ndarray) -> np.ndarray:
    """World points float64 (N, 3) in the contiguous (N, 1, 3) layout OpenCV takes."""
    return np.ascontiguousarray(np.asarray(world, dtype=np.float64).reshape(-1, 1, 3))


def project(intr: Intrinsics, rvec: np.ndarray, tvec: np.ndarray, world: np.ndarray) -> np.ndarray:
    """Distorted pixels float64 (N, 2) of world points (N, 3) through the pose (rvec, tvec)."""
    pts = object_points(world)
    if pts.shape[0] == 0:
        return np.zeros((0, 2))
    r = np.asarray(rvec, dtype=np.float64).reshape(3, 1)
    t = np.asarray(tvec, dtype=np.float64).reshape(3, 1)
    if intr.model == "fisheye":
        uv, _ = cv2.fisheye.projectPoints(pts, r, t, intr.K, intr.dist_array)
    else:
        uv, _ = cv2.projectPoints(pts, r, t, intr.K, intr.dist_array)
    return uv.reshape(-1, 2)


def project_points(pose: CameraPose, world_m: np.ndarray) -> np.ndarray:
    """Project world points to distorted pixels.

    Args:
        pose: the solved camera (internal right-handed world frame).
        world_m: float64 (N, 3) world points, metres (internal frame: mirror a left-handed user's
            points with ``from_user_frame`` first).

    Returns:
        float64 (N, 2) pixels (u, v). Points behind the camera are projected through the centre too
        (mirrored); check depth with ``pose.to_camera`` when it matters.
    """
    return project(pose.intrinsics, pose.rvec, pose.tvec, world_m)


def undistort_points(intr: Intrinsics, uv: np.ndarray) -> np.ndarray:
    """Remove the lens distortion: distorted pixels -> normalised pinhole coordinates.

    Args:
        intr: the lens.
        uv: float64 (N, 2) pixels.

    Returns:
        float64 (N, 2) ``(x, y) = (X_cam / Z_cam, Y_cam / Z_cam)`` of the ray through each pixel.
        Iterates to convergence (OpenCV's default of 5 iterations leaves errors at the corners).
    """
    pts = np.ascontiguousarray(np.asarray(uv, dtype=np.float64).reshape(-1, 1, 2))
    if pts.shape[0] == 0:
        return np.zeros((0, 2))
    if intr.model == "fisheye":
        out = cv2.fisheye.undistortPoints(pts, intr.K, intr.dist_array, criteria=_UNDISTORT_CRITERIA)
    else:
        out = cv2.undistortPoints(pts, intr.K, intr.dist_array, criteria=_UNDISTORT_CRITERIA)
    return out.reshape(-1, 2)


@functools.lru_cache(maxsize=2)
def _pixel_rays_cached(intr: Intrinsics, width: int, height: int) -> np.ndarray:
    uu, vv = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
    xy = undistort_points(intr, np.stack([uu.ravel(), vv.ravel()], axis=1))
    rays = np.concatenate([xy, np.ones((xy.shape[0], 1))], axis=1)
    rays /= np.linalg.norm(rays, axis=1, keepdims=True)
    out = rays.reshape(height, width, 3)
    out.setflags(write=False)
    return out


def pixel_rays(intr: Intrinsics, width: int, height: int) -> np.ndarray:
    """Unit viewing rays in the camera frame for every pixel centre.

    Args:
        intr: the lens (scaled to width x height when its image_size differs, same aspect ratio).
        width, height: image size in pixels.

    Returns:
        float64 (H, W, 3) read-only unit vectors (x right, y down, z forward). Cached: the same
        array is returned for the same arguments, so do not modify it.
    """
    intr = scale_intrinsics(intr, int(width), int(height))
    # A hashable key even when a caller built the Intrinsics with lists.
    key = Intrinsics(intr.model, float(intr.fx), float(intr.fy), float(intr.cx), float(intr.cy),
                     tuple(float(d) for d in intr.dist), (int(width), int(height)))
    return _pixel_rays_cached(key, int(width), int(height))
