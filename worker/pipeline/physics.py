"""Ball flight physics: gravity (less buoyancy), quadratic drag, optional Magnus lift.

    x'' = -k_b |v| v + g + a_lift,   a_lift = (L |v| + K) (n x v),  n = unit(v_h x Y)

L (``PhysicsParams.lift_per_speed``, 1/m) is a lift coefficient independent of speed; K (the
``lift_linear`` arguments, 1/s) is a lift proportional to speed, i.e. C_L proportional to the spin
parameter r w / |v| at constant spin (what the reprojection fit estimates, see fit/reprojection.py).

The fit calls the integrator many times, so it is a vectorised fixed-step RK4 over a batch of initial
states, with cubic Hermite interpolation (positions and velocities at the nodes) to the requested
times. At the default step of 1/40 s the error is below a micrometre for basketball
flights (checked in tests against scipy's solve_ivp).
"""

from __future__ import annotations

import math

import numpy as np
from scipy.optimize import brentq, least_squares

from worker.pipeline.types import PhysicsParams

DEFAULT_STEP_S = 1.0 / 40.0


def acceleration(v: np.ndarray, params: PhysicsParams, lift_linear: float = 0.0) -> np.ndarray:
    """Acceleration for velocities ``v`` float64 (..., 3) m/s -> (..., 3) m/s^2.

    ``lift_linear`` (1/s) adds a Magnus term of magnitude lift_linear |v| (constant spin).
    """
    speed = np.sqrt(np.sum(v * v, axis=-1, keepdims=True))
    a = -params.k_b * speed * v
    a[..., 1] -= params.g_eff
    if params.lift_per_speed or lift_linear:
        # n = unit(v_h x Y) = unit(-vz, 0, vx); lift = L |v| (n x v): in the vertical plane of flight.
        nx, nz = -v[..., 2], v[..., 0]
        norm = np.sqrt(nx * nx + nz * nz)
        norm = np.where(norm > 1e-9, norm, 1.0)
        nx, nz = nx / norm, nz / norm
        # n x v with n = (nx, 0, nz)
        cross = np.stack([-nz * v[..., 1], nz * v[..., 0] - nx * v[..., 2], nx * v[..., 1]], axis=-1)
        a = a + (params.lift_per_speed * speed + lift_linear) * cross
    return a


def _accel_xyz(vx: np.ndarray, vy: np.ndarray, vz: np.ndarray, k_b: float, g: float,
               lift: float | np.ndarray | None,
               lift_lin: float | np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Component-wise acceleration for a batch (B,) of velocities: the integrator's hot path.

    Same physics as :func:`acceleration`, written on separate components because the batches are
    tiny (1 to 8 flights) and numpy's per-call overhead, not arithmetic, sets the cost.
    With n = unit(v_h x Y), n x v = (-vx vy / h, h, -vz vy / h) where h = |v_h|; the Magnus term is
    (lift |v| + lift_lin) (n x v): magnitude lift |v|^2 (C_L constant) plus lift_lin |v| (C_L
    proportional to the spin parameter r w / |v|, Sawicki et al. 2003 for slow spin).
    """
    s = np.sqrt(vx * vx + vy * vy + vz * vz)
    ks = k_b * s
    ax = -ks * vx
    ay = -ks * vy - g
    az = -ks * vz
    if lift is not None or lift_lin is not None:
        h = np.sqrt(vx * vx + vz * vz)
        hs = np.where(h > 1e-9, h, 1.0)
        c = (lift * s if lift is not None else 0.0) + (lift_lin if lift_lin is not None else 0.0)
        q = c * vy / hs
        ax = ax - q * vx
        ay = ay + c * h
        az = az - q * vz
    return ax, ay, az


def _rk4_nodes(p0: np.ndarray, v0: np.ndarray, n_steps: int, h: float,
               params: PhysicsParams, lift: np.ndarray | None = None,
               lift_lin: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Integrate a batch. p0, v0 (B, 3); returns positions and velocities (n_steps + 1, B, 3).

    ``h`` may be negative (backward integration); ``lift`` (B,) overrides params.lift_per_speed per row;
    ``lift_lin`` (B,) adds a Magnus term linear in speed (1/s).
    """
    k_b, g = params.k_b, params.g_eff
    L: float | np.ndarray | None = params.lift_per_speed if lift is None else np.asarray(lift, dtype=np.float64)
    if lift is None and not params.lift_per_speed:
        L = None  # no lift: skip the Magnus term in the hot loop
    K = None if lift_lin is None else np.asarray(lift_lin, dtype=np.float64)
    B = p0.shape[0]
    P = np.empty((n_steps + 1, 3, B))
    V = np.empty_like(P)
    px, py, pz = (p0[:, i].astype(np.float64) for i in range(3))
    vx, vy, vz = (v0[:, i].astype(np.float64) for i in range(3))
    P[0] = (px, py, pz)
    V[0] = (vx, vy, vz)
    half, sixth = 0.5 * h, h / 6.0
    for i in range(n_steps):
        a1x, a1y, a1z = _accel_xyz(vx, vy, vz, k_b, g, L, K)
        a2x, a2y, a2z = _accel_xyz(vx + half * a1x, vy + half * a1y, vz + half * a1z, k_b, g, L, K)
        a3x, a3y, a3z = _accel_xyz(vx + half * a2x, vy + half * a2y, vz + half * a2z, k_b, g, L, K)
        a4x, a4y, a4z = _accel_xyz(vx + h * a3x, vy + h * a3y, vz + h * a3z, k_b, g, L, K)
        # p' = v: RK4 for the position uses the velocity stages v, v + h/2 a1, v + h/2 a2, v + h a3
        px = px + h * (vx + sixth * (a1x + a2x + a3x))
        py = py + h * (vy + sixth * (a1y + a2y + a3y))
        pz = pz + h * (vz + sixth * (a1z + a2z + a3z))
        vx = vx + sixth * (a1x + 2.0 * a2x + 2.0 * a3x + a4x)
        vy = vy + sixth * (a1y + 2.0 * a2y + 2.0 * a3y + a4y)
        vz = vz + sixth * (a1z + 2.0 * a2z + 2.0 * a3z + a4z)
        P[i + 1] = (px, py, pz)
        V[i + 1] = (vx, vy, vz)
    return np.transpose(P, (0, 2, 1)), np.transpose(V, (0, 2, 1))


def _hermite(P: np.ndarray, V: np.ndarray, h: float, tau: np.ndarray) -> np.ndarray:
    """Interpolate nodes (M+1, B, 3) at non-negative offsets tau (N,) s from node 0 -> (B, N, 3)."""
    idx = np.clip(np.floor(tau / h).astype(np.int64), 0, P.shape[0] - 2)
    s = (tau - idx * h) / h
    s2, s3 = s * s, s * s * s
    h00 = (2 * s3 - 3 * s2 + 1)[:, None, None]
    h10 = (s3 - 2 * s2 + s)[:, None, None]
    h01 = (-2 * s3 + 3 * s2)[:, None, None]
    h11 = (s3 - s2)[:, None, None]
    out = h00 * P[idx] + h10 * h * V[idx] + h01 * P[idx + 1] + h11 * h * V[idx + 1]
    return np.transpose(out, (1, 0, 2))


def simulate_batch(p0: np.ndarray, v0: np.ndarray, times_s: np.ndarray, params: PhysicsParams,
                   t0_s: float = 0.0, step_s: float = DEFAULT_STEP_S,
                   return_velocity: bool = False,
                   lift_per_speed: np.ndarray | None = None,
                   lift_linear: np.ndarray | None = None) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
    """Positions of a batch of flights at given times.

    Args:
        p0: float64 (B, 3) positions at ``t0_s``, metres (world frame, Y up).
        v0: float64 (B, 3) velocities at ``t0_s``, m/s.
        times_s: float64 (N,) absolute times, seconds; may lie before t0 (integrated backward).
        params: physics.
        t0_s: the time of the initial state.
        step_s: RK4 step.
        return_velocity: also return velocities.
        lift_per_speed: optional (B,) Magnus coefficients, one per flight, overriding
            ``params.lift_per_speed`` (lets a fit perturb the lift inside one batched call).
        lift_linear: optional (B,) coefficients (1/s) of a Magnus term of magnitude
            lift_linear * |v| in the same direction (constant spin: C_L proportional to r w / |v|).

    Returns:
        float64 (B, N, 3) positions (and (B, N, 3) velocities when asked).
    """
    p0 = np.atleast_2d(np.asarray(p0, dtype=np.float64))
    v0 = np.atleast_2d(np.asarray(v0, dtype=np.float64))
    times = np.asarray(times_s, dtype=np.float64).reshape(-1)
    B, N = p0.shape[0], times.shape[0]
    pos = np.empty((B, N, 3))
    vel = np.empty((B, N, 3)) if return_velocity else None
    for sign in (1.0, -1.0):
        mask = (times >= t0_s) if sign > 0 else (times < t0_s)
        if not np.any(mask):
            continue
        tau = (times[mask] - t0_s) * sign
        span = float(tau.max())
        n_steps = max(1, int(math.ceil(span / step_s - 1e-9)))
        h = max(span / n_steps, 1e-9)
        # Nodes carry dp/dtau (tau runs away from t0 in either direction).
        P, D = _rk4_nodes(p0, v0, n_steps, h, params, lift_per_speed, lift_linear) if sign > 0 else \
            _rk4_nodes_backward(p0, v0, n_steps, h, params, lift_per_speed, lift_linear)
        pos[:, mask] = _hermite(P, D, h, tau)
        if vel is not None:
            vel[:, mask] = _hermite_velocity(P, D, h, tau) * sign
    if return_velocity:
        return pos, vel  # type: ignore[return-value]
    return pos


def _rk4_nodes_backward(p0: np.ndarray, v0: np.ndarray, n_steps: int, h: float,
                        params: PhysicsParams, lift: np.ndarray | None = None,
                        lift_lin: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Integrate the ODE with a negative step; nodes carry dp/dtau = -v for tau = t0 - t."""
    P, V = _rk4_nodes(p0, v0, n_steps, -h, params, lift, lift_lin)
    return P, -V


def _hermite_velocity(P: np.ndarray, V: np.ndarray, h: float, tau: np.ndarray) -> np.ndarray:
    """Derivative of the Hermite interpolant (B, N, 3), m/s in the integration direction."""
    idx = np.clip(np.floor(tau / h).astype(np.int64), 0, P.shape[0] - 2)
    s = (tau - idx * h) / h
    s2 = s * s
    d00 = ((6 * s2 - 6 * s) / h)[:, None, None]
    d10 = (3 * s2 - 4 * s + 1)[:, None, None]
    d01 = ((-6 * s2 + 6 * s) / h)[:, None, None]
    d11 = (3 * s2 - 2 * s)[:, None, None]
    out = d00 * P[idx] + d10 * V[idx] + d01 * P[idx + 1] + d11 * V[idx + 1]
    return np.transpose(out, (1, 0, 2))


def _lin(lift_linear: float) -> np.ndarray | None:
    return np.array([float(lift_linear)]) if lift_linear else None


def simulate(p0: np.ndarray, v0: np.ndarray, times_s: np.ndarray, params: PhysicsParams,
             t0_s: float = 0.0, step_s: float = DEFAULT_STEP_S, lift_linear: float = 0.0) -> np.ndarray:
    """Positions (N, 3) metres of one flight from state (p0 (3,), v0 (3,)) at t0_s, at times (N,) s.

    ``lift_linear`` (1/s): optional Magnus term of magnitude lift_linear |v| (see simulate_batch).
    """
    out = simulate_batch(np.reshape(p0, (1, 3)), np.reshape(v0, (1, 3)), times_s, params, t0_s, step_s,
                         lift_linear=_lin(lift_linear))
    return out[0]  # type: ignore[index]


def state_at(p0: np.ndarray, v0: np.ndarray, t_s: float, params: PhysicsParams,
             t0_s: float = 0.0, lift_linear: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Position (3,) and velocity (3,) at time t_s of the flight with state (p0, v0) at t0_s."""
    pos, vel = simulate_batch(np.reshape(p0, (1, 3)), np.reshape(v0, (1, 3)), np.array([t_s]), params,
                              t0_s, return_velocity=True, lift_linear=_lin(lift_linear))
    return pos[0, 0], vel[0, 0]


def release_angles(v_mps: np.ndarray) -> tuple[float, float, float]:
    """(speed m/s, elevation deg, azimuth deg) of a velocity (3,) in the world frame (Y up).

    elevation = atan2(Vy, sqrt(Vx^2 + Vz^2)); azimuth = atan2(Vz, Vx) (the study's definitions).
    """
    vx, vy, vz = (float(c) for c in np.asarray(v_mps).reshape(3))
    speed = math.sqrt(vx * vx + vy * vy + vz * vz)
    elevation = math.degrees(math.atan2(vy, math.hypot(vx, vz)))
    azimuth = math.degrees(math.atan2(vz, vx))
    return speed, elevation, azimuth


def angles_jacobian(v_mps: np.ndarray) -> np.ndarray:
    """float64 (3, 3) Jacobian of (speed, elevation_deg, azimuth_deg) with respect to v (3,)."""
    vx, vy, vz = (float(c) for c in np.asarray(v_mps).reshape(3))
    s2 = vx * vx + vy * vy + vz * vz
    s = math.sqrt(s2)
    h2 = vx * vx + vz * vz
    h = math.sqrt(h2)
    d = 180.0 / math.pi
    j = np.zeros((3, 3))
    j[0] = [vx / s, vy / s, vz / s]
    # elevation = atan2(vy, h)
    j[1] = [d * (-vy * vx / (h * s2)), d * (h / s2), d * (-vy * vz / (h * s2))]
    # azimuth = atan2(vz, vx)
    j[2] = [d * (-vz / h2), 0.0, d * (vx / h2)]
    return j


def polynomial_start(times_s: np.ndarray, points_m: np.ndarray, t0_s: float,
                     g_eff: float) -> tuple[np.ndarray, np.ndarray]:
    """Closed-form start for a 3D fit: least squares p0 + v0 tau + g tau^2 / 2 (no drag).

    Args:
        times_s: (N,) seconds; points_m: (N, 3) metres; t0_s: the time of the state.

    Returns:
        p0 (3,), v0 (3,) at t0_s.
    """
    tau = np.asarray(times_s, dtype=np.float64) - t0_s
    pts = np.asarray(points_m, dtype=np.float64).copy()
    pts[:, 1] += 0.5 * g_eff * tau**2
    A = np.stack([np.ones_like(tau), tau], axis=1)
    coef, *_ = np.linalg.lstsq(A, pts, rcond=None)
    return coef[0], coef[1]


def fit_3d(times_s: np.ndarray, points_m: np.ndarray, params: PhysicsParams, t0_s: float | None = None,
           p0_fixed: np.ndarray | None = None, loss: str = "linear") -> tuple[np.ndarray, np.ndarray, float]:
    """Fit the drag ODE to a 3D trajectory (the study's Section 4.7 and 5.3).

    Args:
        times_s: (N,) seconds.
        points_m: (N, 3) metres, world frame.
        params: physics.
        t0_s: the time of the fitted state (default: the first sample's time).
        p0_fixed: when given, the initial position is held at this value and only v0 is fitted
            (the study's choice: P0 is the first observed point).
        loss: scipy least_squares loss (``linear``, ``soft_l1``, ``huber``).

    Returns:
        p0 (3,) m, v0 (3,) m/s at t0_s, and the RMS 3D residual in metres.
    """
    times = np.asarray(times_s, dtype=np.float64).reshape(-1)
    pts = np.asarray(points_m, dtype=np.float64).reshape(-1, 3)
    if times.size < 3:
        raise ValueError("fit_3d needs at least 3 samples")
    t0 = float(times[0]) if t0_s is None else float(t0_s)
    p_init, v_init = polynomial_start(times, pts, t0, params.g_eff)
    if p0_fixed is not None:
        p_fix = np.asarray(p0_fixed, dtype=np.float64).reshape(3)

        def resid_v(x: np.ndarray) -> np.ndarray:
            return (simulate(p_fix, x, times, params, t0) - pts).ravel()

        sol = least_squares(resid_v, v_init, loss=loss, x_scale=1.0, method="trf")
        p0, v0 = p_fix, sol.x
    else:
        def resid(x: np.ndarray) -> np.ndarray:
            return (simulate(x[:3], x[3:], times, params, t0) - pts).ravel()

        sol = least_squares(resid, np.concatenate([p_init, v_init]), loss=loss, method="trf")
        p0, v0 = sol.x[:3], sol.x[3:]
    res = simulate(p0, v0, times, params, t0) - pts
    rmse = float(np.sqrt(np.mean(np.sum(res * res, axis=1))))
    return np.asarray(p0, dtype=np.float64), np.asarray(v0, dtype=np.float64), rmse


def plane_crossing(p0: np.ndarray, v0: np.ndarray, params: PhysicsParams, height_m: float,
                   t0_s: float = 0.0, t_max_s: float = 3.0, step_s: float = DEFAULT_STEP_S,
                   lift_linear: float = 0.0) -> tuple[float, np.ndarray, np.ndarray] | None:
    """First downward crossing of the horizontal plane y = height_m after the apex.

    The crossing is bracketed on the step grid, then solved to 1e-9 s (Brent's method on the
    integrated height), so the entry angle and the crossing point carry no grid error.

    Returns (time_s, position (3,), velocity (3,)) or None when the flight never comes down through it.
    """
    n = int(math.ceil(t_max_s / step_s))
    times = t0_s + np.arange(n + 1) * step_s
    pos, vel = simulate_batch(np.reshape(p0, (1, 3)), np.reshape(v0, (1, 3)), times, params, t0_s,
                              step_s, return_velocity=True, lift_linear=_lin(lift_linear))
    y = pos[0, :, 1]
    vy = vel[0, :, 1]
    for i in range(1, n + 1):
        if vy[i] < 0 and y[i - 1] >= height_m > y[i]:
            def dy(t: float) -> float:
                return float(simulate(p0, v0, np.array([t]), params, t0_s, lift_linear=lift_linear)[0, 1]
                             - height_m)

            t = float(brentq(dy, float(times[i - 1]), float(times[i]), xtol=1e-10))
            p, v = state_at(p0, v0, t, params, t0_s, lift_linear)
            return t, p, v
    return None


def apex(p0: np.ndarray, v0: np.ndarray, params: PhysicsParams, t0_s: float = 0.0,
         t_max_s: float = 3.0, lift_linear: float = 0.0) -> tuple[float, np.ndarray]:
    """(time_s, position (3,)) of the highest point of the flight (vertical velocity zero).

    The RK4 nodes bracket the apex; on the cubic Hermite segment between them the vertical velocity
    is a quadratic in time, solved exactly (no root finder, one integration).
    """
    h = DEFAULT_STEP_S
    n = int(math.ceil(t_max_s / h))
    P, V = _rk4_nodes(np.reshape(np.asarray(p0, dtype=np.float64), (1, 3)),
                      np.reshape(np.asarray(v0, dtype=np.float64), (1, 3)), n, h, params, None, _lin(lift_linear))
    y, vy = P[:, 0, 1], V[:, 0, 1]
    up = np.flatnonzero((vy[:-1] > 0) & (vy[1:] <= 0))
    if up.size == 0:
        i = int(np.argmax(y))
        return float(t0_s + i * h), P[i, 0].copy()
    i = int(up[0])
    y0, y1, w0, w1 = y[i], y[i + 1], h * vy[i], h * vy[i + 1]
    # d/ds of the Hermite cubic: A s^2 + B s + C
    A = 6 * y0 + 3 * w0 - 6 * y1 + 3 * w1
    B = -6 * y0 - 4 * w0 + 6 * y1 - 2 * w1
    C = w0
    if abs(A) > 1e-15:
        disc = max(B * B - 4 * A * C, 0.0)
        roots = [(-B - math.sqrt(disc)) / (2 * A), (-B + math.sqrt(disc)) / (2 * A)]
        inside = [r for r in roots if -1e-9 <= r <= 1 + 1e-9]
        s_ap = min(max(inside[0] if inside else -C / B, 0.0), 1.0)
    else:
        s_ap = min(max(-C / B, 0.0), 1.0) if abs(B) > 1e-15 else 0.0
    s2, s3 = s_ap * s_ap, s_ap**3
    pos = (2 * s3 - 3 * s2 + 1) * P[i, 0] + (s3 - 2 * s2 + s_ap) * h * V[i, 0] + \
        (-2 * s3 + 3 * s2) * P[i + 1, 0] + (s3 - s2) * h * V[i + 1, 0]
    return float(t0_s + (i + s_ap) * h), pos
