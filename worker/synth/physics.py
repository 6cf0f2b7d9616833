"""Truth kinematics of the renderer: the hand's carry, the free flight, impacts and the bounces after.

The truth model is deliberately richer than the engine's (worker/pipeline/physics.py):

    a = -g_eff Y - k_b |v| v + (rho A C_L |v|^2 / (2 m)) unit(omega x v)

with buoyancy in ``g_eff = g (1 - rho V / m)``, quadratic drag and Magnus lift from backspin. The
lift coefficient follows Sawicki, Hubbard and Stronge (Am. J. Phys. 2003): C_L = 1.5 S for S < 0.1,
else 0.09 + 0.6 S, with the spin parameter S = r |omega| / |v|, capped at ``cl_max``. For a size-7
ball that is 2 to 6 % of g at 1 to 3 rev/s (docs/physics.md, P5). The flight is integrated with scipy's DOP853
(rtol 1e-11) and dense output; it ends at the first contact with an obstacle (a box such as the lab's
table or a backboard, the rim as a torus, the net) or the floor.

Before release the ball is carried by the hand along a polynomial path that starts at rest at the
set point and ends EXACTLY at the release position and velocity (C1; C2 for ``fade``):

- ``abrupt``: quintic; the total acceleration at release is 2 v_rel / T (about 5 g for a free
  throw), so the ball's acceleration jumps to free flight at release.
- ``fade``: degree 7 matching position, velocity, acceleration and jerk of the free flight at
  release, so the hand's extra acceleration fades to zero smoothly.

All times are on the video time base (time 0 = frame 0).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from scipy.integrate import solve_ivp
from scipy.optimize import brentq

from worker.pipeline.errors import SceneError
from worker.synth.scene import PhysicsSpec, ShotSpec

RIM_RADIUS_M = 0.2286  # inner radius of an 18 in ring
RIM_TUBE_M = 0.008
_RTOL, _ATOL = 1e-11, 1e-12


# ---------------------------------------------------------------- forces

@dataclass(frozen=True)
class Air:
    """Derived constants of the truth model."""

    phys: PhysicsSpec

    @property
    def area(self) -> float:
        return math.pi * self.phys.radius_m**2

    @property
    def k_b(self) -> float:
        return self.phys.cd * self.phys.rho_kgm3 * self.area / (2.0 * self.phys.mass_kg)

    @property
    def g_eff(self) -> float:
        vol = 4.0 / 3.0 * math.pi * self.phys.radius_m**3
        return self.phys.g_mps2 * (1.0 - self.phys.rho_kgm3 * vol / self.phys.mass_kg)

    def lift_coefficient(self, spin_rad_s: float, speed: float) -> float:
        if self.phys.lift_model == "none" or speed <= 1e-9 or spin_rad_s == 0.0:
            return 0.0
        s = self.phys.radius_m * abs(spin_rad_s) / speed
        cl = self.phys.cl_per_spin * s if self.phys.lift_model == "linear" else \
            (1.5 * s if s < 0.1 else 0.09 + 0.6 * s)
        return min(cl, self.phys.cl_max)

    def accel(self, v: np.ndarray, omega: np.ndarray) -> np.ndarray:
        """Acceleration (3,) m/s^2 for velocity ``v`` (3,) m/s and spin vector ``omega`` (3,) rad/s."""
        speed = float(np.linalg.norm(v))
        a = -self.k_b * speed * v
        a[1] -= self.g_eff
        w = float(np.linalg.norm(omega))
        if w > 0 and speed > 1e-9:
            cross = np.cross(omega, v)
            n = float(np.linalg.norm(cross))
            if n > 1e-12:
                cl = self.lift_coefficient(w, speed)
                a = a + (self.phys.rho_kgm3 * self.area * cl * speed**2 / (2.0 * self.phys.mass_kg)) * cross / n
        return a


def release_velocity(shot: ShotSpec) -> np.ndarray:
    """float64 (3,) release velocity m/s: speed (cos el cos az, sin el, cos el sin az)."""
    el, az = math.radians(shot.elevation_deg), math.radians(shot.azimuth_deg)
    return shot.speed_mps * np.array([math.cos(el) * math.cos(az), math.sin(el), math.cos(el) * math.sin(az)])


def spin_vector(shot: ShotSpec) -> np.ndarray:
    """float64 (3,) backspin angular velocity, rad/s, about unit(v_h x Y) (the ball's top moves back)."""
    az = math.radians(shot.azimuth_deg)
    axis = np.array([-math.sin(az), 0.0, math.cos(az)])
    return 2.0 * math.pi * shot.backspin_rps * axis


# ---------------------------------------------------------------- obstacles

@dataclass(frozen=True)
class Box:
    """An axis-aligned box obstacle (table, backboard, pole): ``lo`` and ``hi`` corners (3,) metres."""

    name: str
    lo: tuple[float, float, float]
    hi: tuple[float, float, float]

    def distance(self, p: np.ndarray) -> np.ndarray:
        """Distance (N,) of points (N, 3) to the box (0 inside)."""
        q = np.clip(p, self.lo, self.hi)
        return np.linalg.norm(p - q, axis=-1)

    def normal(self, p: np.ndarray) -> np.ndarray:
        q = np.clip(p, self.lo, self.hi)
        d = p - q
        n = float(np.linalg.norm(d))
        return d / n if n > 1e-12 else np.array([-1.0, 0.0, 0.0])


@dataclass(frozen=True)
class Rim:
    """A horizontal ring (torus) of ``radius_m`` centred at ``centre`` (3,) metres."""

    centre: tuple[float, float, float]
    radius_m: float = RIM_RADIUS_M
    tube_m: float = RIM_TUBE_M
    name: str = "rim"

    def _closest(self, p: np.ndarray) -> np.ndarray:
        c = np.asarray(self.centre)
        d = p - c
        h = np.stack([d[..., 0], np.zeros_like(d[..., 0]), d[..., 2]], axis=-1)
        hn = np.linalg.norm(h, axis=-1, keepdims=True)
        h = np.where(hn > 1e-9, h / np.where(hn > 1e-9, hn, 1.0), np.array([1.0, 0.0, 0.0]))
        return c + self.radius_m * h

    def distance(self, p: np.ndarray) -> np.ndarray:
        return np.maximum(np.linalg.norm(p - self._closest(p), axis=-1) - self.tube_m, 0.0)

    def normal(self, p: np.ndarray) -> np.ndarray:
        d = p - self._closest(p[None])[0]
        return d / max(float(np.linalg.norm(d)), 1e-12)


@dataclass(frozen=True)
class World:
    """The obstacles of a scene (the floor is y = 0)."""

    boxes: tuple[Box, ...] = ()
    rim: Rim | None = None


# ---------------------------------------------------------------- trajectories

@dataclass
class Segment:
    """One piece of a ball's path on [t0, t1]: ``pos(t) -> (N, 3)``, ``vel(t) -> (N, 3)``."""

    t0: float
    t1: float
    phase: str
    pos: Callable[[np.ndarray], np.ndarray]
    vel: Callable[[np.ndarray], np.ndarray]


@dataclass
class BallPath:
    """The whole life of one shot's ball, from appearing in the hands to being taken away."""

    shot_index: int
    shot: ShotSpec
    segments: list[Segment]
    release_time_s: float
    release_position_m: np.ndarray
    release_velocity_mps: np.ndarray
    omega: np.ndarray
    end_kind: str
    end_time_s: float
    end_position_m: np.ndarray
    hand_contact: np.ndarray  # (3,) offset ball centre -> wrist during the carry, metres
    set_time_s: float
    info: dict = field(default_factory=dict)

    @property
    def t_start(self) -> float:
        return self.segments[0].t0

    @property
    def t_stop(self) -> float:
        return self.segments[-1].t1

    def _eval(self, t: np.ndarray, which: str) -> np.ndarray:
        t = np.atleast_1d(np.asarray(t, dtype=np.float64))
        out = np.full(t.shape + (3,), np.nan)
        for seg in self.segments:
            m = (t >= seg.t0) & (t <= seg.t1)
            if np.any(m):
                out[m] = (seg.pos if which == "pos" else seg.vel)(t[m])
        return out

    def position(self, t: np.ndarray) -> np.ndarray:
        """Ball centre (N, 3) metres at times (N,) s (NaN where the ball is not in the scene)."""
        return self._eval(t, "pos")

    def velocity(self, t: np.ndarray) -> np.ndarray:
        return self._eval(t, "vel")

    def phase(self, t: np.ndarray) -> np.ndarray:
        """Phase names (N,) (``hand``, ``flight``, ``after``; ``""`` outside)."""
        t = np.atleast_1d(np.asarray(t, dtype=np.float64))
        out = np.full(t.shape, "", dtype=object)
        for seg in self.segments:
            out[(t >= seg.t0) & (t <= seg.t1) & (out == "")] = seg.phase
        return out

    def spin_angle(self, t: np.ndarray) -> np.ndarray:
        """Rotation angle (N,) rad about ``omega``'s axis (0 while in the hand)."""
        t = np.atleast_1d(np.asarray(t, dtype=np.float64))
        return np.linalg.norm(self.omega) * np.clip(t - self.release_time_s, 0.0, None)


def _poly_segment(coef: np.ndarray, t_ref: float) -> tuple[Callable, Callable]:
    """Position/velocity callables of per-axis polynomials in tau = t - t_ref (coef (deg+1, 3), low first)."""
    dcoef = coef[1:] * np.arange(1, coef.shape[0])[:, None]

    def pos(t: np.ndarray) -> np.ndarray:
        tau = (t - t_ref)[:, None] ** np.arange(coef.shape[0])[None, :]
        return tau @ coef

    def vel(t: np.ndarray) -> np.ndarray:
        tau = (t - t_ref)[:, None] ** np.arange(dcoef.shape[0])[None, :]
        return tau @ dcoef

    return pos, vel


def hermite_poly(t_a: float, t_b: float, start: list[np.ndarray], end: list[np.ndarray]) -> np.ndarray:
    """Per-axis polynomial (in tau = t - t_b) matching derivatives 0..k at both ends.

    Args:
        start, end: [p, v, a, ...] (each (3,)) at ``t_a`` and ``t_b``; len(start) == len(end) == k + 1.

    Returns:
        float64 (2k + 2, 3) coefficients, lowest power first.
    """
    n = len(start) + len(end)
    rows, rhs = [], []
    for t, conds in ((t_a - t_b, start), (0.0, end)):
        for d, value in enumerate(conds):
            row = np.zeros(n)
            for p in range(d, n):
                row[p] = math.factorial(p) / math.factorial(p - d) * t ** (p - d)
            rows.append(row)
            rhs.append(np.asarray(value, dtype=np.float64))
    return np.linalg.solve(np.array(rows), np.array(rhs))


def _ode_segment(sol, phase: str, t0: float, t1: float) -> Segment:
    return Segment(t0, t1, phase, lambda t: sol(t)[:3].T.reshape(-1, 3), lambda t: sol(t)[3:].T.reshape(-1, 3))


def _first_contact(sol, t0: float, t1: float, world: World, radius: float,
                   skip: str | None = None, skip_until: float = -1.0) -> tuple[float, str] | None:
    """Earliest time in (t0, t1] where the ball touches an obstacle, and its name."""
    n = max(8, int(math.ceil((t1 - t0) / 5e-4)))
    ts = np.linspace(t0, t1, n + 1)
    pts = sol(ts)[:3].T
    best: tuple[float, str] | None = None
    obstacles: list = list(world.boxes) + ([world.rim] if world.rim else [])
    for ob in obstacles:
        gap = ob.distance(pts) - radius
        if ob.name == skip:
            gap = np.where(ts <= skip_until, 1.0, gap)
        hit = np.nonzero(gap <= 0)[0]
        if hit.size == 0:
            continue
        i = int(hit[0])
        if i == 0:
            continue  # touching at the start: the previous bounce, moving away
        def f(t: float, ob=ob) -> float:
            return float(ob.distance(sol(t)[:3][None])[0]) - radius

        th = brentq(f, ts[i - 1], ts[i], xtol=1e-10) if f(ts[i - 1]) > 0 else ts[i]
        if best is None or th < best[0]:
            best = (th, ob.name)
    return best


def _net_entry(sol, t0: float, t1: float, world: World, radius: float) -> float | None:
    """Time the ball's centre drops through the ring plane inside the ring (a swish/make)."""
    if world.rim is None:
        return None
    c = np.asarray(world.rim.centre)
    ts = np.linspace(t0, t1, max(8, int((t1 - t0) / 5e-4)) + 1)
    p = sol(ts)[:3].T
    dy = p[:, 1] - c[1]
    for i in np.nonzero((dy[:-1] > 0) & (dy[1:] <= 0))[0]:
        th = brentq(lambda t: float(sol(t)[1]) - c[1], ts[i], ts[i + 1], xtol=1e-10)
        q = sol(th)[:3]
        if math.hypot(q[0] - c[0], q[2] - c[2]) < world.rim.radius_m - 0.5 * radius:
            return th
    return None


def integrate_flight(p0: np.ndarray, v0: np.ndarray, omega: np.ndarray, air: Air, t0: float,
                     t_max: float, world: World, skip: str | None = None):
    """Integrate free flight from (p0, v0) at t0 until the first contact (or t_max).

    Returns:
        (solution, t_end, kind) with kind ``floor``, an obstacle name, ``net`` or ``timeout``.
    """
    r = air.phys.radius_m

    def rhs(_t, s):
        return np.concatenate([s[3:], air.accel(s[3:], omega)])

    def floor(_t, s):
        return s[1] - r

    floor.terminal = True  # type: ignore[attr-defined]
    floor.direction = -1  # type: ignore[attr-defined]
    res = solve_ivp(rhs, (t0, t_max), np.concatenate([p0, v0]), method="DOP853", rtol=_RTOL, atol=_ATOL,
                    dense_output=True, events=floor)
    if res.status == -1:
        raise SceneError(f"scene: flight integration failed: {res.message}")
    sol = res.sol
    t_end = float(res.t[-1])
    kind = "floor" if res.t_events[0].size else "timeout"
    contact = _first_contact(sol, t0, t_end, world, r, skip=skip, skip_until=t0 + 0.02)
    if contact is not None and contact[0] < t_end:
        t_end, kind = contact
    net = _net_entry(sol, t0, t_end, world, r)
    if net is not None and net < t_end:
        t_end, kind = net, "net"
    return sol, t_end, kind


def _rolling(p0: np.ndarray, v_h: np.ndarray, t0: float) -> tuple[Callable, Callable]:
    """A ball rolling on the floor from ``p0`` with velocity ``v_h``, slowing with a 2 s time constant."""

    def pos(tt: np.ndarray) -> np.ndarray:
        return p0 + np.outer(2.0 * (1.0 - np.exp(-0.5 * (tt - t0))), v_h)

    def vel(tt: np.ndarray) -> np.ndarray:
        return np.outer(np.exp(-0.5 * (tt - t0)), v_h)

    return pos, vel


def _bounce(v: np.ndarray, n: np.ndarray, e: float, friction: float = 0.8) -> np.ndarray:
    vn = float(v @ n)
    if vn >= 0:
        return v.copy()
    vt = v - vn * n
    return friction * vt - e * vn * n


def build_ball_path(index: int, shot: ShotSpec, phys: PhysicsSpec, world: World, *, after_s: float,
                    gather_s: float, t_limit: float, next_ball: bool = False) -> BallPath:
    """Build the full truth path of one shot (hand carry, flight, after).

    Args:
        index: shot number in the scene. shot: the shot. phys: ball and air. world: obstacles.
        after_s: time the ball stays in the scene after the flight ends. gather_s: time the ball is
            in the hands before the set point. t_limit: the path is cut here (next ball, clip end).
        next_ball: ``t_limit`` is the next ball's appearance; then the flight must be over by then.

    Raises:
        SceneError: ``next_ball`` and the flight is not over at ``t_limit``.
    """
    air = Air(phys)
    r = phys.radius_m
    t_rel = shot.release_time_s
    p_rel = np.asarray(shot.release_position_m, dtype=np.float64)
    v_rel = release_velocity(shot)
    omega = spin_vector(shot)
    T = shot.push_duration_s
    a_free = air.accel(v_rel, omega)
    eps = 1e-5
    j_free = (air.accel(v_rel + eps * a_free, omega) - air.accel(v_rel - eps * a_free, omega)) / (2 * eps)

    # The carry: from rest at the set point to the exact release state.
    zero = np.zeros(3)
    if shot.push == "abrupt":
        p_set = p_rel - v_rel * T / 3.0
        coef = hermite_poly(t_rel - T, t_rel, [p_set, zero, zero], [p_rel, v_rel, 2.0 * v_rel / T])
    else:
        p_set = p_rel - v_rel * T / 2.0
        coef = hermite_poly(t_rel - T, t_rel, [p_set, zero, zero, zero], [p_rel, v_rel, a_free, j_free])
    push_pos, push_vel = _poly_segment(coef, t_rel)
    segments: list[Segment] = []
    t_set = t_rel - T
    h = np.array([math.cos(math.radians(shot.azimuth_deg)), 0.0, math.sin(math.radians(shot.azimuth_deg))])
    if gather_s > 0:
        # The gather: the ball rises from the lap/waist to the set point and stops there.
        p_gather = p_set - 0.22 * np.array([0.0, 1.0, 0.0]) - 0.08 * h
        gcoef = hermite_poly(t_set - gather_s, t_set, [p_gather, zero, zero], [p_set, zero, zero])
        gpos, gvel = _poly_segment(gcoef, t_set)
        segments.append(Segment(t_set - gather_s, t_set, "hand", gpos, gvel))
    segments.append(Segment(t_set, t_rel, "hand", push_pos, push_vel))

    # The flight.
    sol, t_end, kind = integrate_flight(p_rel, v_rel, omega, air, t_rel, t_rel + 6.0, world)
    segments.append(_ode_segment(sol, "flight", t_rel, t_end))
    end_state = sol(t_end)
    end_pos, end_vel = end_state[:3].copy(), end_state[3:].copy()
    info: dict = {"end_speed_mps": float(np.linalg.norm(end_vel))}

    # After: bounce off what it hit, then fall and bounce with drag and no lift until taken away.
    t = t_end
    t_after_end = min(t_end + after_s, t_limit)
    p, v = end_pos, end_vel
    last = kind
    no_spin = np.zeros(3)
    for _ in range(8):
        if t >= t_after_end - 1e-9:
            break
        if last == "floor":
            v = _bounce(v, np.array([0.0, 1.0, 0.0]), phys.restitution_floor)
        elif last == "net":
            v = np.array([0.15 * v[0], min(v[1], -0.5) * 0.35, 0.15 * v[2]])
        elif last == "rim" and world.rim is not None:
            v = _bounce(v, world.rim.normal(p), phys.restitution_rim)
        else:
            box = next((b for b in world.boxes if b.name == last), None)
            if box is not None:
                v = _bounce(v, box.normal(p), phys.restitution_board)
        if last == "floor" and abs(v[1]) < 0.4:
            # Rolling: stays on the floor, slows down.
            v_h = np.array([v[0], 0.0, v[2]])
            p0r = np.array([p[0], r, p[2]])
            t0r = t
            segments.append(Segment(t0r, t_after_end, "after", *_rolling(p0r, v_h, t0r)))
            t = t_after_end
            break
        skip = last if last not in ("floor", "net") else None
        sol2, t2, kind2 = integrate_flight(p, v, no_spin, air, t, t_after_end, World(world.boxes, world.rim)
                                           if last != "net" else World(world.boxes, None), skip=skip)
        t2 = min(t2, t_after_end)
        segments.append(_ode_segment(sol2, "after", t, t2))
        s2 = sol2(t2)
        p, v = s2[:3].copy(), s2[3:].copy()
        t, last = t2, kind2
        if kind2 == "timeout":
            break
    if t_end > t_limit and next_ball:
        raise SceneError(f"scene: shot {index + 1} (release {t_rel} s) is still in flight when the next ball "
                         f"appears or the clip ends ({t_limit:.3f} s); space the shots further apart")
    # The clip may end during the flight: cut the path there.
    segments = [sg for sg in segments if sg.t0 < t_limit or sg is segments[0]]
    if segments[-1].t1 > t_limit:
        segments[-1].t1 = max(t_limit, segments[-1].t0)
    # Wrist contact: behind and below the ball, in the vertical plane of the flight.
    contact = -(r + 0.045) * (0.55 * h + 0.835 * np.array([0.0, 1.0, 0.0]))
    info["j_free"] = j_free.tolist()
    return BallPath(index, shot, segments, t_rel, p_rel, v_rel, omega, kind, float(t_end), end_pos,
                    contact, t_set, info)
