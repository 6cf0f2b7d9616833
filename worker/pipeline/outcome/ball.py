"""The ball near the ring, found by its motion against the clip's background and its colour.

A rim clip holds one ball moving near a still ring. Each (stabilised) frame is compared with the
background (the per-pixel median of the frames: the ball, always moving, is absent from it); pixels
that differ AND have a ball's colour are grouped into blobs; a blob of a plausible size for a ball
at the ring (``BALL_TO_RING`` ring half-widths, from a third to twice that) is a candidate. One
candidate per frame (or none) is then chosen by a Viterbi pass that prefers good blobs joined by
short steps, so a hand at the frame's edge or a swinging net does not take the ball's place.

``track_from_observations`` takes the engine's own tracked ball instead (the classic detector's
observations) for a clip analysed with the whole pipeline.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import cv2
import numpy as np

from worker.pipeline.outcome.model import BALL_TO_RING, BallTrack, RimEllipse
from worker.pipeline.types import Observation

#: a pixel moves when a channel differs from the background by more than this (0..255)
MOTION_THRESHOLD = 28
#: ball colour: OpenCV hues of orange to brown (wrapping at red), with floors on saturation and value
BALL_HUES = ((0, 25), (170, 180))
BALL_SAT_MIN = 50
BALL_VAL_MIN = 30
#: candidate radius range in expected ball radii (nearer the camera than the ring: larger)
RADIUS_RANGE = (0.3, 3.0)
#: the expected radius without a ring, as a fraction of the image's height (the rim clips' balls
#: are 4-11 % of it)
GENERIC_RADIUS = 0.07
#: candidates kept per frame
_PER_FRAME = 3
#: Viterbi costs: a frame without the ball costs as much as a candidate of this score, and each
#: step costs this much per expected radius of movement
_MISS_SCORE = 0.25
_STEP_COST = 0.08
#: the largest step between consecutive sightings, expected radii per frame
_MAX_STEP = 3.5
#: one ball does not change its apparent size by more than this between sightings
_MAX_SIZE_JUMP = 1.6
#: ... and the cost of a change of apparent size (per unit of log radius)
_SIZE_COST = 0.5


def ball_colour_mask(image_bgr: np.ndarray) -> np.ndarray:
    """bool (H, W): pixels with a basketball's colour (orange, brown, dull red)."""
    hsv = cv2.cvtColor(image_bgr, cv2.COLOR_BGR2HSV)
    h, s, v = hsv[..., 0], hsv[..., 1], hsv[..., 2]
    hue = np.zeros(h.shape, dtype=bool)
    for lo, hi in BALL_HUES:
        hue |= (h >= lo) & (h <= hi)
    return hue & (s >= BALL_SAT_MIN) & (v >= BALL_VAL_MIN)


def motion_mask(frame_bgr: np.ndarray, background_bgr: np.ndarray, threshold: float = MOTION_THRESHOLD,
                background_blurred: bool = False) -> np.ndarray:
    """bool (H, W): pixels that differ from the background (largest channel difference; pass
    ``background_blurred`` when the background has had the same 3x3 blur already)."""
    a = cv2.GaussianBlur(frame_bgr, (3, 3), 0)
    b = background_bgr if background_blurred else cv2.GaussianBlur(background_bgr, (3, 3), 0)
    d0, d1, d2 = cv2.split(cv2.absdiff(a, b))
    return np.asarray(cv2.max(cv2.max(d0, d1), d2) > threshold)


Box = tuple[int, int, int, int]


def _candidates(frame: np.ndarray, background: np.ndarray, r_exp: float, box: Box | None = None
                ) -> list[tuple[float, float, float, float]]:
    """(u, v, radius, score) of the ball-like moving blobs in one frame, best first (only inside
    ``box`` (x0, y0, x1, y1), the real pixels of a stabilised frame, when given). ``background`` is
    the blurred background (3x3 Gaussian)."""
    m = (motion_mask(frame, background, background_blurred=True) & ball_colour_mask(frame)).astype(np.uint8)
    if box is not None:
        x0, y0, x1, y1 = box
        keep = np.zeros_like(m)
        keep[y0:y1, x0:x1] = 1
        m &= keep
    k = max(3, int(round(0.35 * r_exp)) | 1)
    m = cv2.morphologyEx(m, cv2.MORPH_CLOSE, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k)))
    m = cv2.morphologyEx(m, cv2.MORPH_OPEN, np.ones((3, 3), np.uint8))
    n, labels, stats, cent = cv2.connectedComponentsWithStats(m, connectivity=8)
    out: list[tuple[float, float, float, float]] = []
    min_area = math.pi * (RADIUS_RANGE[0] * r_exp) ** 2
    for i in range(1, n):
        area = float(stats[i, cv2.CC_STAT_AREA])
        if area < min_area:
            continue
        x, y, w, h = (int(stats[i, j]) for j in (cv2.CC_STAT_LEFT, cv2.CC_STAT_TOP, cv2.CC_STAT_WIDTH,
                                                 cv2.CC_STAT_HEIGHT))
        comp = (labels[y:y + h, x:x + w] == i).astype(np.uint8)
        dist = cv2.distanceTransform(comp, cv2.DIST_L2, 3)
        r_in = float(dist.max())
        r_eq = math.sqrt(area / math.pi)
        if not RADIUS_RANGE[0] * r_exp <= r_eq <= RADIUS_RANGE[1] * r_exp:
            continue
        # a disk: its inscribed circle is nearly its equivalent circle; an arm or a net is thinner
        roundness = min(1.0, r_in / max(r_eq, 1e-6))
        size = math.exp(-math.log(r_eq / (1.3 * r_exp)) ** 2 / (2 * 0.7**2))
        cu, cv_ = float(cent[i, 0]), float(cent[i, 1])
        out.append((cu, cv_, r_eq, roundness * size))
    out.sort(key=lambda c: -c[3])
    return out[:_PER_FRAME]


def _viterbi(cands: list[list[tuple[float, float, float, float]]], r_exp: float) -> list[int]:
    """Chosen candidate index per frame (-1: none)."""
    n = len(cands)
    if n == 0:
        return []
    # state k of frame t: candidate k, or the last state (none)
    costs: list[np.ndarray] = []
    back: list[np.ndarray] = []
    for t in range(n):
        m = len(cands[t])
        node = np.array([-c[3] for c in cands[t]] + [-_MISS_SCORE])
        if t == 0:
            costs.append(node)
            back.append(np.full(m + 1, -1))
            continue
        prev = cands[t - 1]
        pc = costs[-1]
        cur = np.empty(m + 1)
        bk = np.empty(m + 1, dtype=np.int64)
        for j in range(m + 1):
            best, arg = math.inf, len(prev)
            for i in range(len(prev) + 1):
                if i < len(prev) and j < m:
                    step = math.hypot(cands[t][j][0] - prev[i][0], cands[t][j][1] - prev[i][1]) / r_exp
                    if step > _MAX_STEP:
                        continue
                    tc = _STEP_COST * step + _SIZE_COST * abs(math.log(cands[t][j][2] / prev[i][2]))
                else:
                    tc = 0.0
                c = pc[i] + tc
                if c < best:
                    best, arg = c, i
            cur[j] = best + node[j]
            bk[j] = arg
        costs.append(cur)
        back.append(bk)
    state = int(np.argmin(costs[-1]))
    path = [0] * n
    for t in range(n - 1, -1, -1):
        path[t] = state if state < len(cands[t]) else -1
        if t > 0:
            state = int(back[t][state])
    return path


def _one_ball(rows: list[tuple[float, ...]], r_exp: float) -> list[tuple[float, ...]]:
    """The sightings that one ball can have made: runs are cut where a step (over a gap of frames)
    is longer than ``_MAX_STEP`` radii per frame, then the run of the largest summed score (a
    ball, not a long run of net flicker) is extended with the runs before and after it that it can
    reach."""
    if len(rows) < 2:
        return rows
    runs: list[list[tuple[float, ...]]] = [[rows[0]]]
    for r in rows[1:]:
        p = runs[-1][-1]
        if _reachable(p, r, r_exp):
            runs[-1].append(r)
        else:
            runs.append([r])
    core = max(range(len(runs)), key=lambda i: sum(r[5] for r in runs[i]))
    out = list(runs[core])
    for run in runs[core + 1:]:
        if _reachable(out[-1], run[0], r_exp):
            out.extend(run)
    for run in reversed(runs[:core]):
        if _reachable(run[-1], out[0], r_exp):
            out[:0] = run
    return out


def _reachable(a: tuple[float, ...], b: tuple[float, ...], r_exp: float) -> bool:
    gap = min(4.0, max(1.0, float(b[0] - a[0])))
    if max(a[4], b[4]) > _MAX_SIZE_JUMP * min(a[4], b[4]):
        return False
    return math.hypot(b[2] - a[2], b[3] - a[3]) <= _MAX_STEP * r_exp * gap


def expected_radius(rim: RimEllipse | None, image_height: int) -> float:
    """The ball's expected apparent radius, pixels: a ball at the ring's depth when the ring is
    known, else a generic ``GENERIC_RADIUS`` of the image's height (a rim clip's ball)."""
    if rim is not None:
        return BALL_TO_RING * rim.half_width_px
    return GENERIC_RADIUS * image_height


def find_ball(frames: Sequence[np.ndarray], background: np.ndarray, expected_radius_px: float,
              frame_indices: Sequence[int], times_s: Sequence[float], *, boxes: Sequence[Box] | None = None,
              min_score: float = 0.25) -> BallTrack:
    """The ball in each frame where it is seen (pixels of the images given: work scale).

    Args:
        frames: BGR images, stabilised onto the background's frame.
        background: the scene without the ball (BGR, same size).
        expected_radius_px: the ball's expected radius (``expected_radius``), pixels.
        frame_indices, times_s: the video's frame number and time of each image.
        boxes: per frame, the part holding real pixels (``stabilise.valid_box``); None: all.
        min_score: a chosen candidate scoring below this is dropped.
    """
    r_exp = float(expected_radius_px)
    blurred = cv2.GaussianBlur(background, (3, 3), 0)
    cands = [_candidates(f, blurred, r_exp, None if boxes is None else boxes[t]) for t, f in enumerate(frames)]
    path = _viterbi(cands, r_exp)
    rows: list[tuple[float, ...]] = [(float(frame_indices[t]), float(times_s[t]), *cands[t][k])
                                     for t, k in enumerate(path) if k >= 0 and cands[t][k][3] >= min_score]
    rows = _one_ball(rows, r_exp)
    if not rows:
        return BallTrack.empty()
    arr = np.array(rows, dtype=np.float64)
    return BallTrack(frames=arr[:, 0].astype(np.int64), times_s=arr[:, 1], uv=arr[:, 2:4], radius_px=arr[:, 4],
                     score=arr[:, 5], source="motion")


def track_from_observations(observations: Sequence[Observation]) -> BallTrack:
    """The engine's tracked ball (detected frames only; Kalman bridges are not sightings)."""
    obs = sorted((o for o in observations if o.source == "detected"), key=lambda o: o.frame)
    if not obs:
        return BallTrack.empty("observations")
    return BallTrack(frames=np.array([o.frame for o in obs], dtype=np.int64),
                     times_s=np.array([o.time_s for o in obs]),
                     uv=np.array([[o.u, o.v] for o in obs]),
                     radius_px=np.array([o.radius_px for o in obs]),
                     score=np.array([o.score for o in obs]), source="observations")


def background_without_ball(frames: Sequence[np.ndarray], background: np.ndarray, track: BallTrack,
                            frame_indices: Sequence[int], max_share: float = 0.3) -> np.ndarray | None:
    """The background again, without the ball where the first one has it: a ball that rests in one
    place for a good part of the clip (on the ring, against the board) is in the per-pixel median.
    Pixels the ball's sightings (work pixels, 1.3 radii) cover in more than ``max_share`` of the
    frames take the median of the frames where it does not cover them. None when no pixel is
    covered that often (the first background stands)."""
    if track.size == 0 or not frames:
        return None
    h, w = background.shape[:2]
    pos = {int(fi): t for t, fi in enumerate(frame_indices)}
    cover = np.zeros((len(frames), h, w), dtype=np.uint8)
    for (u, v), r, fi in zip(track.uv, track.radius_px, track.frames, strict=True):
        t = pos.get(int(fi))
        if t is not None:
            cv2.circle(cover[t], (int(round(u)), int(round(v))), int(math.ceil(1.3 * r)), 1, -1)
    share = cover.mean(axis=0)
    hot = share > max_share
    if not hot.any():
        return None
    stack = np.stack(frames).astype(np.float32)
    ys, xs = np.nonzero(hot)
    vals = stack[:, ys, xs, :]
    vals[cover[:, ys, xs].astype(bool)] = np.nan
    with np.errstate(all="ignore"):
        med = np.nanmedian(vals, axis=0)
    ok = np.all(np.isfinite(med), axis=1)
    out = background.copy()
    out[ys[ok], xs[ok]] = np.clip(med[ok], 0, 255).astype(np.uint8)
    return out
