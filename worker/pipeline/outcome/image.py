"""Make or miss from what the image shows: the ball's track against the ring's ellipse.

Everything is measured in ring units (``RimEllipse.normalised``): x across the ring (+-1 at its
ends), y down from its centre, both in ring half-widths; the ring's lower (front) edge is at
y = ``aspect`` (half-height / half-width). What a person watching the clip judges, in those units
(docs/outcome.md, "From the image"):

- **make**: the ball is seen at or above the ring (y < 0, within ``above_width``), and later seen
  BELOW the ring's lower edge by ``below_margin`` while its centre is still inside the ring's width
  (|x| < ``inside_width``) and not yet far below it (``below_depth``): it went down through the
  hole. A ball that is seen rising back above the ring after that (a ball that dropped in front of
  the ring and bounced on) cancels it, and a net that does not move after it (no two frames with
  ``net_min_motion`` of it changing) makes it unknown: the ball may have dropped in front of or
  behind the net.
- **miss**: the ball came within ``approach`` of the ring's rod and is then seen away from it or
  going back up (a rebound), or it is seen coming down past the ring's height beside it
  (|x| > ``outside_width``), and never below it inside its width.
- **unknown**: no ring, the ball never seen near the ring, not seen coming down to it, or lost at
  the ring without being seen to leave (in the net or behind the rim, or the clip ends).

The kind: a contact is a kink in the track near the ring (the step between sightings turning by
more than ``contact_turn_deg`` or changing speed by half); a make with none is a swish, with one a
rim-in, or board-in when the kink is higher than a ball above the ring's back; a miss that never
came within a ball of the ring is an airball, else rim-out (board-out when the only kink is high).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from worker.pipeline.outcome.model import BallTrack, Outcome, OutcomeKind, RimEllipse, unknown


@dataclass(frozen=True)
class ImageParams:
    """The image decider's thresholds, in ring half-widths unless stated (set on split ``dev`` of
    the rim clips only, docs/outcome.md)."""

    above_width: float = 1.5
    below_margin: float = 0.3
    below_depth: float = 2.5
    inside_width: float = 0.9
    outside_width: float = 1.2
    near_ring: float = 2.5
    approach: float = 1.2
    rise_after_pass: float = 0.6
    rebound_rise: float = 0.5
    contact_turn_deg: float = 35.0
    contact_gap: float = 1.0
    board_height: float = 0.6
    net_min_motion: float = 0.1


#: steps shorter than this (ring half-widths per frame) do not show a direction
_KINK_MIN_STEP = 0.08


def _contacts(x: np.ndarray, y: np.ndarray, frames: np.ndarray, turn_deg: float) -> np.ndarray:
    """Indices of sightings where the track kinks (a bounce): the direction of the step in and the
    step out differ by more than ``turn_deg``, or the speed changes by half (consecutive frames)."""
    out: list[int] = []
    for i in range(1, x.size - 1):
        if frames[i] - frames[i - 1] > 2 or frames[i + 1] - frames[i] > 2:
            continue
        d0 = np.array([x[i] - x[i - 1], y[i] - y[i - 1]]) / float(frames[i] - frames[i - 1])
        d1 = np.array([x[i + 1] - x[i], y[i + 1] - y[i]]) / float(frames[i + 1] - frames[i])
        n0, n1 = float(np.hypot(*d0)), float(np.hypot(*d1))
        if min(n0, n1) < _KINK_MIN_STEP:
            # a slow ball's direction is mostly the detector's jitter; a sharp stop still counts
            if max(n0, n1) >= 3 * _KINK_MIN_STEP and min(n0, n1) < 0.5 * max(n0, n1):
                out.append(i)
            continue
        cosang = float(d0 @ d1) / max(n0 * n1, 1e-9)
        turned = math.degrees(math.acos(max(-1.0, min(1.0, cosang)))) > turn_deg
        if turned or abs(n1 - n0) > 0.5 * max(n0, n1):
            out.append(i)
    return np.asarray(out, dtype=np.int64)


def _net_change(net: tuple[np.ndarray, np.ndarray] | None, start_frame: int, pass_frame: int
                ) -> tuple[float, float]:
    """(before, after): the net's median motion over the frames before ``start_frame`` (the ball
    not yet at the ring), and its largest motion (two-frame mean) from ``pass_frame`` on; NaN where
    there are none."""
    if net is None:
        return math.nan, math.nan
    fr, val = np.asarray(net[0]), np.asarray(net[1], dtype=np.float64)
    b = val[(fr < start_frame) & (fr > fr.min())] if fr.size else val[:0]
    a = val[fr >= pass_frame]
    if a.size >= 2:
        a = 0.5 * (a[1:] + a[:-1])
    b, a = b[np.isfinite(b)], a[np.isfinite(a)]
    return (float(np.median(b)) if b.size else math.nan, float(np.max(a)) if a.size else math.nan)


def decide_image(track: BallTrack, rim: RimEllipse | None, *, last_frame: int | None = None,
                 net_motion: tuple[np.ndarray, np.ndarray] | None = None,
                 params: ImageParams | None = None) -> Outcome:
    """Make, miss or unknown from the ball's sightings and the ring's ellipse (same pixels).

    Args:
        track: the ball's sightings (``find_ball`` or ``track_from_observations``).
        rim: the ring, or None when none was found (the outcome is then unknown).
        last_frame: the clip's (or shot window's) last frame, to tell a ball lost at the ring from a
            clip that ends there.
        net_motion: (frames int (N,), share of the net moving (N,)) from ``net.net_motion``, or None
            (then the net is not consulted).
        params: thresholds.

    Returns:
        an :class:`Outcome` with method ``image``; ``evidence`` holds the measured figures.
    """
    p = params or ImageParams()
    if rim is None:
        return unknown("no ring found in the image")
    if track.size == 0:
        return unknown("the ball is never seen")
    x, y = rim.normalised(track.uv[:, 0], track.uv[:, 1])
    rho = track.radius_px / rim.half_width_px
    k = rim.aspect
    f = track.frames
    idx = np.arange(x.size)
    ev: dict[str, float] = {"aspect": k, "sightings": float(track.size), "ball_to_ring": float(np.median(rho))}
    if not (np.hypot(x, y) < p.near_ring).any():
        return unknown("the ball is never seen near the ring", evidence=ev)
    near = np.hypot(x, y) < p.near_ring
    above_level = (y < 0.0) & near
    if not above_level.any():
        return unknown("the ball is not seen above the ring's height", evidence=ev)
    at_ring = (y < 0.0) & (np.abs(x) < p.above_width)
    # with no sighting at the ring, the miss logic below starts from the first one above its height
    i0 = int(np.flatnonzero(at_ring)[0]) if at_ring.any() else int(np.flatnonzero(above_level)[0])
    lower = k + p.below_margin
    below_in = (y > lower) & (y < k + p.below_depth) & (np.abs(x) < p.inside_width)
    ring_gap = _ring_gap(x, y, k) / np.maximum(rho, 1e-3)
    kinks = _contacts(x, y, f, p.contact_turn_deg)
    # a contact with the ring is a kink where the ball touches its rod (within ``contact_gap`` ball
    # radii of it in the image); a kink high above the ring is the board
    on_rod = ring_gap[kinks] <= p.contact_gap if kinks.size else np.zeros(0, dtype=bool)
    high = y[kinks] < -(k + p.board_height) if kinks.size else np.zeros(0, dtype=bool)
    near_kinks = (kinks[(np.abs(x[kinks]) < p.above_width) & (y[kinks] < lower) & (on_rod | high)]
                  if kinks.size else kinks)
    ev["closest_ring_gap_balls"] = float(ring_gap[i0:].min())
    ev["kinks_near_ring"] = float(near_kinks.size)
    vetoed: list[str] = []
    still_frames: tuple[int, ...] = ()
    for jj in np.flatnonzero(below_in & (idx > i0) & bool(at_ring.any())):
        j = int(jj)
        later = idx[idx > j]
        if later.size and np.count_nonzero((y[later] < y[j] - p.rise_after_pass) & (track.score[later] >= 0.5)) >= 2:
            vetoed.append("rose again")
            continue
        before = int(np.flatnonzero(at_ring & (idx < j))[-1])
        net_before, net_after = _net_change(net_motion, int(f[i0]), int(f[j]) - 1)
        zone = idx[(idx >= j) & (y > lower) & (y < k + p.below_depth)]
        ev.update(pass_x=float(x[j]), pass_depth=float(y[j] - k), cross_x=_crossing_x(x[: j + 1], y[: j + 1]),
                  net_before=net_before, net_after=net_after,
                  below_abs_x_median=float(np.median(np.abs(x[zone]))), below_abs_x_min=float(np.abs(x[zone]).min()),
                  below_n=float(zone.size), descent=_descent_rate(x, y, f, j, k + p.below_depth))
        if math.isfinite(net_after) and net_after < p.net_min_motion:
            vetoed.append("net still")
            still_frames = (int(f[before]), int(f[j]))
            break
        kind: OutcomeKind = "swish"
        kk = near_kinks[near_kinks <= j]
        if kk.size:
            high = kk[y[kk] < -(k + p.board_height)]
            kind = "board-in" if high.size == kk.size else "rim-in"
        n_in = int(np.count_nonzero(below_in & (idx >= j)))
        centred = 1.0 - min(1.0, abs(float(x[j])) / p.inside_width)
        conf = min(0.98, 0.6 + 0.08 * n_in + 0.15 * centred)
        frames = tuple(sorted({int(f[before]), int(f[j])} | {int(f[i]) for i in kk[:2]}))
        return Outcome("make", kind, conf, frames, "image",
                       f"seen at the ring at frame {int(f[before])} and below it inside its width at frame "
                       f"{int(f[j])}", ev)
    if "net still" in vetoed:
        return unknown("the ball is seen below the ring inside its width but the net does not move: it may have "
                       "dropped in front of or behind the net", frames=still_frames, evidence=ev)
    if vetoed:
        ev["vetoed_pass"] = 1.0
    # no pass through the ring: did the ball come to it and visibly leave?
    after = idx[idx >= i0]
    closest = int(after[np.argmin(np.hypot(x[after], y[after]))])
    later = idx[idx >= closest]
    # beside: coming down past the ring's height outside its width, near it
    beside = later[(np.abs(x[later]) > p.outside_width) & (y[later] > lower) & (y[later] < k + p.below_depth)]
    # away, or back up: only for a ball that came close to the ring (within ``approach`` ring
    # half-widths of its rod), not one seen passing well above it
    if at_ring.any() and float(_ring_gap(x[closest:closest + 1], y[closest:closest + 1], k)[0]) <= p.approach:
        away = later[np.hypot(x[later], y[later]) > p.near_ring * 0.6]
        up = later[y[later] < y[closest] - p.rebound_rise]
    else:
        away = up = later[:0]
    ev["closest_x"], ev["closest_y"] = float(x[closest]), float(y[closest])
    leaving = np.concatenate([beside, away, up])
    if leaving.size:
        first = int(leaving.min())
        if float(ring_gap[i0:].min()) > 1.0 and near_kinks.size == 0:
            kind_m: OutcomeKind = "airball"
        elif near_kinks.size and np.all(y[near_kinks] < -(k + p.board_height)):
            kind_m = "board-out"
        else:
            kind_m = "rim-out"
        n_out = int(np.unique(leaving).size)
        conf = min(0.95, 0.55 + 0.08 * n_out)
        frames = tuple(sorted({int(f[closest]), int(f[first])} | {int(f[i]) for i in near_kinks[:2]}))
        if beside.size and first == int(beside.min()):
            how = "beside the ring"
        elif up.size and first == int(up.min()):
            how = "going back up"
        else:
            how = "away from the ring"
        return Outcome("miss", kind_m, conf, frames, "image",
                       f"came to the ring at frame {int(f[closest])} and was seen {how} at frame {int(f[first])}, "
                       "never through it", ev)
    if last_frame is not None and int(f[-1]) >= last_frame - 1:
        return unknown("the clip ends while the ball is at the ring", frames=(int(f[closest]),), evidence=ev)
    return unknown("the ball is lost at the ring and not seen to leave it", frames=(int(f[closest]),), evidence=ev)


def _descent_rate(x: np.ndarray, y: np.ndarray, frames: np.ndarray, j: int, bottom: float) -> float:
    """Ring half-widths per frame the ball sinks from sighting ``j`` until it is ``bottom`` below the
    ring's centre or last seen (median of the steps; NaN with fewer than two sightings)."""
    ks = [j]
    for i in range(j + 1, y.size):
        ks.append(i)
        if y[i] > bottom:
            break
    if len(ks) < 2:
        return math.nan
    kk = np.asarray(ks)
    return float(np.median(np.diff(y[kk]) / np.diff(frames[kk]).astype(np.float64)))


def _crossing_x(x: np.ndarray, y: np.ndarray) -> float:
    """Where the track last comes down through the ring's centre line (y = 0), in ring half-widths
    across (linear between the two sightings either side; NaN when it never does)."""
    idx = np.flatnonzero((y[:-1] < 0.0) & (y[1:] >= 0.0))
    if idx.size == 0:
        return math.nan
    i = int(idx[-1])
    w = -y[i] / (y[i + 1] - y[i])
    return float(x[i] + w * (x[i + 1] - x[i]))


def _ring_gap(x: np.ndarray, y: np.ndarray, aspect: float) -> np.ndarray:
    """Approximate distance (ring half-widths) from each point to the ring's ellipse (x^2 + (y/k)^2
    = 1), by the radial scale: |1 - rho| times the ellipse's radius in that direction."""
    k = max(aspect, 1e-3)
    r = np.hypot(x, y / k)
    ang = np.arctan2(y / k, x)
    radius = np.hypot(np.cos(ang), k * np.sin(ang))
    return np.abs(1.0 - r) * radius
