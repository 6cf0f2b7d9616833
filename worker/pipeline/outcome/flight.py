"""Make or miss from a fitted 3D flight: where the ball's centre comes down through the rim plane,
and whether the ball touched the ring or the board before it did.

World frame of worker/pipeline/types.py (metres, Y up). The ring is a horizontal circle of inner
radius ``RIM_INNER_RADIUS_M`` (0.2286 m) around ``rim.centre_m`` made of a rod of radius
``RIM_TUBE_RADIUS_M``; the ball a sphere of radius ``ball_radius_m``. Along the flight, the ball
touches the ring when its centre comes within ``ball_radius + rod radius`` of the ring's centre
circle, and the board when its centre comes within a ball radius of the board's face (a rectangle
when ``rim.board`` is known).

The verdict (docs/outcome.md, "From the 3D flight"):

- the centre crosses the plane inside the ring with room to spare (``ring inner radius - ball
  radius - rod``, less ``margin_sigma`` times the crossing's 1-sigma) and nothing was touched:
  **make, swish**;
- the flight passes the ring (or never reaches its height) with room to spare and touches nothing:
  **miss, airball**;
- the flight touches the ring or the board first, or passes too close to tell: **unknown** from the
  flight alone: a free flight does not say where a ball goes after a contact. The image decides
  those (``combine``), and ``evidence["contact"]`` says which contact the flight predicts.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from worker.pipeline.outcome.model import RIM_INNER_RADIUS_M, RIM_TUBE_RADIUS_M, Outcome, unknown
from worker.pipeline.physics import simulate
from worker.pipeline.types import BALL_RADIUS_M, PhysicsParams

#: the ring's inside edge sits this far in front of the board's face (FIBA/NBA: 151 mm, 6 in)
BOARD_TO_RING_M = 0.151
#: board face: 1.83 m wide, its lower edge 0.15 m below the ring (FIBA: 0.29 m from the floor
#: above 2.9 m), its upper edge 0.90 m above the ring
BOARD_HALF_WIDTH_M = 0.915
BOARD_BELOW_RING_M = 0.15
BOARD_ABOVE_RING_M = 0.90


@dataclass(frozen=True)
class Board:
    """The backboard's face: a vertical rectangle.

    Attributes:
        point_m: float64 (3,) the face's point straight behind the ring's centre, at the ring's height.
        normal: float64 (3,) horizontal unit normal pointing from the face toward the court.
        half_width_m, below_m, above_m: the face's extent around ``point_m``.
    """

    point_m: np.ndarray
    normal: np.ndarray
    half_width_m: float = BOARD_HALF_WIDTH_M
    below_m: float = BOARD_BELOW_RING_M
    above_m: float = BOARD_ABOVE_RING_M

    @staticmethod
    def behind_rim(rim_centre_m: np.ndarray, toward_court: np.ndarray) -> Board:
        """The regulation board behind a ring whose court side is ``toward_court`` (a horizontal
        direction, e.g. from the ring toward the shooter)."""
        c = np.asarray(rim_centre_m, dtype=np.float64).reshape(3)
        n = np.asarray(toward_court, dtype=np.float64).reshape(3).copy()
        n[1] = 0.0
        norm = float(np.linalg.norm(n))
        if norm < 1e-9:
            raise ValueError("toward_court must have a horizontal component")
        n /= norm
        return Board(point_m=c - (RIM_INNER_RADIUS_M + BOARD_TO_RING_M) * n, normal=n)


@dataclass(frozen=True)
class RimGeometry:
    """The ring in world metres: its centre (3,), inner radius, and the board when known."""

    centre_m: np.ndarray
    inner_radius_m: float = RIM_INNER_RADIUS_M
    board: Board | None = None


@dataclass(frozen=True)
class FlightCrossing:
    """What the flight does at the ring.

    Attributes:
        time_s: when the centre comes down through the rim plane (NaN: it never does).
        position_m: float64 (3,) the centre there (NaN when it never does).
        offset_m: horizontal distance of that point from the ring's centre, metres (NaN: none).
        clearance_m: ``inner radius - rod - ball radius - offset``: positive for a centre that
            passes inside without touching the ring, metres.
        ring_contact_time_s: first time the ball touches the ring (NaN: never, up to the crossing).
        board_contact_time_s: first time it touches the board (NaN: never or no board given).
        entry_angle_deg: the descent's angle below the horizontal at the crossing (NaN: none).
        peak_height_m: highest centre height of the flight sampled.
    """

    time_s: float
    position_m: np.ndarray
    offset_m: float
    clearance_m: float
    ring_contact_time_s: float
    board_contact_time_s: float
    entry_angle_deg: float
    peak_height_m: float


def sample_state(p0_m: np.ndarray, v0_mps: np.ndarray, t0_s: float, params: PhysicsParams,
                 duration_s: float = 2.5, step_s: float = 1.0 / 240.0) -> tuple[np.ndarray, np.ndarray]:
    """(times_s (N,), positions_m (N, 3)) of the free flight from a fitted state (a ``ShotFit``'s
    ``release_time_s``, ``p0_m``, ``v0_mps``, ``physics``) every ``step_s`` for ``duration_s``."""
    times = t0_s + np.arange(0.0, duration_s + 1e-12, step_s)
    return times, simulate(np.asarray(p0_m, dtype=np.float64), np.asarray(v0_mps, dtype=np.float64), times,
                           params, t0_s)


def sample_callable(flight: Callable[[float], np.ndarray], t_start_s: float, t_end_s: float,
                    step_s: float = 1.0 / 240.0) -> tuple[np.ndarray, np.ndarray]:
    """(times_s (N,), positions_m (N, 3)) of a flight given as ``t -> position (3,)``."""
    times = np.arange(t_start_s, t_end_s + 1e-12, step_s)
    return times, np.array([np.asarray(flight(float(t)), dtype=np.float64).reshape(3) for t in times])


def _first_true(times: np.ndarray, mask: np.ndarray) -> float:
    idx = np.flatnonzero(mask)
    return float(times[idx[0]]) if idx.size else math.nan


def flight_crossing(times_s: np.ndarray, positions_m: np.ndarray, rim: RimGeometry,
                    ball_radius_m: float = BALL_RADIUS_M) -> FlightCrossing:
    """Where a sampled flight (times (N,) increasing, positions (N, 3) metres) meets the ring.

    Contacts are looked for until the ball is a ball's size below the plane (or over the whole
    flight when it never crosses);
    sample the flight densely enough (a few mm per step: 240 Hz at 10 m/s) for contacts not to be
    stepped over.
    """
    t = np.asarray(times_s, dtype=np.float64).reshape(-1)
    p = np.asarray(positions_m, dtype=np.float64).reshape(-1, 3)
    c = np.asarray(rim.centre_m, dtype=np.float64).reshape(3)
    if t.size < 2:
        raise ValueError("a flight needs at least two samples")
    y = p[:, 1] - c[1]
    down = (y[:-1] >= 0.0) & (y[1:] < 0.0) & (p[1:, 1] < p[:-1, 1])
    idx = np.flatnonzero(down)
    nan3 = np.full(3, math.nan)
    if idx.size:
        i = int(idx[0])
        w = y[i] / (y[i] - y[i + 1])
        tc = float(t[i] + w * (t[i + 1] - t[i]))
        pc = p[i] + w * (p[i + 1] - p[i])
        vel = (p[i + 1] - p[i]) / (t[i + 1] - t[i])
        offset = float(math.hypot(pc[0] - c[0], pc[2] - c[2]))
        entry = math.degrees(math.atan2(-vel[1], math.hypot(vel[0], vel[2])))
        # contacts count until the ball has sunk a ball below the plane (a flat entry can still
        # catch the ring's far side just under it)
        below = np.flatnonzero(y[i + 1:] < -(ball_radius_m + RIM_TUBE_RADIUS_M))
        end = i + 2 + (int(below[0]) if below.size else t.size)
    else:
        tc, pc, offset, entry, end = math.nan, nan3, math.nan, math.nan, t.size
    horiz = np.hypot(p[:end, 0] - c[0], p[:end, 2] - c[2])
    to_ring = np.hypot(horiz - rim.inner_radius_m - RIM_TUBE_RADIUS_M, y[:end])
    ring_t = _first_true(t[:end], to_ring < ball_radius_m + RIM_TUBE_RADIUS_M)
    board_t = math.nan
    if rim.board is not None:
        b = rim.board
        rel = p[:end] - np.asarray(b.point_m, dtype=np.float64).reshape(1, 3)
        n = np.asarray(b.normal, dtype=np.float64).reshape(3)
        dist = rel @ n
        side = np.cross(np.array([0.0, 1.0, 0.0]), n)
        lateral = rel @ side
        on_face = ((np.abs(lateral) <= b.half_width_m + ball_radius_m) & (rel[:, 1] >= -b.below_m - ball_radius_m)
                   & (rel[:, 1] <= b.above_m + ball_radius_m))
        board_t = _first_true(t[:end], (dist < ball_radius_m) & on_face)
    clearance = rim.inner_radius_m - RIM_TUBE_RADIUS_M - ball_radius_m - offset if math.isfinite(offset) else math.nan
    return FlightCrossing(time_s=tc, position_m=pc, offset_m=offset, clearance_m=clearance,
                          ring_contact_time_s=ring_t, board_contact_time_s=board_t, entry_angle_deg=entry,
                          peak_height_m=float(p[:, 1].max()))


def _frame_of(time_s: float, frame_times_s: np.ndarray | None, frames: np.ndarray | None) -> tuple[int, ...]:
    if frame_times_s is None or frames is None or not math.isfinite(time_s) or frame_times_s.size == 0:
        return ()
    k = int(np.searchsorted(frame_times_s, time_s))
    lo, hi = max(0, k - 1), min(frame_times_s.size - 1, k)
    return tuple(sorted({int(frames[lo]), int(frames[hi])}))


def decide_flight(times_s: np.ndarray, positions_m: np.ndarray, rim: RimGeometry, *,
                  ball_radius_m: float = BALL_RADIUS_M, crossing_sigma_m: float = 0.0,
                  margin_sigma: float = 2.0, frame_times_s: np.ndarray | None = None,
                  frames: np.ndarray | None = None) -> Outcome:
    """Make, miss or unknown from a fitted flight alone (see the module docstring).

    Args:
        times_s, positions_m: the flight sampled densely ((N,) s, (N, 3) m; ``sample_state``).
        rim: the ring (and board) in the same world frame.
        ball_radius_m: the ball's radius.
        crossing_sigma_m: 1-sigma of the crossing's horizontal position (the fit's uncertainty,
            e.g. the larger of the result's ``rim.uncertainty.depth_m`` / ``left_right_m``).
        margin_sigma: how many of those sigmas the clearance must exceed for a verdict.
        frame_times_s, frames: the video's frame times and numbers, to name the deciding frames.

    Returns:
        an :class:`Outcome` with method ``flight``; ``evidence`` holds ``offset_m``, ``clearance_m``,
        ``entry_angle_deg``, ``contact`` (0 none, 1 ring, 2 board) and ``contact_time_s``.
    """
    x = flight_crossing(times_s, positions_m, rim, ball_radius_m)
    ring, board = math.isfinite(x.ring_contact_time_s), math.isfinite(x.board_contact_time_s)
    contact_t = min((v for v in (x.ring_contact_time_s, x.board_contact_time_s) if math.isfinite(v)),
                    default=math.nan)
    first_board = board and (not ring or x.board_contact_time_s <= x.ring_contact_time_s)
    ev = {"offset_m": x.offset_m, "clearance_m": x.clearance_m, "entry_angle_deg": x.entry_angle_deg,
          "peak_height_m": x.peak_height_m, "contact": 2.0 if first_board else (1.0 if ring else 0.0),
          "contact_time_s": contact_t, "crossing_time_s": x.time_s}
    ft = None if frame_times_s is None else np.asarray(frame_times_s, dtype=np.float64)
    fr = None if frames is None else np.asarray(frames)
    margin = margin_sigma * max(0.0, crossing_sigma_m)
    if ring or board:
        what = "board" if first_board else "ring"
        return unknown(f"the flight touches the {what} first: where the ball goes after it is for the video to "
                       "tell", "flight", _frame_of(contact_t, ft, fr), ev)
    if not math.isfinite(x.time_s):
        if x.peak_height_m < float(np.asarray(rim.centre_m)[1]) - ball_radius_m:
            return Outcome("miss", "airball", 0.9, (), "flight",
                           "the flight never reaches the ring's height", ev)
        return unknown("the fitted flight does not come down through the rim plane", "flight", (), ev)
    frames_x = _frame_of(x.time_s, ft, fr)
    if x.clearance_m > margin:
        conf = 0.95 if crossing_sigma_m <= 0 else float(min(0.99, 0.5 + 0.5 * math.erf(
            x.clearance_m / (math.sqrt(2) * crossing_sigma_m))))
        return Outcome("make", "swish", conf, frames_x, "flight",
                       f"the centre comes down {x.offset_m:.3f} m from the ring's centre, clear of the ring", ev)
    # past the ring: the centre crosses the plane beyond the ring's far side plus a ball radius
    beyond = x.offset_m - (rim.inner_radius_m + 2 * RIM_TUBE_RADIUS_M + ball_radius_m)
    if beyond > margin:
        conf = 0.95 if crossing_sigma_m <= 0 else float(min(0.99, 0.5 + 0.5 * math.erf(
            beyond / (math.sqrt(2) * crossing_sigma_m))))
        return Outcome("miss", "airball", conf, frames_x, "flight",
                       f"the flight passes {x.offset_m:.3f} m from the ring's centre without touching it", ev)
    return unknown("the flight passes within the fit's uncertainty of the ring", "flight", frames_x, ev)
