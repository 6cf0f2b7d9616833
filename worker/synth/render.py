"""Image formation of the renderer: the static background, the ball by per-pixel ray casting, noise.

Everything that must be exact is ray cast through the TRUE lens: a per-pixel ray map (the pixel grid
undistorted once per camera, see ``synth_camera.TrueCamera.ray_map``) is intersected with the scene,
so lens distortion is in the image. The ball is ray cast every frame only inside a small region of
interest around it, with analytic anti-aliasing (the coverage of a pixel is its signed angular
distance to the sphere's silhouette), several sub-samples over the exposure (motion blur) and a time
offset per image row (rolling shutter).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import cv2
import numpy as np

from worker.synth.camera import TrueCamera

BALL_BGR = np.array([38.0, 98.0, 228.0], dtype=np.float32)  # basketball orange (B, G, R)
SEAM_BGR = np.array([28.0, 28.0, 32.0], dtype=np.float32)
LIGHT_DIR = np.array([-0.35, 0.85, 0.40])  # world, toward the main light
LIGHT_DIR = LIGHT_DIR / np.linalg.norm(LIGHT_DIR)
AMBIENT, DIFFUSE = 0.42, 0.62
SPECULAR = 0.12


# ---------------------------------------------------------------- ball

@dataclass
class SphereMotion:
    """What the ball renderer needs about one moving sphere.

    Attributes:
        position: times (N,) s -> world centres (N, 3) m (NaN: not present).
        radius_m: sphere radius.
        orientation: time s -> (3, 3) body-to-world rotation (texture frame).
        albedo: float32 (3,) BGR base colour; seams: draw a basketball's seams.
    """

    position: Callable[[np.ndarray], np.ndarray]
    radius_m: float
    orientation: Callable[[float], np.ndarray]
    albedo: np.ndarray = field(default_factory=lambda: BALL_BGR.copy())
    seams: bool = True


def rotation_about(axis: np.ndarray, angle: float) -> np.ndarray:
    """float64 (3, 3) rotation of ``angle`` rad about unit ``axis`` (3,)."""
    n = float(np.linalg.norm(axis))
    if n < 1e-12 or angle == 0.0:
        return np.eye(3)
    return cv2.Rodrigues((np.asarray(axis, float) / n * angle).reshape(3, 1))[0]


def _seam_weight(nb: np.ndarray, half_width: float) -> np.ndarray:
    """Seam darkness (...,) in [0, 1] for body-frame unit normals (..., 3).

    Two perpendicular great circles (x = 0, y = 0) and the two curved side seams modelled as the
    circles |z| = 0.72, which together look like a basketball's eight panels.
    """
    d = np.minimum(np.minimum(np.abs(nb[..., 0]), np.abs(nb[..., 1])), np.abs(np.abs(nb[..., 2]) - 0.72))
    return np.clip(1.5 - d / half_width, 0.0, 1.0)


class BallRenderer:
    """Ray casts spheres into ROIs of a frame.

    Args:
        cam: the true camera. rays: float32 (H, W, 3) unit camera-frame rays of every pixel.
        exposure_s, readout_s: shutter (motion blur) and rolling-shutter readout, seconds.
    """

    def __init__(self, cam: TrueCamera, rays: np.ndarray, exposure_s: float, readout_s: float) -> None:
        self.cam = cam
        self.rays = rays
        self.exposure_s = exposure_s
        self.readout_s = readout_s
        self.H, self.W = rays.shape[:2]
        self.light_cam = (cam.R @ LIGHT_DIR).astype(np.float64)

    def roi(self, motion: SphereMotion, t_frame: float) -> tuple[int, int, int, int, int] | None:
        """(r0, r1, c0, c1, n_sub) of the region the sphere can touch in this frame, or None."""
        span0 = t_frame - 0.5 * self.exposure_s
        span1 = t_frame + self.readout_s + 0.5 * self.exposure_s
        ts = np.linspace(span0, span1, 7)
        pw = motion.position(ts)
        ok = np.all(np.isfinite(pw), axis=1)
        if not np.any(ok):
            return None
        pc = self.cam.to_camera(pw[ok])
        if np.any(pc[:, 2] < motion.radius_m * 1.5):
            return None
        uv = self.cam.project_camera(pc)
        rad = self.cam.focal * motion.radius_m / pc[:, 2] * 1.35 + 3.0
        c0 = int(math.floor(np.min(uv[:, 0] - rad)))
        c1 = int(math.ceil(np.max(uv[:, 0] + rad))) + 1
        r0 = int(math.floor(np.min(uv[:, 1] - rad)))
        r1 = int(math.ceil(np.max(uv[:, 1] + rad))) + 1
        c0, c1 = max(c0, 0), min(c1, self.W)
        r0, r1 = max(r0, 0), min(r1, self.H)
        if c0 >= c1 or r0 >= r1:
            return None
        # Sub-samples: about one per 1.5 px of motion during the exposure, 1 to 12 (each one is
        # anti-aliased, so their sum is a smooth streak).
        e = self.cam.project(motion.position(np.array([t_frame - 0.5 * self.exposure_s,
                                                        t_frame + 0.5 * self.exposure_s])))
        blur = float(np.linalg.norm(e[1] - e[0])) if np.all(np.isfinite(e)) else 4.0
        n_sub = int(min(12, max(1, math.ceil(blur / 1.5)))) if self.exposure_s > 0 else 1
        return r0, r1, c0, c1, n_sub

    def coverage_and_colour(self, motion: SphereMotion, t_frame: float, gain: float = 1.0,
                            ) -> tuple[tuple[int, int, int, int], np.ndarray, np.ndarray] | None:
        """Render a sphere in its ROI.

        Returns:
            ((r0, r1, c0, c1), alpha float32 (h, w) in [0, 1], premultiplied colour float32 (h, w, 3))
            or None when the sphere is not visible.
        """
        box = self.roi(motion, t_frame)
        if box is None:
            return None
        r0, r1, c0, c1, n_sub = box
        d = self.rays[r0:r1, c0:c1]  # float32 (h, w, 3): edge coverage stays exact to ~0.01 px
        rows = np.arange(r0, r1, dtype=np.float64)
        f = self.cam.focal
        r = motion.radius_m
        alpha = np.zeros(d.shape[:2])
        colour = np.zeros(d.shape)
        row_dt = rows / self.H * self.readout_s
        h_roi, w_roi = d.shape[:2]
        for s in range(n_sub):
            dt = ((s + 0.5) / n_sub - 0.5) * self.exposure_s if n_sub > 1 else 0.0
            t_rows = t_frame + row_dt + dt
            cw = motion.position(t_rows)  # (h, 3)
            present = np.all(np.isfinite(cw), axis=1)
            if not np.any(present):
                continue
            cw = np.where(present[:, None], cw, 0.0)
            cc = self.cam.to_camera(cw)  # (h, 3)
            # This sub-sample's own box inside the ROI (the sphere at the middle row's time).
            mid = int(np.argmax(present)) + int(np.sum(present)) // 2
            if cc[mid, 2] <= r:
                continue
            uv_mid = self.cam.project_camera(cc[mid:mid + 1])[0]
            rad = f * r / cc[mid, 2] * 1.15 + 3.0
            y0 = max(int(uv_mid[1] - rad) - r0, 0)
            y1 = min(int(uv_mid[1] + rad) + 2 - r0, h_roi)
            x0 = max(int(uv_mid[0] - rad) - c0, 0)
            x1 = min(int(uv_mid[0] + rad) + 2 - c0, w_roi)
            if y0 >= y1 or x0 >= x1:
                continue
            ds = d[y0:y1, x0:x1]
            ccs = cc[y0:y1].astype(np.float32)
            b = np.einsum("hwk,hk->hw", ds, ccs)
            c2 = np.sum(ccs * ccs, axis=1)[:, None]
            m2 = np.maximum(c2 - b * b, 0.0)
            # signed angular distance to the silhouette, in pixels
            dist_px = (np.sqrt(m2) - r) / np.sqrt(np.maximum(c2 - r * r, 1e-9)) * f
            cov = np.clip(0.5 - dist_px, 0.0, 1.0) * ((b > 0) & present[y0:y1, None])
            iy, ix = np.nonzero(cov > 0)
            if iy.size == 0:
                continue
            # Shade only the covered pixels.
            dd = ds[iy, ix]
            ccp = ccs[iy]
            m2p = m2[iy, ix]
            t_hit = b[iy, ix] - np.sqrt(np.maximum(r * r - m2p, 0.0))
            n = dd * t_hit[:, None] - ccp
            n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
            lam = np.clip(n @ self.light_cam, 0.0, None)
            shade = (AMBIENT + DIFFUSE * lam) * gain
            # A soft sheen (Blinn-Phong) toward the camera: real balls are not perfectly matte.
            half = self.light_cam[None, :] - dd
            half /= np.linalg.norm(half, axis=1, keepdims=True)
            spec = SPECULAR * np.clip(np.sum(n * half, axis=1), 0.0, 1.0) ** 24 * gain
            alb = np.broadcast_to(motion.albedo.astype(np.float64), n.shape)
            if motion.seams:
                # Texture lives in the ball's body frame: n_body = Rb^T R^T n_cam.
                t_mid = float(t_frame + row_dt[mid] + dt)
                rb = motion.orientation(t_mid)
                nb = n @ (self.cam.R @ rb)
                w = _seam_weight(nb, 0.045)[:, None]
                # pebble grain: a fine body-fixed brightness ripple of a few percent
                grain = 1.0 + 0.05 * (np.sin(97.0 * nb[:, 0]) * np.sin(89.0 * nb[:, 1]) * np.sin(83.0 * nb[:, 2]))
                alb = (alb * (1.0 - w) + SEAM_BGR * w) * grain[:, None]
            cp = cov[iy, ix]
            alpha[y0 + iy, x0 + ix] += cp
            colour[y0 + iy, x0 + ix] += (alb * shade[:, None] + 255.0 * spec[:, None]) * cp[:, None]
        if not np.any(alpha > 0):
            return None
        return (r0, r1, c0, c1), (alpha / n_sub).astype(np.float32), (colour / n_sub).astype(np.float32)

    def draw(self, frame: np.ndarray, motion: SphereMotion, t_frame: float, gain: float = 1.0) -> bool:
        """Composite a sphere over ``frame`` (uint8 (H, W, 3), in place). True when drawn."""
        out = self.coverage_and_colour(motion, t_frame, gain)
        if out is None:
            return False
        (r0, r1, c0, c1), a, col = out
        region = frame[r0:r1, c0:c1].astype(np.float32)
        region = region * (1.0 - a[..., None]) + col
        frame[r0:r1, c0:c1] = np.clip(region + 0.5, 0, 255).astype(np.uint8)
        return True


# ---------------------------------------------------------------- noise

class SensorNoise:
    """Gaussian sensor noise, fast and seeded: one noise field a little larger than the frame, read
    through a different (deterministic) window offset every frame, so consecutive frames never share
    a noise pattern (4096 offsets) while costing no per-frame random numbers.

    Noise is stored as separate positive and negative uint8 parts so applying it is two saturating
    OpenCV operations per frame.
    """

    PAD = 64

    def __init__(self, shape: tuple[int, int, int], sigma: float, rng: np.random.Generator) -> None:
        self.shape = shape
        self.pos: np.ndarray | None = None
        self.neg: np.ndarray | None = None
        if sigma <= 0:
            return
        h, w, c = shape
        n = rng.standard_normal(size=(h + self.PAD, w + self.PAD, c), dtype=np.float32) * np.float32(sigma)
        self.pos = np.clip(np.rint(n), 0, 255).astype(np.uint8)
        self.neg = np.clip(np.rint(-n), 0, 255).astype(np.uint8)
        self.offsets = rng.integers(0, self.PAD, size=(4096, 2))

    def apply(self, frame: np.ndarray, index: int) -> None:
        if self.pos is None or self.neg is None:
            return
        dy, dx = (int(x) for x in self.offsets[index % len(self.offsets)])
        h, w = frame.shape[:2]
        cv2.add(frame, self.pos[dy:dy + h, dx:dx + w], dst=frame)
        cv2.subtract(frame, self.neg[dy:dy + h, dx:dx + w], dst=frame)
