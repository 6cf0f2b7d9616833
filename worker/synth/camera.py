"""The renderer's true camera: orientation convention, projection with distortion, per-pixel rays.

Orientation (yaw, pitch, roll in degrees), world right-handed with Y up:

- At yaw = pitch = roll = 0 the camera looks along world -Z (it stands on the +Z side looking back
  at the origin), image right (+x_cam) is world +X and image down (+y_cam) is world -Y.
- ``roll`` turns the camera about its optical axis first: positive roll turns the camera
  counter-clockwise as seen from behind it (the scene then appears turned clockwise in the image).
- ``pitch`` then tilts it about world X: positive pitch looks up.
- ``yaw`` finally turns it about world +Y (right-hand rule): positive yaw turns the view toward -X
  (to the left, counter-clockwise seen from above).

So the camera-to-world rotation is ``R_cw = Ry(yaw) @ Rx(pitch) @ Rz(roll) @ diag(1, -1, -1)`` and the
engine's extrinsics are ``R = R_cw.T``, ``t = -R @ C`` (``X_cam = R X_world + t``; OpenCV frame).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from worker.synth.scene import CameraSpec

_UNDISTORT_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 60, 1e-12)


def _rx(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _ry(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _rz(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def camera_rotation(yaw_deg: float, pitch_deg: float, roll_deg: float) -> np.ndarray:
    """float64 (3, 3) camera-to-world rotation ``R_cw`` (columns: camera x, y, z axes in the world)."""
    return (_ry(math.radians(yaw_deg)) @ _rx(math.radians(pitch_deg)) @ _rz(math.radians(roll_deg))
            @ np.diag([1.0, -1.0, -1.0]))


def yaw_pitch_towards(position: tuple[float, ...], target: tuple[float, ...]) -> tuple[float, float]:
    """(yaw_deg, pitch_deg) that point the optical axis from ``position`` at ``target`` (roll 0)."""
    d = np.asarray(target, float) - np.asarray(position, float)
    # forward = Ry(yaw) Rx(pitch) (0, 0, -1) = (-sin(yaw) cos(pitch), sin(pitch), -cos(yaw) cos(pitch))
    pitch = math.degrees(math.atan2(d[1], math.hypot(d[0], d[2])))
    yaw = math.degrees(math.atan2(-d[0], -d[2]))
    return yaw, pitch


@dataclass(frozen=True)
class TrueCamera:
    """The true camera as matrices.

    Attributes:
        K: float64 (3, 3). dist: float64 (n,). model: ``pinhole`` or ``fisheye``.
        R: float64 (3, 3) world-to-camera rotation; t: float64 (3,) metres; C: (3,) centre, metres.
        width, height: pixels.
    """

    K: np.ndarray
    dist: np.ndarray
    model: str
    R: np.ndarray
    t: np.ndarray
    C: np.ndarray
    width: int
    height: int

    @classmethod
    def from_spec(cls, cam: CameraSpec) -> TrueCamera:
        K = np.array([[cam.fx, 0.0, cam.cx], [0.0, cam.fy, cam.cy], [0.0, 0.0, 1.0]])
        R_cw = camera_rotation(cam.yaw_deg, cam.pitch_deg, cam.roll_deg)
        R = R_cw.T
        C = np.asarray(cam.position_m, dtype=np.float64)
        return cls(K, np.asarray(cam.dist, dtype=np.float64), cam.model, R, -R @ C, C, cam.width, cam.height)

    @property
    def rvec(self) -> np.ndarray:
        """float64 (3,) Rodrigues vector of ``R``."""
        return cv2.Rodrigues(self.R)[0].reshape(3)

    @property
    def focal(self) -> float:
        """Mean focal length, pixels."""
        return 0.5 * (self.K[0, 0] + self.K[1, 1])

    def to_camera(self, pw: np.ndarray) -> np.ndarray:
        """World points (..., 3) -> camera frame (..., 3), metres."""
        return pw @ self.R.T + self.t

    def project_camera(self, pc: np.ndarray) -> np.ndarray:
        """Camera-frame points (N, 3) (z > 0) -> distorted pixels (N, 2)."""
        pc = np.ascontiguousarray(np.asarray(pc, dtype=np.float64).reshape(-1, 1, 3))
        if pc.shape[0] == 0:
            return np.zeros((0, 2))
        z = np.zeros(3)
        if self.model == "fisheye":
            uv, _ = cv2.fisheye.projectPoints(pc, z, z, self.K, self.dist)
        else:
            uv, _ = cv2.projectPoints(pc, z, z, self.K, self.dist)
        return uv.reshape(-1, 2)

    def project(self, pw: np.ndarray) -> np.ndarray:
        """World points (N, 3) -> distorted pixels (N, 2) (points behind the camera give NaN)."""
        pc = self.to_camera(np.asarray(pw, dtype=np.float64).reshape(-1, 3))
        uv = self.project_camera(np.where(pc[:, 2:3] > 1e-6, pc, np.array([0.0, 0.0, 1.0])))
        uv[pc[:, 2] <= 1e-6] = np.nan
        return uv

    def undistort_normalised(self, uv: np.ndarray) -> np.ndarray:
        """Distorted pixels (N, 2) -> normalised undistorted image coordinates (N, 2)."""
        src = np.ascontiguousarray(np.asarray(uv, dtype=np.float64).reshape(-1, 1, 2))
        if self.model == "fisheye":
            xy = cv2.fisheye.undistortPoints(src, self.K, self.dist, criteria=_UNDISTORT_CRITERIA)
        else:
            xy = cv2.undistortPoints(src, self.K, self.dist, criteria=_UNDISTORT_CRITERIA)
        return xy.reshape(-1, 2)

    def ray_map(self) -> np.ndarray:
        """float32 (H, W, 3) unit ray direction of every pixel centre, camera frame.

        Built by undistorting the pixel grid, so lens distortion is in everything rendered with it.
        One Newton correction on top of OpenCV's fixed-point undistortion brings the reprojection
        error of every ray to well under 1e-3 px even where distortion is strong.
        """
        u, v = np.meshgrid(np.arange(self.width, dtype=np.float64), np.arange(self.height, dtype=np.float64))
        uv = np.stack([u.ravel(), v.ravel()], axis=1)
        if not np.any(self.dist):
            xy = (uv - self.K[:2, 2]) / np.array([self.K[0, 0], self.K[1, 1]])
        elif self._converged_on_sample():
            xy = self.undistort_normalised(uv)
        else:
            xy = self._refined_undistort(uv)
        rays = np.concatenate([xy, np.ones((xy.shape[0], 1))], axis=1)
        rays /= np.linalg.norm(rays, axis=1, keepdims=True)
        return rays.reshape(self.height, self.width, 3).astype(np.float32)

    def _converged_on_sample(self) -> bool:
        """True when OpenCV's undistortion alone reprojects to < 1e-5 px on a grid including the borders."""
        us = np.unique(np.r_[np.arange(0, self.width, 8), self.width - 1]).astype(np.float64)
        vs = np.unique(np.r_[np.arange(0, self.height, 8), self.height - 1]).astype(np.float64)
        u, v = np.meshgrid(us, vs)
        uv = np.stack([u.ravel(), v.ravel()], axis=1)
        return float(np.max(np.abs(self._proj_norm(self.undistort_normalised(uv)) - uv))) < 1e-5

    def _refined_undistort(self, uv: np.ndarray, chunk: int = 1 << 19) -> np.ndarray:
        out = np.empty_like(uv)
        for s in range(0, uv.shape[0], chunk):
            part = uv[s:s + chunk]
            xy = self.undistort_normalised(part)
            f0 = self._proj_norm(xy)
            if float(np.max(np.abs(part - f0))) < 1e-5:
                out[s:s + chunk] = xy  # OpenCV converged (mild distortion): no correction needed
                continue
            # Newton step with a numerical Jacobian of the forward projection.
            eps = 1e-6
            fx = self._proj_norm(xy + [eps, 0.0])
            fy = self._proj_norm(xy + [0.0, eps])
            J = np.stack([(fx - f0) / eps, (fy - f0) / eps], axis=2)  # (N, 2 [uv], 2 [xy])
            r = part - f0
            det = J[:, 0, 0] * J[:, 1, 1] - J[:, 0, 1] * J[:, 1, 0]
            ok = np.abs(det) > 1e-12
            dx = np.where(ok, (J[:, 1, 1] * r[:, 0] - J[:, 0, 1] * r[:, 1]) / np.where(ok, det, 1), 0.0)
            dy = np.where(ok, (-J[:, 1, 0] * r[:, 0] + J[:, 0, 0] * r[:, 1]) / np.where(ok, det, 1), 0.0)
            out[s:s + chunk] = xy + np.stack([dx, dy], axis=1)
        return out

    def _proj_norm(self, xy: np.ndarray) -> np.ndarray:
        pc = np.concatenate([xy, np.ones((xy.shape[0], 1))], axis=1)
        return self.project_camera(pc)
