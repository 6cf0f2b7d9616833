"""Where the ring is in the image: found in the clip's background, or projected from a calibration.

Found (a rim-only clip, no calibration): the ring is the red-orange band that the ball never stays
in front of, so it is searched in the clip's background (the per-pixel median of the stabilised
frames, in which the moving ball is absent). Ellipses are proposed by RANSAC from five points of
the red mask's outlines and scored by the ring's INNER edge: around the ellipse, red just outside it
and not red just inside it (the hole with the net or the sky in it). A backboard's painted square
is red along its inner edge too, but an ellipse touches a rectangle's edge only near its four
sides, so it scores lower than the ring (docs/outcome.md). The best proposal is then refined by a
coordinate search on the same score.

Projected: ``rim_from_pose`` images the ring's inner circle (0.2286 m) through the solved camera.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import cv2
import numpy as np

from worker.pipeline.camera.projection import project_points
from worker.pipeline.outcome.model import RIM_INNER_RADIUS_M, RimEllipse
from worker.pipeline.types import CameraPose

#: OpenCV hues (0..180) of a painted ring: red through orange-red, wrapping at 180
RED_HUES = ((0, 12), (165, 180))
RED_SAT_MIN = 90
RED_VAL_MIN = 50
#: proposals drawn (each is a 5-point ellipse fit and a 72-point score)
_PROPOSALS = 1200
_ANGLES = np.linspace(-math.pi, math.pi, 72, endpoint=False)
#: a found ring below this score is no ring (unknown: "no ring found")
MIN_SCORE = 0.35
#: the ring's width as a fraction of the frame's width: rim clips are cropped around it; a
#: calibrated full-court view shows it smaller (then it is projected, not found)
_WIDTH_RANGE = (0.12, 1.0)
#: largest tilt of the major axis from the horizontal, degrees (a phone held upright)
_MAX_TILT_DEG = 30.0
#: largest half-height / half-width: right below the ring a phone's wide lens shows it taller
#: than wide near the frame's top
_MAX_ASPECT = 1.3
#: the ball's apparent radius over the ring's half-width: from a ball well behind the ring to one
#: well in front of it (0.525 at the ring's depth)
BALL_RING_RANGE = (0.3, 1.0)
#: a hole thinner than this (half-height / half-width) is a ring seen nearly edge-on
_THIN_HOLE = 0.35
#: a thin hole may be this much narrower than the smallest ring the ball allows
_THIN_HOLE_WIDTH = 0.5
#: a proposed ellipse thinner than this (semi-axis, pixels) is no ring
_MIN_SPREAD_PX = 2.0
#: distinct hole proposals refined
_CANDIDATES = 4
#: the inner radius over the outer edge's as the image shows it (the rod's share, docs/outcome.md)
_ROD_SHARE = 0.93


def red_mask(image_bgr: np.ndarray) -> np.ndarray:
    """uint8 (H, W) 1 where a pixel has a painted ring's colour."""
    hsv = cv2.cvtColor(image_bgr, cv2.COLOR_BGR2HSV)
    h, s, v = hsv[..., 0], hsv[..., 1], hsv[..., 2]
    hue = np.zeros(h.shape, dtype=bool)
    for lo, hi in RED_HUES:
        hue |= (h >= lo) & (h <= hi)
    return (hue & (s >= RED_SAT_MIN) & (v >= RED_VAL_MIN)).astype(np.uint8)


def _canonical(e: tuple[Sequence[float], Sequence[float], float]) -> tuple[float, float, float, float, float] | None:
    """OpenCV's rotated rect -> (cx, cy, half-width, half-height, tilt deg): the "width" is the axis
    nearer the image's horizontal (tilt within +-45 degrees); None when degenerate."""
    (cx, cy), (w, h), ang = e
    if not (math.isfinite(w) and math.isfinite(h) and math.isfinite(cx) and math.isfinite(cy)) or min(w, h) < 2:
        return None
    ang = (ang + 90.0) % 180.0 - 90.0
    if ang > 45.0:
        w, h, ang = h, w, ang - 90.0
    elif ang < -45.0:
        w, h, ang = h, w, ang + 90.0
    return cx, cy, w / 2.0, h / 2.0, ang


Params = tuple[float, float, float, float, float]  # cx, cy, half-width, half-height, tilt deg


def _edge_score(redf: np.ndarray, p: Params, polarity: float = 1.0, off_px: float = 2.0) -> float:
    """Fraction of the ellipse (72 directions) that is a red edge: for ``polarity`` +1 (the ring's
    inner edge) red just outside it and none just inside, for -1 (its outer edge) the reverse."""
    cx, cy, a, b, ang = p
    if a <= 2 or b <= 1:
        return 0.0
    t = math.radians(ang)
    ct, st = math.cos(t), math.sin(t)
    x, y = a * np.cos(_ANGLES), b * np.sin(_ANGLES)
    n = np.hypot(x / (a * a), y / (b * b))
    nx, ny = x / (a * a) / n, y / (b * b) / n  # outward normal
    hgt, wid = redf.shape

    def sample(d: float) -> tuple[np.ndarray, np.ndarray]:
        xs, ys = x + d * nx, y + d * ny
        u, v = cx + xs * ct - ys * st, cy + xs * st + ys * ct
        ok = (u >= 0) & (u <= wid - 1) & (v >= 0) & (v <= hgt - 1)
        val = np.zeros(u.shape)
        val[ok] = redf[np.round(v[ok]).astype(np.int64), np.round(u[ok]).astype(np.int64)]
        return val, ok

    red_side, ok_r = sample(polarity * off_px)
    clear_side, ok_c = sample(-polarity * 1.25 * off_px)
    return float(np.mean(red_side * (1.0 - clear_side) * (ok_r & ok_c)))


def _refine(redf: np.ndarray, p: Params, polarity: float, allowed: Callable[[Params], bool]
            ) -> tuple[Params, float]:
    """Coordinate ascent of the edge score from ``p`` (steps halved three times)."""
    best, score = p, _edge_score(redf, p, polarity)
    steps = [max(1.0, 0.03 * p[2]), max(1.0, 0.03 * p[2]), max(1.0, 0.03 * p[2]), max(0.5, 0.03 * p[3]), 2.0]
    for _ in range(3):
        improved = True
        while improved:
            improved = False
            for k in range(5):
                for sgn in (1.0, -1.0):
                    q = list(best)
                    q[k] += sgn * steps[k]
                    cand: Params = (q[0], q[1], q[2], q[3], q[4])
                    if not allowed(cand):
                        continue
                    sc = _edge_score(redf, cand, polarity)
                    if sc > score + 1e-9:
                        best, score, improved = cand, sc, True
        steps = [0.5 * v for v in steps]
    return best, score


def _proposals(outlines: list[np.ndarray], rng: np.random.Generator, count: int) -> list[Params]:
    """Ellipses through five points of the red mask's outlines (half of them from one arc)."""
    weights = np.array([len(c) for c in outlines], dtype=np.float64)
    weights /= weights.sum()
    out: list[Params] = []
    for _ in range(count):
        c = outlines[int(rng.choice(len(outlines), p=weights))]
        if rng.random() < 0.5:
            pts = c[rng.choice(len(c), 5, replace=False)].astype(np.float32)
        else:
            # five points of one arc of the outline: a ring's edge cut by a painted line (the
            # board's square seen through the ring) is still a clean arc
            span = int(rng.integers(max(5, len(c) // 6), len(c) + 1))
            start = int(rng.integers(0, len(c)))
            idx = (start + np.sort(rng.choice(span, 5, replace=False))) % len(c)
            pts = c[idx].astype(np.float32)
        p = _ellipse_through(pts.astype(np.float64))
        if p is not None:
            out.append(p)
    return out


def _ellipse_through(pts: np.ndarray) -> Params | None:
    """The ellipse through five points (float64 (5, 2)), canonical as ``_canonical``'s, or None
    when they make none (a hyperbola, a line pair, nearly collinear points). The conic is the null
    space of the 5 x 6 design matrix on normalised points: deterministic, where OpenCV's fit of an
    ill-posed sample does not even repeat from one call to the next."""
    mean = pts.mean(axis=0)
    spread = float(pts.std())
    if spread < 1e-6:
        return None
    q = (pts - mean) / spread
    x, y = q[:, 0], q[:, 1]
    design = np.stack([x * x, x * y, y * y, x, y, np.ones_like(x)], axis=1)
    _, sv, vt = np.linalg.svd(design)
    if sv[-1] < 1e-6 * sv[0]:
        return None  # the points fix no single conic
    ca, cb, cc, cd, ce, cf = vt[-1]
    det = 4.0 * ca * cc - cb * cb
    if det <= 1e-12:
        return None
    x0 = (cb * ce - 2.0 * cc * cd) / det
    y0 = (cb * cd - 2.0 * ca * ce) / det
    f0 = ca * x0 * x0 + cb * x0 * y0 + cc * y0 * y0 + cd * x0 + ce * y0 + cf
    evals, evecs = np.linalg.eigh(np.array([[ca, cb / 2.0], [cb / 2.0, cc]]))
    if f0 == 0.0 or np.any(-f0 / evals <= 0.0):
        return None
    axes = np.sqrt(-f0 / evals) * spread
    if float(axes.min()) < _MIN_SPREAD_PX:
        return None
    # the axis nearer the image's horizontal is the "width"
    k = int(np.argmax(np.abs(evecs[0, :])))
    vx, vy = evecs[0, k], evecs[1, k]
    ang = math.degrees(math.atan2(vy, vx))
    ang = (ang + 90.0) % 180.0 - 90.0
    return (float(mean[0] + x0 * spread), float(mean[1] + y0 * spread), float(axes[k]), float(axes[1 - k]), ang)


def find_rim(background_bgr: np.ndarray, *, ball_radius_px: float | None = None, seed: int = 0
             ) -> RimEllipse | None:
    """The ring's inner edge in a still image of the scene (the clip's background), or None when
    nothing ring-like scores at least ``MIN_SCORE``. Pixels of the image given; deterministic for a
    given ``seed``.

    The hole is found first (inner-edge score). Seen nearly edge-on (the phone at the ring's
    height) the hole is a sliver shorter than the ring, its ends hidden by the rod itself, so a
    thin hole is widened to the ring's outer edge found around it (outer-edge score), less the
    rod's share of it.

    ``ball_radius_px``, the ball's apparent radius when it is known (the ball finder's), keeps the
    ring to a plausible size for it: a ball at the ring is about half its half-width (0.525), nearer
    the camera up to its half-width, farther down to a third (``BALL_RING_RANGE``).
    """
    hgt, wid = background_bgr.shape[:2]
    red = red_mask(background_bgr)
    red = cv2.morphologyEx(red, cv2.MORPH_OPEN, np.ones((2, 2), np.uint8))
    redf = cv2.GaussianBlur(red.astype(np.float32), (3, 3), 0)
    contours, _ = cv2.findContours(red, cv2.RETR_LIST, cv2.CHAIN_APPROX_NONE)
    outlines = [c.reshape(-1, 2) for c in contours if len(c) >= 20]
    if not outlines:
        return None
    props = _proposals(outlines, np.random.default_rng(seed), _PROPOSALS)

    a_lo, a_hi = _WIDTH_RANGE[0] * wid / 2, _WIDTH_RANGE[1] * wid / 2
    if ball_radius_px is not None and ball_radius_px > 0:
        a_lo = max(a_lo, ball_radius_px / BALL_RING_RANGE[1])
        a_hi = min(a_hi, ball_radius_px / BALL_RING_RANGE[0])

    def shape_ok(p: Params) -> bool:
        cx, cy, a, b, ang = p
        return (abs(ang) <= _MAX_TILT_DEG and b <= _MAX_ASPECT * a and 0 <= cx < wid and 0 <= cy < hgt
                and _WIDTH_RANGE[0] * wid / 2 <= a <= a_hi)

    def hole_ok(p: Params) -> bool:
        # a thin hole may be narrower than the ring it is the hole of (widened below)
        return shape_ok(p) and p[2] >= (_THIN_HOLE_WIDTH * a_lo if p[3] < _THIN_HOLE * p[2] else a_lo)

    scored = sorted(((_edge_score(redf, p, 1.0), p) for p in props if hole_ok(p)), reverse=True)
    best: RimEllipse | None = None
    for _, start in _distinct(scored, _CANDIDATES):
        hole, score = _refine(redf, start, 1.0, hole_ok)
        if score < MIN_SCORE or (best is not None and score <= best.score):
            continue
        ring = _widen(redf, props, hole, score, a_hi)
        if ring is not None and a_lo <= ring.half_width_px <= a_hi:
            best = ring
    return best


def _distinct(scored: list[tuple[float, Params]], count: int) -> list[tuple[float, Params]]:
    """The best ``count`` proposals that are not the same ellipse twice (centres apart by a fifth
    of the width, or widths by a fifth)."""
    out: list[tuple[float, Params]] = []
    for sc, p in scored:
        if all(math.hypot(p[0] - q[0], p[1] - q[1]) > 0.2 * q[2] or abs(p[2] - q[2]) > 0.2 * q[2] for _, q in out):
            out.append((sc, p))
            if len(out) == count:
                break
    return out


def _widen(redf: np.ndarray, props: list[Params], hole: Params, score: float, a_hi: float) -> RimEllipse | None:
    """The ring whose hole ``hole`` is: the hole itself, or for a thin hole the outer edge found
    around it less the rod's share (None when that edge is not found)."""
    cx, cy, a, b, ang = hole
    if b >= _THIN_HOLE * a:
        return RimEllipse(cx=cx, cy=cy, half_width_px=a, half_height_px=b, angle_deg=ang, score=score, source="image")

    def around(p: Params) -> bool:
        return (abs(p[0] - cx) <= 0.5 * a and abs(p[1] - cy) <= max(3.0, b) + 0.1 * a
                and a <= p[2] <= min(2.5 * a, a_hi / _ROD_SHARE)
                and b <= p[3] <= b + 0.5 * a and abs(p[4]) <= _MAX_TILT_DEG)

    start: Params = (cx, cy, a + 2.0, b + 2.0, ang)
    outer = [(_edge_score(redf, p, -1.0), p) for p in props if around(p)]
    outer.append((_edge_score(redf, start, -1.0), start))
    ring, oscore = _refine(redf, max(outer)[1], -1.0, around)
    if oscore < MIN_SCORE:
        return RimEllipse(cx=cx, cy=cy, half_width_px=a, half_height_px=b, angle_deg=ang, score=score, source="image")
    ocx, ocy, oa, ob, oang = ring
    inner_a = _ROD_SHARE * oa
    return RimEllipse(cx=ocx, cy=ocy, half_width_px=inner_a, half_height_px=max(b, ob - (oa - inner_a)),
                      angle_deg=oang, score=min(score, oscore), source="image")


def rim_from_pose(pose: CameraPose, rim_centre_m: np.ndarray, radius_m: float = RIM_INNER_RADIUS_M
                  ) -> RimEllipse:
    """The ring's inner circle (horizontal, centre ``rim_centre_m`` in world metres, Y up) imaged by
    the calibrated camera, as the ellipse through 72 projected points (full-frame pixels)."""
    c = np.asarray(rim_centre_m, dtype=np.float64).reshape(3)
    th = np.linspace(0.0, 2.0 * math.pi, 72, endpoint=False)
    world = np.stack([c[0] + radius_m * np.cos(th), np.full_like(th, c[1]), c[2] + radius_m * np.sin(th)], axis=1)
    uv = np.asarray(project_points(pose, world), dtype=np.float32).reshape(-1, 2)
    p = _canonical(cv2.fitEllipse(uv))
    if p is None:
        raise ValueError("the rim projects to a degenerate ellipse (the camera is in the rim's plane)")
    cx, cy, a, b, ang = p
    return RimEllipse(cx=cx, cy=cy, half_width_px=a, half_height_px=b, angle_deg=ang, score=1.0,
                      source="calibration")
