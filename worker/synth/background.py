"""The static set of a synthetic scene, ray cast once per camera through the true lens.

``lab``: the study's room (grey floor, the taped 3.3 m x 2 m shooting area, a table on its side as a
backboard, walls with panels and posters). ``court``: a gym (wood floor with the lane, free-throw
line and circle, backboard with its box, rim and net, stanchion, walls and bleachers). ``plain``: a
floor and a wall only (fast tests). Geometry that matters for physics (table, board, rim) comes from
``scene_world`` so what the ball hits is what is drawn.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from worker.synth.camera import TrueCamera
from worker.synth.physics import RIM_RADIUS_M, Box, Rim, World
from worker.synth.scene import Scene

# Court geometry (NBA, metres) in our frame: origin on the floor at the middle of the free-throw
# line, X toward the basket, Y up, Z toward the camera side.
COURT = {
    "rim_x": 4.191, "rim_y": 3.048, "board_x": 4.572, "board_bottom": 2.90, "board_top": 3.97,
    "board_half_width": 0.915, "baseline_x": 5.791, "lane_half_width": 2.438, "ft_circle_r": 1.829,
}
LAB = {"table_lo": (3.10, 0.0, -1.44), "table_hi": (3.18, 1.556, -0.63)}


def scene_world(scene: Scene) -> World:
    """The obstacles the ball can hit (the floor is always y = 0)."""
    if scene.background == "court":
        c = {**COURT, **scene.court}
        board = Box("board", (c["board_x"], c["board_bottom"], -c["board_half_width"]),
                    (c["board_x"] + 0.05, c["board_top"], c["board_half_width"]))
        return World((board,), Rim((c["rim_x"], c["rim_y"], 0.0)))
    if scene.background == "lab":
        return World((Box("table", LAB["table_lo"], LAB["table_hi"]),), None)
    return World((), None)


def _hash_noise(shape: tuple[int, int], rng: np.random.Generator, scale: float) -> np.ndarray:
    """Smooth random texture (H, W) with unit-ish amplitude at a feature size of ``scale`` px."""
    h, w = shape
    small = rng.normal(0.0, 1.0, size=(max(2, int(h / scale)), max(2, int(w / scale)))).astype(np.float32)
    return cv2.resize(small, (w, h), interpolation=cv2.INTER_CUBIC)


class _Caster:
    """Nearest-hit bookkeeping over all pixels."""

    def __init__(self, cam: TrueCamera, rays: np.ndarray) -> None:
        self.C = cam.C
        self.D = (rays.reshape(-1, 3).astype(np.float64) @ cam.R)  # world directions (N, 3)
        self.t = np.full(self.D.shape[0], np.inf)
        self.id = np.full(self.D.shape[0], -1, dtype=np.int32)

    def plane(self, axis: int, value: float, sid: int, facing: float) -> None:
        d = self.D[:, axis]
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (value - self.C[axis]) / d
        ok = (t > 1e-6) & (t < self.t) & (np.sign(d) == -np.sign(facing))
        self.t[ok] = t[ok]
        self.id[ok] = sid

    def box(self, lo: tuple[float, ...], hi: tuple[float, ...], sid: int) -> None:
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = 1.0 / self.D
            t1 = (np.asarray(lo) - self.C) * inv
            t2 = (np.asarray(hi) - self.C) * inv
        lo_t, hi_t = np.minimum(t1, t2), np.maximum(t1, t2)
        # fmax/fmin skip the NaN of a ray parallel to a slab face that starts on it
        tmin = np.fmax(np.fmax(lo_t[:, 0], lo_t[:, 1]), lo_t[:, 2])
        tmax = np.fmin(np.fmin(hi_t[:, 0], hi_t[:, 1]), hi_t[:, 2])
        ok = (tmax >= tmin) & (tmin > 1e-6) & (tmin < self.t)
        self.t[ok] = tmin[ok]
        self.id[ok] = sid

    def points(self) -> np.ndarray:
        t = np.where(np.isfinite(self.t), self.t, 0.0)
        return self.C + self.D * t[:, None]


def _line_mask(d: np.ndarray, half_width: float) -> np.ndarray:
    return np.clip(1.0 - np.abs(d) / half_width, 0.0, 1.0) ** 0.5


def _seg_dist(px: np.ndarray, pz: np.ndarray, a: tuple[float, float], b: tuple[float, float]) -> np.ndarray:
    ax, az = a
    bx, bz = b
    vx, vz = bx - ax, bz - az
    L2 = vx * vx + vz * vz
    s = np.clip(((px - ax) * vx + (pz - az) * vz) / L2, 0.0, 1.0)
    return np.hypot(px - ax - s * vx, pz - az - s * vz)


def render_background(scene: Scene, cam: TrueCamera, rays: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """The static set as uint8 (H, W, 3) BGR (markers on the calibration points included)."""
    H, W = rays.shape[:2]
    cast = _Caster(cam, rays)
    kind = scene.background
    # surface ids: 0 floor, 1 back wall, 2 right wall, 3 left wall, 4 ceiling, 10+ boxes
    cast.plane(1, 0.0, 0, +1.0)
    if kind == "court":
        cast.plane(2, -12.0, 1, +1.0)
        cast.plane(0, 9.0, 2, -1.0)
        cast.plane(0, -9.0, 3, +1.0)
        cast.plane(1, 9.0, 4, -1.0)
        cast.plane(2, 14.0, 5, -1.0)
    else:
        cast.plane(2, -4.2, 1, +1.0)
        cast.plane(0, 6.0, 2, -1.0)
        cast.plane(0, -3.5, 3, +1.0)
        cast.plane(1, 3.2, 4, -1.0)
        cast.plane(2, 8.0, 5, -1.0)
    boxes: list[tuple[tuple, tuple, tuple[float, float, float]]] = []
    world = scene_world(scene)
    for b in world.boxes:
        colour = (200.0, 205.0, 210.0) if b.name == "board" else (120.0, 150.0, 175.0)
        boxes.append((b.lo, b.hi, colour))
    if kind == "court":
        c = {**COURT, **scene.court}
        bx = c["board_x"] + 0.05
        boxes += [((bx, 3.3, -0.08), (bx + 1.2, 3.45, 0.08), (70.0, 70.0, 75.0)),   # arm
                  ((bx + 1.1, 0.0, -0.15), (bx + 1.4, 3.45, 0.15), (70.0, 70.0, 75.0)),  # post
                  ((bx + 0.8, 0.0, -0.6), (bx + 2.2, 0.9, 0.6), (60.0, 110.0, 40.0)),  # padded base
                  ((-6.0, 0.0, -11.9), (7.0, 0.5, -10.6), (90.0, 80.0, 75.0)),       # bleachers
                  ((-6.0, 0.0, -11.9), (7.0, 1.0, -11.3), (80.0, 70.0, 65.0))]
    elif kind == "lab":
        boxes += [((-1.2, 0.0, -3.6), (0.4, 0.75, -2.9), (95.0, 110.0, 120.0)),  # desk against the wall
                  ((4.4, 0.0, -3.9), (5.2, 1.9, -3.4), (150.0, 150.0, 150.0))]   # cabinet
    for i, (lo, hi, _col) in enumerate(boxes):
        cast.box(lo, hi, 10 + i)
    P = cast.points()
    sid = cast.id
    img = np.zeros((P.shape[0], 3), dtype=np.float32)
    tex = _hash_noise((H, W), rng, 6.0).reshape(-1)
    tex2 = _hash_noise((H, W), rng, 40.0).reshape(-1)

    def paint(mask: np.ndarray, colour: np.ndarray | tuple[float, ...]) -> None:
        img[mask] = np.asarray(colour, dtype=np.float32)

    fl = sid == 0
    px, pz = P[:, 0], P[:, 2]
    if kind == "court":
        c = {**COURT, **scene.court}
        plank = np.floor(pz / 0.072)
        shade = 1.0 + 0.05 * np.sin(plank * 12.9898) + 0.03 * np.sin(px * 3.0 + plank)
        wood = np.array([105.0, 160.0, 205.0])
        col = wood[None, :] * shade[:, None]
        lane = (px > 0.0) & (px < c["baseline_x"]) & (np.abs(pz) < c["lane_half_width"])
        col[lane] = np.array([150.0, 85.0, 40.0]) * shade[lane, None]  # blue painted key
        lw = 0.025
        lines = np.zeros_like(px)
        hw = c["lane_half_width"]
        for sa, sb in [((0.0, -hw), (0.0, hw)), ((0.0, hw), (c["baseline_x"], hw)),
                     ((0.0, -hw), (c["baseline_x"], -hw)), ((c["baseline_x"], -8.0), (c["baseline_x"], 8.0)),
                     ((-14.0, -7.6), (c["baseline_x"], -7.6))]:
            lines = np.maximum(lines, _line_mask(_seg_dist(px, pz, sa, sb), lw))
        rr = np.hypot(px, pz)
        lines = np.maximum(lines, _line_mask(rr - c["ft_circle_r"], lw) * (px <= 0.0))
        r3 = np.hypot(px - c["rim_x"], pz)
        lines = np.maximum(lines, _line_mask(r3 - 7.24, lw) * (px < c["rim_x"]) * (np.abs(pz) < 6.7))
        for xm in (1.0, 2.0, 3.0):  # lane space marks
            for s in (-1.0, 1.0):
                lines = np.maximum(lines, _line_mask(_seg_dist(px, pz, (xm, s * hw), (xm, s * (hw + 0.2))), lw))
        col = col * (1 - lines[:, None]) + np.array([235.0, 240.0, 240.0]) * lines[:, None]
        img[fl] = col[fl]
    else:
        tile = 0.6
        gx = np.abs(((px + 50 * tile) % tile) - tile / 2) > tile / 2 - 0.006
        gz = np.abs(((pz + 50 * tile) % tile) - tile / 2) > tile / 2 - 0.006
        col = np.tile(np.array([[128.0, 126.0, 118.0]]), (P.shape[0], 1))
        col *= (1.0 - 0.12 * (gx | gz))[:, None]
        if kind == "lab":
            # The demarcated shooting area (tape) through the study's corner markers, mirrored to our frame.
            corners = [(0.003, -0.012), (0.05, -1.956), (3.30, -2.0), (3.297, -0.0465)]
            tape = np.zeros_like(px)
            for sa, sb in zip(corners, corners[1:] + corners[:1], strict=True):
                tape = np.maximum(tape, _line_mask(_seg_dist(px, pz, sa, sb), 0.025))
            tape = np.maximum(tape, _line_mask(_seg_dist(px, pz, (1.65, -0.03), (1.65, -1.98)), 0.02))
            col = col * (1 - tape[:, None]) + np.array([70.0, 200.0, 220.0]) * tape[:, None]
        img[fl] = col[fl]
    # walls
    wall_col = {1: (185.0, 192.0, 200.0), 2: (175.0, 185.0, 195.0), 3: (175.0, 185.0, 195.0),
                4: (225.0, 228.0, 230.0), 5: (160.0, 165.0, 170.0)}
    for k, colr in wall_col.items():
        m = sid == k
        if not np.any(m):
            continue
        col = np.tile(np.asarray(colr, dtype=np.float32)[None], (int(m.sum()), 1))
        hy = P[m, 1]
        along = P[m, 0] if k in (1, 4, 5) else P[m, 2]
        if k != 4:
            col[hy < 1.0] *= 0.82  # a darker skirting band
            panel = np.abs(((along + 100.0) % 1.2) - 0.6) > 0.585
            col[panel] *= 0.8
        img[m] = col
    # posters and a door on the back wall: colourful rectangles, none orange
    back = sid == 1
    for _ in range(7):
        x0 = rng.uniform(-3.0, 7.0)
        y0 = rng.uniform(1.1, 2.2)
        w, h = rng.uniform(0.3, 0.9), rng.uniform(0.3, 0.7)
        poster = rng.uniform(30, 220, size=3)
        poster[2] = min(poster[2], poster[0] + 15)
        m = back & (P[:, 0] > x0) & (P[:, 0] < x0 + w) & (P[:, 1] > y0) & (P[:, 1] < y0 + h)
        img[m] = poster
    m = back & (np.abs(P[:, 0] - 5.2) < 0.45) & (P[:, 1] < 2.05)
    img[m] = (90.0, 100.0, 110.0)
    for i, (_lo, _hi, colr) in enumerate(boxes):
        m = sid == 10 + i
        img[m] = colr
    if kind == "court":
        c = {**COURT, **scene.court}
        # the board's shooter's square (on the board's face, seen at a grazing angle from the side)
        m = (sid == 10) & (np.abs(P[:, 2]) < 0.305) & (np.abs(P[:, 1] - (c["rim_y"] + 0.25)) < 0.23) & \
            ((np.abs(np.abs(P[:, 2]) - 0.295) < 0.025) | (np.abs(np.abs(P[:, 1] - (c["rim_y"] + 0.25)) - 0.22) < 0.025))
        img[m] = (40.0, 40.0, 180.0)
    img[sid == -1] = (200.0, 200.0, 200.0)
    # Lighting: soft falloff from a light above the set plus low-frequency texture.
    light = np.array([1.5, 3.0, 0.5]) if kind != "court" else np.array([2.0, 8.0, 0.0])
    dist = np.linalg.norm(P - light, axis=1)
    falloff = np.clip(1.25 - 0.045 * dist, 0.55, 1.15)
    img *= (falloff * (1.0 + 0.025 * tex + 0.04 * tex2))[:, None]
    picture = img.reshape(H, W, 3)
    if kind == "court":
        _draw_rim_and_net(picture, cam, {**COURT, **scene.court})
    _draw_markers(picture, cam, scene)
    blurred = cv2.GaussianBlur(picture, (0, 0), 0.6)  # optics: nothing in a real image is sharper than a pixel
    return np.clip(blurred + 0.5, 0, 255).astype(np.uint8)


def _polyline(img: np.ndarray, cam: TrueCamera, pts: np.ndarray, colour: tuple[float, ...], thickness_m: float,
              closed: bool = False) -> None:
    uv = cam.project(pts)
    pc = cam.to_camera(pts)
    if np.any(~np.isfinite(uv)):
        return
    thick = max(1, int(round(cam.focal * thickness_m / float(np.mean(pc[:, 2])))))
    cv2.polylines(img, [np.round(uv * 16).astype(np.int32).reshape(-1, 1, 2)], closed, colour, thick,
                  cv2.LINE_AA, shift=4)


def _draw_rim_and_net(img: np.ndarray, cam: TrueCamera, c: dict) -> None:
    ang = np.linspace(0.0, 2 * math.pi, 97)
    ring = np.stack([c["rim_x"] + RIM_RADIUS_M * np.cos(ang), np.full_like(ang, c["rim_y"]),
                     RIM_RADIUS_M * np.sin(ang)], axis=1)
    low = np.stack([c["rim_x"] + 0.13 * np.cos(ang), np.full_like(ang, c["rim_y"] - 0.42), 0.13 * np.sin(ang)], axis=1)
    for i in range(0, 96, 6):
        _polyline(img, cam, np.stack([ring[i], low[(i + 6) % 96]]), (235.0, 235.0, 235.0), 0.006)
        _polyline(img, cam, np.stack([ring[i], low[(i - 6) % 96]]), (235.0, 235.0, 235.0), 0.006)
    _polyline(img, cam, low, (225.0, 225.0, 225.0), 0.006, closed=True)
    _polyline(img, cam, ring, (30.0, 60.0, 200.0), 0.018, closed=True)  # a red-orange rim, like real ones
    _polyline(img, cam, np.array([[c["rim_x"] + RIM_RADIUS_M, c["rim_y"], 0.0], [c["board_x"], c["rim_y"], 0.0]]),
              (30.0, 60.0, 200.0), 0.03)


def _draw_markers(img: np.ndarray, cam: TrueCamera, scene: Scene) -> None:
    """A small black-and-white target on each calibration point, as a coach would tape there."""
    for p in scene.calibration.points:
        if not p.marker:
            continue
        w = np.asarray(p.world, dtype=np.float64)
        uv = cam.project(w[None])[0]
        if not np.all(np.isfinite(uv)):
            continue
        z = float(cam.to_camera(w[None])[0, 2])
        rad = max(2.0, cam.focal * 0.03 / z)
        cu, cv_ = int(round(uv[0] * 16)), int(round(uv[1] * 16))
        cv2.circle(img, (cu, cv_), int(rad * 16), (240.0, 240.0, 240.0), -1, cv2.LINE_AA, shift=4)
        cv2.circle(img, (cu, cv_), int(rad * 16), (20.0, 20.0, 20.0), max(1, int(rad / 4)), cv2.LINE_AA, shift=4)
        cv2.line(img, (cu - int(rad * 16), cv_), (cu + int(rad * 16), cv_), (20.0, 20.0, 20.0), 1, cv2.LINE_AA, shift=4)
        cv2.line(img, (cu, cv_ - int(rad * 16)), (cu, cv_ + int(rad * 16)), (20.0, 20.0, 20.0), 1, cv2.LINE_AA, shift=4)
