"""ReleaseRelationNet inference (onnxruntime): refine a release candidate from the hand and the ball.

The study's Section 4.4.2. For each frame ``t`` of a window around the candidate release (10 frames
before to 5 after), four patches are cut: around the shooting wrist at ``t`` and ``t - 1`` and around
the ball at ``t`` and ``t - 1``; the network scores each frame pair with the probability that the ball
has left the hand by frame ``t``. The refined release is the frame with the largest positive score
step ``s(t) - s(t - 1)``.

Patch geometry (a choice of ours, stated because the study leaves it open):

- both patches of a pair are cut around the position AT ``t`` (the same window in both frames), so
  the motion between ``t - 1`` and ``t`` shows as a displacement inside the patch (two-stream style);
- the window side is ``PATCH_SCALE`` ball radii (the ball's apparent radius at ``t``), resampled to
  96 x 96, so the network sees the same picture whatever the camera distance and resolution.

Input tensor ``pairs``: float32 (N, 12, 96, 96) = hand_t, hand_t-1, ball_t, ball_t-1 (3 BGR channels
each), each patch normalised by its own mean and spread (lighting and exposure invariance).
Output ``score``: float32 (N, 1), in [0, 1].

The network is trained by ``worker/train`` (PyTorch, an optional extra); at run time only the ONNX
file and onnxruntime are needed.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from worker.pipeline.errors import ModelError
from worker.pipeline.onnx_session import SHIPPED_MODELS_DIR, open_session
from worker.pipeline.types import Flight, Release, WristTrack

log = logging.getLogger(__name__)

PATCH_PX = 96            # network input side
PATCH_SCALE = 6.0        # patch window side in ball radii (3 ball diameters)
MIN_WINDOW_PX = 24.0     # never cut a window smaller than this (tiny, far balls)
WINDOW_BEFORE = 10       # frames scored before the candidate...
WINDOW_AFTER = 5         # ...and after it (the study's window)
INPUT_NAME = "pairs"
OUTPUT_NAME = "score"
IN_CHANNELS = 12
TRUST_GAP = 30           # kinematic and wrist candidates up to this many frames apart are both covered
STEP_MIN = 0.3           # a step below this is "unsure": the fallback stands (validation: 0.3 keeps the worst error at 2 frames)
LOW_BEFORE = 0.35        # mean score before the step must be below this...
HIGH_AFTER = 0.65        # ...and after it above this, or the net is unsure
HAND_REACH_R = 3.25      # a wrist farther than this (ball radii) from the ball's centre is not holding it
DEFAULT_MODEL = SHIPPED_MODELS_DIR / "release_net.onnx"


def window_px(radius_px: float) -> float:
    """Side (pixels) of the square window cut around a point for a ball of ``radius_px``."""
    r = radius_px if math.isfinite(radius_px) and radius_px > 0 else MIN_WINDOW_PX / PATCH_SCALE
    return max(MIN_WINDOW_PX, PATCH_SCALE * r)


def crop_patch(frame_bgr: np.ndarray, centre_uv: Sequence[float] | np.ndarray, side_px: float,
               size: int = PATCH_PX) -> np.ndarray:
    """A square window of ``side_px`` pixels centred on ``centre_uv``, resampled to ``size`` x ``size``.

    Args:
        frame_bgr: uint8 (H, W, 3).
        centre_uv: (2,) pixels (sub-pixel allowed; outside the image is fine: borders replicate).
        side_px: window side in source pixels.
        size: output side.

    Returns:
        uint8 (size, size, 3).
    """
    s = side_px / size
    u, v = float(centre_uv[0]), float(centre_uv[1])
    # output pixel (x, y) samples source (u + (x - (size-1)/2) s, v + (y - (size-1)/2) s)
    m = np.array([[s, 0.0, u - s * (size - 1) / 2.0], [0.0, s, v - s * (size - 1) / 2.0]])
    interp = cv2.INTER_AREA if s > 1.0 else cv2.INTER_LINEAR
    return cv2.warpAffine(frame_bgr, m, (size, size), flags=interp | cv2.WARP_INVERSE_MAP,
                          borderMode=cv2.BORDER_REPLICATE)


def pair_patches(frame_t: np.ndarray, frame_prev: np.ndarray, wrist_uv: Sequence[float] | np.ndarray,
                 ball_uv: Sequence[float] | np.ndarray, ball_radius_px: float, scale: float = 1.0) -> np.ndarray:
    """The four patches of one frame pair: uint8 (4, 96, 96, 3) = hand_t, hand_t-1, ball_t, ball_t-1.

    ``scale`` multiplies the window side (training jitters it; inference uses 1).
    """
    side = window_px(ball_radius_px) * scale
    return np.stack([crop_patch(frame_t, wrist_uv, side), crop_patch(frame_prev, wrist_uv, side),
                     crop_patch(frame_t, ball_uv, side), crop_patch(frame_prev, ball_uv, side)])


def to_input(patches: np.ndarray) -> np.ndarray:
    """Network input from patches.

    Args:
        patches: uint8 (N, 4, 96, 96, 3) as from :func:`pair_patches`.

    Returns:
        float32 (N, 12, 96, 96): each patch minus its mean, over its standard deviation (+ 8 grey
        levels, so flat patches are not blown up to noise).
    """
    x = np.asarray(patches, dtype=np.float32)
    if x.ndim != 5 or x.shape[1:] != (4, PATCH_PX, PATCH_PX, 3):
        raise ValueError(f"patches must be (N, 4, {PATCH_PX}, {PATCH_PX}, 3), got {x.shape}")
    mean = x.mean(axis=(2, 3, 4), keepdims=True)
    std = x.std(axis=(2, 3, 4), keepdims=True)
    x = (x - mean) / (std + 8.0)
    n = x.shape[0]
    return np.ascontiguousarray(x.transpose(0, 1, 4, 2, 3).reshape(n, IN_CHANNELS, PATCH_PX, PATCH_PX))


class ReleaseNet:
    """A loaded ReleaseRelationNet ONNX model (onnxruntime, CPU).

    Raises:
        ModelError: the file is missing, not ONNX, or not this network's input/output layout.
    """

    def __init__(self, model_path: str | Path | None = None) -> None:
        path = Path(model_path) if model_path is not None else DEFAULT_MODEL
        # One thread: a handful of patches per shot; threads cost more than they save.
        self._session = open_session(path, "release model", "run 'monoshot models install' or train one "
                                     "with 'monoshot train-release --data DIR --out model.onnx'", threads=1)
        ins, outs = self._session.get_inputs(), self._session.get_outputs()
        shape = list(ins[0].shape) if len(ins) == 1 else []
        if len(ins) != 1 or ins[0].name != INPUT_NAME or len(shape) != 4 or \
                [d for d in shape[1:]] != [IN_CHANNELS, PATCH_PX, PATCH_PX]:
            raise ModelError(f"release model '{path}': expected one input '{INPUT_NAME}' [N, {IN_CHANNELS}, "
                             f"{PATCH_PX}, {PATCH_PX}], got {[(i.name, i.shape) for i in ins]}")
        if len(outs) != 1 or outs[0].name != OUTPUT_NAME:
            raise ModelError(f"release model '{path}': expected one output '{OUTPUT_NAME}', got "
                             f"{[o.name for o in outs]}")
        self.path = path

    def scores(self, x: np.ndarray) -> np.ndarray:
        """Release scores float64 (N,) in [0, 1] for network inputs float32 (N, 12, 96, 96)."""
        if x.shape[0] == 0:
            return np.zeros(0)
        out = self._session.run([OUTPUT_NAME], {INPUT_NAME: np.ascontiguousarray(x, dtype=np.float32)})[0]
        return np.asarray(out, dtype=np.float64).reshape(-1)


_CACHE: dict[str, ReleaseNet] = {}


def load_release_net(model_path: str | Path | None = None) -> ReleaseNet:
    """A cached :class:`ReleaseNet` (one session per file per process)."""
    key = str(Path(model_path).resolve()) if model_path is not None else str(DEFAULT_MODEL)
    net = _CACHE.get(key)
    if net is None:
        net = ReleaseNet(model_path)
        _CACHE[key] = net
    return net


@dataclass(frozen=True)
class ScoreStep:
    """The score-step rule's answer.

    Attributes:
        frame: the frame with the largest positive step (None: no positive step).
        step: that step's size (0 when none).
        low_before, high_after: mean score before and from that frame (NaN when none).
        sure: the step is large and the scores sit low before it and high after it.
    """

    frame: int | None
    step: float
    low_before: float
    high_after: float
    sure: bool


def score_step(frames: Sequence[int] | np.ndarray, scores: Sequence[float] | np.ndarray) -> ScoreStep:
    """The largest positive score step between consecutive frames.

    Args:
        frames: int (N,) increasing frame indices of the scored pairs (gaps allowed: a step is only
            taken between frames one apart).
        scores: (N,) scores in [0, 1].

    Returns:
        :class:`ScoreStep`; ``frame`` is the later frame of the best step.
    """
    f = np.asarray(frames, dtype=np.int64)
    s = np.asarray(scores, dtype=np.float64)
    if f.shape != s.shape or f.ndim != 1:
        raise ValueError("frames and scores must be 1-D of the same length")
    best_k, best = -1, 0.0
    for k in range(1, f.size):
        if f[k] - f[k - 1] != 1:
            continue
        d = float(s[k] - s[k - 1])
        if d > best:
            best_k, best = k, d
    if best_k < 0:
        return ScoreStep(None, 0.0, float("nan"), float("nan"), False)
    low = float(np.mean(s[:best_k]))
    high = float(np.mean(s[best_k:]))
    sure = best >= STEP_MIN and low <= LOW_BEFORE and high >= HIGH_AFTER
    return ScoreStep(int(f[best_k]), best, low, high, sure)


def _interp_track(frames: np.ndarray, values: np.ndarray, f: int) -> np.ndarray | None:
    """Linear interpolation of a (N, C) track at frame f; None outside [frames[0], frames[-1]]."""
    if frames.size == 0 or f < frames[0] or f > frames[-1]:
        return None
    return np.array([np.interp(f, frames, values[:, c]) for c in range(values.shape[1])])


def ball_track(flight: Flight, first_frame: int, fit_samples: int = 6) -> tuple[np.ndarray, np.ndarray]:
    """Ball (u, v, radius_px) per frame from the flight, extended back to ``first_frame``.

    When the tracker picked the ball up only at (or after) the release, the frames before its first
    observation still need a ball patch: a quadratic through the first ``fit_samples`` observations
    extrapolates the centre (a few pixels off at most over a handful of frames, well inside a window
    six radii wide).

    Returns:
        (frames int (M,), values float64 (M, 3)) sorted by frame.
    """
    obs = [o for o in flight.observations if math.isfinite(o.u) and math.isfinite(o.v)]
    bf = np.array([o.frame for o in obs], dtype=np.int64)
    bv = np.array([[o.u, o.v, o.radius_px if math.isfinite(o.radius_px) else np.nan] for o in obs]).reshape(-1, 3)
    if bf.size == 0:
        return bf, bv
    good_r = np.isfinite(bv[:, 2])
    bv[~good_r, 2] = float(np.median(bv[good_r, 2])) if np.any(good_r) else MIN_WINDOW_PX / PATCH_SCALE
    if first_frame < bf[0] and bf.size >= 3:
        n = min(fit_samples, bf.size)
        f0 = bf[:n].astype(np.float64)
        deg = 2 if n >= 4 else 1
        ext = np.arange(first_frame, bf[0], dtype=np.int64)
        cu = np.polyfit(f0, bv[:n, 0], deg)
        cv = np.polyfit(f0, bv[:n, 1], deg)
        # the radius of the first samples' median: the first alone may be a blurred one, 10 % large
        extra = np.stack([np.polyval(cu, ext), np.polyval(cv, ext), np.full(ext.size, float(np.median(bv[:n, 2])))],
                         axis=1)
        bf = np.concatenate([ext, bf])
        bv = np.concatenate([extra, bv])
    return bf, bv


def window_scores(flight: Flight, wrist: WristTrack, read_frame: Callable[[int], np.ndarray],
                  net: ReleaseNet, centre_frame: int, before: int = WINDOW_BEFORE,
                  after: int = WINDOW_AFTER) -> tuple[np.ndarray, np.ndarray]:
    """Scores of the frame pairs (t - 1, t) for t in [centre - before, centre + after].

    Frames where the ball (tracked observation, interpolated over gaps) or a confident wrist is not
    known are left out.

    Returns:
        (frames int (M,), scores float64 (M,)).
    """
    bf, bv = ball_track(flight, first_frame=centre_frame - before)
    wf = np.asarray(wrist.frames, dtype=np.int64).reshape(-1)
    wuv = np.asarray(wrist.uv, dtype=np.float64).reshape(-1, 2)
    wc = np.asarray(wrist.conf, dtype=np.float64).reshape(-1)
    keep = (wc >= 0.3) & np.all(np.isfinite(wuv), axis=1)
    wf, wuv = wf[keep], wuv[keep]
    cache: dict[int, np.ndarray] = {}

    def frame(i: int) -> np.ndarray:
        if i not in cache:
            cache[i] = read_frame(i)
        return cache[i]

    frames, patches = [], []
    for t in range(centre_frame - before, centre_frame + after + 1):
        if t < 1:
            continue
        b = _interp_track(bf, bv, t)
        w = _interp_track(wf, wuv, t)
        if b is None or w is None or not np.all(np.isfinite(b)):
            continue
        patches.append(pair_patches(frame(t), frame(t - 1), w, b[:2], float(b[2])))
        frames.append(t)
    if not frames:
        return np.zeros(0, dtype=np.int64), np.zeros(0)
    return np.asarray(frames, dtype=np.int64), net.scores(to_input(np.stack(patches)))


def reach_frame(flight: Flight, wrist: WristTrack | None, reach_r: float = HAND_REACH_R,
                min_conf: float = 0.3) -> int | None:
    """The first frame the ball has surely left the hand (see :func:`_reach`); None when unknown."""
    r = _reach(flight, wrist, reach_r, min_conf)
    return None if r is None else r[0]


def _reach(flight: Flight, wrist: WristTrack | None, reach_r: float = HAND_REACH_R,
           min_conf: float = 0.3) -> tuple[int, int] | None:
    """The first frame the ball has surely left the hand: the wrist beyond the hand's reach.

    A hand holds the ball with its fingertips on the ball's surface, so its wrist is at most one ball
    radius plus a hand's length from the ball's centre: a large adult hand (wrist to fingertips, 20.5
    cm, 95th percentile) is 1.72 radii of a size 7 ball (11.9 cm), so 2.72 radii; ``reach_r`` = 3.25
    adds half a radius for the pose model's and the ball's position errors. The first frame of the
    wrist's last stay beyond ``reach_r`` ball radii (at least 2 frames, after its last frame within
    reach) is a frame the ball is already free in: an upper bound on the release. (The study's
    trigger, 2 radii in ``release.find_release``, fires while a real hand still pushes: a real wrist
    sits 1.5 to 3 radii from the centre while holding; on the real clips 2.4 and 2.8 to 3.0 radii in
    the last held frame, 3.5 and 4.5 to 4.8 in the first free one, docs/release-model.md.) The ball
    before the flight's first observation is extrapolated (at most ``WINDOW_BEFORE`` frames,
    :func:`ball_track`).

    Returns:
        (that frame, the wrist's last frame within reach before it), or None (no wrist, never within
        reach, or not beyond it in 2 frames after its last frame within it).
    """
    if wrist is None or len(flight.observations) == 0:
        return None
    wf = np.asarray(wrist.frames, dtype=np.int64).reshape(-1)
    wuv = np.asarray(wrist.uv, dtype=np.float64).reshape(-1, 2)
    wc = np.asarray(wrist.conf, dtype=np.float64).reshape(-1)
    if wf.size == 0:
        return None
    first_obs = min(o.frame for o in flight.observations)
    bf, bv = ball_track(flight, first_frame=max(int(wf.min()), first_obs - WINDOW_BEFORE))
    ball = {int(f): b for f, b in zip(bf, bv, strict=True)}
    far: dict[int, bool] = {}
    for f, p, c in zip(wf, wuv, wc, strict=True):
        b = ball.get(int(f))
        if b is None or c < min_conf or not np.all(np.isfinite(p)) or not np.all(np.isfinite(b)):
            continue
        far[int(f)] = float(np.hypot(p[0] - b[0], p[1] - b[1])) > reach_r * float(b[2])
    # After the release the ball only gets farther from the hand: the bound is the first frame of the
    # last run of frames beyond the reach (at least 2), after the last frame within it. A wrist error
    # that trips the reach while the ball is held is followed by a frame within it again: ignored.
    near = [f for f in far if not far[f]]
    if not near:
        return None
    after = sorted(f for f in far if f > max(near))
    return (after[0], max(near)) if len(after) >= 2 else None


def is_sharp(rel: Release) -> bool:
    """A ball-only change point with a significant acceleration jump (an abrupt push): sub-frame timing.

    Only the ball-only method counts: a change point searched inside the range the wrist trigger
    allows (``kinematic+wrist``) can look sharp there while the trigger itself fired early.
    """
    return rel.method == "kinematic" and rel.confidence >= 0.5


def refine_release(flight: Flight, candidate: Release, wrist: WristTrack | None,
                   read_frame: Callable[[int], np.ndarray], model_path: str | Path | None = None,
                   fps: float | None = None, kinematic: Release | None = None,
                   fallback: str = "kinematic", trust_gap: int = TRUST_GAP) -> Release:
    """The study's hybrid: the candidate (kinematic + wrist trigger) refined by ReleaseRelationNet.

    Rule (documented in docs/release-model.md):

    1. a sharp ball-only change point (an abrupt push, :func:`is_sharp`: ``kinematic`` when given,
       else ``candidate``) stands: the ball alone times it to a fraction of a frame, better than any
       frame-level score;
    2. otherwise the net scores the frame pairs from 10 frames before the earliest candidate to 5
       after the latest (the study's window, stretched to cover both when they are at most
       ``trust_gap`` frames apart; farther apart, the window is the kinematic one) and
       the frame with the largest positive score step is the release, if the step is clear
       (:func:`score_step`'s ``sure``);
    3. when the net is unsure, ``fallback`` says what stands: ``kinematic`` (default: the ball-only
       release when given, so the hybrid is never worse than the kinematic method where the net
       abstains) or ``candidate``.

    Args:
        flight: the tracked ball.
        candidate: the release from :func:`release.find_release` (usually with the wrist).
        wrist: the shooting wrist around the candidate (None: the candidate is returned as is).
        read_frame: frame index -> BGR uint8 (H, W, 3), frame-accurate.
        model_path: the ONNX file (None: the shipped default in worker/models/).
        fps: frame rate for the refined time (None: from the flight's times).
        kinematic: optional ball-only release (``find_release`` without the wrist).
        fallback: ``kinematic`` or ``candidate`` (rule 3).
        trust_gap: candidates farther apart than this (frames) are not both covered (rule 2).

    Returns:
        A Release: a candidate unchanged, or the net's frame with ``method`` = candidate method +
        ``+net`` and ``time_s`` the score's 0.5 crossing inside the step's frame interval.

    Raises:
        ModelError: the model file is missing or not a ReleaseRelationNet.
    """
    net = load_release_net(model_path)
    if wrist is None or len(flight.observations) == 0:
        return candidate
    ball_only = kinematic if kinematic is not None else candidate
    if is_sharp(ball_only):
        return ball_only
    cands = [c for c in (candidate, kinematic) if c is not None]
    if kinematic is not None and abs(kinematic.frame - candidate.frame) > trust_gap:
        cands = [kinematic]
    stand = kinematic if (fallback == "kinematic" and kinematic is not None) else candidate
    lo = min(c.frame for c in cands) - WINDOW_BEFORE
    hi = max(c.frame for c in cands) + WINDOW_AFTER
    # A track that starts shortly before an unsure candidate (the tracker picked the ball up only as
    # it left the hand) puts the release near its start: cover that too.
    start = flight.observations[0].frame
    if 0 < min(c.frame for c in cands) - start <= trust_gap:
        lo = min(lo, start - WINDOW_BEFORE)
    frames, scores = window_scores(flight, wrist, read_frame, net, lo, before=0, after=hi - lo)
    res = score_step(frames, scores)
    log.debug("release net over frames %d-%d: step %.2f at %s (before %.2f, after %.2f)", lo, hi,
              res.step, res.frame, res.low_before, res.high_after)
    obs = flight.observations
    if fps is None:
        ft = np.array([o.frame for o in obs], dtype=np.float64)
        tt = np.array([o.time_s for o in obs])
        fps = float((ft[-1] - ft[0]) / (tt[-1] - tt[0])) if len(obs) > 1 and tt[-1] > tt[0] else 60.0
    out = stand
    if res.sure and res.frame is not None:
        k = int(np.nonzero(frames == res.frame)[0][0])
        s0, s1 = float(scores[k - 1]), float(scores[k])
        frac = min(1.0, max(0.0, (0.5 - s0) / max(s1 - s0, 1e-9)))
        out = _release_at(flight, stand, res.frame, fps, frac,
                          float(round(max(stand.confidence, min(0.9, res.step)), 3)), stand.method + "+net")
    # Rule 4: the ball is free once the wrist is beyond the hand's reach: a later answer (the net's
    # or the fallback's) is late (on real hands the net lags by 1 to 3 frames, docs/release-model.md).
    reach = _reach(flight, wrist)
    log.debug("wrist beyond reach: %s; release so far %d (%s)", reach, out.frame, out.method)
    if reach is not None and out.frame > reach[0]:
        # released after the last frame the hand was on the ball and by the first it is surely off:
        # the middle of that gap, good to half of it
        bound, gap = reach[0], reach[0] - reach[1]
        sigma_frames = gap / 2.0
        out = _release_at(flight, out, bound, fps, 1.0 - gap / 2.0,
                          float(round(1.0 / (1.0 + sigma_frames**2), 3)), out.method + "+reach",
                          sigma_frames=sigma_frames)
    return out


def _release_at(flight: Flight, base: Release, frame: int, fps: float, frac: float, confidence: float,
                method: str, sigma_frames: float = 0.5) -> Release:
    """``base`` moved to ``frame``: the release time ``(1 - frac)`` of a frame before that frame
    (on the flight's own time base), good to ``sigma_frames``; the release frame is the first video
    frame at or after that time (observed or not, ``release.frame_at_or_after``), the first flight
    index the first observation at or after it."""
    from worker.pipeline.release.change_point import first_index_at_or_after, frame_at_or_after

    obs = flight.observations
    # time of a frame on the flight's own time base (its first observation anchors it)
    t_frame = obs[0].time_s + (frame - obs[0].frame) / fps
    time_s = t_frame - (1.0 - frac) / fps
    first = first_index_at_or_after(obs, time_s)
    rel_frame = frame_at_or_after(obs, time_s, fps)
    if hasattr(base, "time_sigma_s"):
        # keep the candidate's dataclass (KinematicRelease) so the fit's timing covariance still has
        # a value (the net's frame is good to about half a frame)
        kw: dict[str, Any] = {"time_sigma_s": sigma_frames / fps}
        return replace(base, frame=rel_frame, time_s=float(time_s), confidence=confidence,
                       method=method, first_flight_index=first, **kw)
    return Release(frame=rel_frame, time_s=float(time_s), confidence=confidence, method=method,
                   first_flight_index=first)


def hybrid_release(flight: Flight, fps: float, wrist: WristTrack | None,
                   read_frame: Callable[[int], np.ndarray], model_path: str | Path | None = None) -> Release:
    """Kinematic change point + wrist trigger + ReleaseRelationNet, in one call (see :func:`refine_release`).

    Args:
        flight: the tracked ball. fps: frame rate. wrist: the shooting wrist around the release (None:
        the kinematic release). read_frame: frame index -> BGR image. model_path: None for the default.
    """
    from worker.pipeline.release import change_point as release_mod

    kin = release_mod.find_release(flight, fps)
    if wrist is None:
        return kin
    cand = release_mod.find_release(flight, fps, wrist=wrist)
    return refine_release(flight, cand, wrist, read_frame, model_path, fps=fps, kinematic=kin)
