"""physics.py: the integrator against scipy, the batched lift override, angles, Brancazio's limit."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.optimize import brentq, minimize_scalar

from worker.pipeline import physics
from worker.pipeline.fit.model import FIT_STEP_S
from worker.pipeline.types import PhysicsParams


def _reference(p0: np.ndarray, v0: np.ndarray, times: np.ndarray, params: PhysicsParams) -> np.ndarray:
    def rhs(_t: float, s: np.ndarray) -> np.ndarray:
        return np.concatenate([s[3:], physics.acceleration(s[3:][None, :], params)[0]])

    out = np.empty((times.size, 3))
    for sign in (1.0, -1.0):
        sel = times >= 0 if sign > 0 else times < 0
        if not np.any(sel):
            continue
        end = float(times[sel].max() if sign > 0 else times[sel].min())
        sol = solve_ivp(rhs, (0.0, end), np.concatenate([p0, v0]), method="DOP853", rtol=1e-12,
                        atol=1e-13, dense_output=True)
        out[sel] = sol.sol(times[sel])[:3].T
    return out


@pytest.mark.parametrize("lift", [0.0, 0.01], ids=["drag", "drag+lift"])
@pytest.mark.parametrize("step_s,tol_m", [(physics.DEFAULT_STEP_S, 1e-6), (FIT_STEP_S, 5e-5)],
                         ids=["default-step", "fit-step"])
def test_simulate_agrees_with_solve_ivp(lift: float, step_s: float, tol_m: float) -> None:
    params = PhysicsParams(lift_per_speed=lift)
    p0 = np.array([0.0, 2.13, 0.1])
    v0 = np.array([4.4, 5.7, -0.1])
    times = np.linspace(-0.3, 1.3, 97)   # backward and forward of t0
    ref = _reference(p0, v0, times, params)
    got = physics.simulate(p0, v0, times + 0.5, params, t0_s=0.5, step_s=step_s)
    assert np.max(np.abs(got - ref)) < tol_m
    # the velocities too (Hermite derivative)
    _, vel = physics.simulate_batch(p0[None], v0[None], np.array([1.2]), params, 0.0, step_s,
                                    return_velocity=True)
    h = 1e-4
    ref_v = (_reference(p0, v0, np.array([1.2 + h]), params) - _reference(p0, v0, np.array([1.2 - h]), params)) / (2 * h)
    assert np.max(np.abs(vel[0, 0] - ref_v[0])) < 50 * tol_m


def test_batched_lift_override_equals_separate_runs() -> None:
    params = PhysicsParams()
    p0 = np.array([[0.0, 1.0, 0.0], [0.1, 1.1, 0.0], [0.2, 0.9, 0.1]])
    v0 = np.array([[4.0, 5.0, 0.0], [4.2, 4.8, 0.2], [3.9, 5.5, -0.1]])
    lifts = np.array([0.0, 0.01, 0.02])
    times = np.linspace(0.0, 0.8, 20)
    batch = physics.simulate_batch(p0, v0, times, params, lift_per_speed=lifts)
    for i, L in enumerate(lifts):
        single = physics.simulate(p0[i], v0[i], times, PhysicsParams(lift_per_speed=float(L)))
        assert np.allclose(batch[i], single, atol=1e-12)
    assert not np.allclose(batch[0], batch[2], atol=1e-3)  # the lift really acts


def test_linear_lift_matches_acceleration_and_solve_ivp() -> None:
    params = PhysicsParams()
    K = 0.07
    p0, v0 = np.array([0.0, 1.0, 0.0]), np.array([3.0, 4.0, 0.5])

    def rhs(_t: float, s: np.ndarray) -> np.ndarray:
        return np.concatenate([s[3:], physics.acceleration(s[3:][None, :], params, lift_linear=K)[0]])

    sol = solve_ivp(rhs, (0.0, 1.0), np.concatenate([p0, v0]), method="DOP853", rtol=1e-12, atol=1e-13,
                    dense_output=True)
    t = np.linspace(0.0, 1.0, 30)
    got = physics.simulate(p0, v0, t, params, lift_linear=K)
    assert np.max(np.abs(got - sol.sol(t)[:3].T)) < 1e-6
    a = physics.acceleration(v0[None], PhysicsParams(cd=0.0, g_mps2=0.0, buoyancy=False), lift_linear=K)[0]
    assert math.isclose(np.linalg.norm(a), K * np.linalg.norm(v0), rel_tol=1e-12) and a[1] > 0


def test_lift_is_perpendicular_and_in_the_vertical_plane() -> None:
    params = PhysicsParams(cd=0.0, buoyancy=False, lift_per_speed=0.01, g_mps2=0.0)
    v = np.array([[3.0, 4.0, 1.0]])
    a = physics.acceleration(v, params)[0]
    assert abs(a @ v[0]) < 1e-12
    assert abs(np.linalg.det(np.stack([a, v[0], [0.0, 1.0, 0.0]]))) < 1e-12
    assert a[1] > 0  # backspin (positive lift) pushes a forward-moving ball up
    assert math.isclose(np.linalg.norm(a), 0.01 * float(np.sum(v * v)), rel_tol=1e-12)


def test_angles_jacobian_matches_finite_differences() -> None:
    v = np.array([4.1, 5.3, 0.4])
    J = physics.angles_jacobian(v)
    num = np.zeros((3, 3))
    for k in range(3):
        d = np.zeros(3)
        d[k] = 1e-6
        num[:, k] = (np.array(physics.release_angles(v + d)) - np.array(physics.release_angles(v - d))) / 2e-6
    assert np.allclose(J, num, atol=1e-5)


def _speed_through(target: np.ndarray, start: np.ndarray, elev_deg: float, params: PhysicsParams) -> float:
    """The launch speed at elevation elev_deg whose flight passes through target (x, y)."""
    e = math.radians(elev_deg)

    def height_miss(speed: float) -> float:
        v0 = speed * np.array([math.cos(e), math.sin(e), 0.0])
        # time at which the ball reaches the target's x (drag-free: exact; else by bisection)
        t_x = brentq(lambda t: physics.simulate(start, v0, np.array([t]), params)[0, 0] - target[0],
                     1e-3, 5.0)
        return float(physics.simulate(start, v0, np.array([t_x]), params)[0, 1] - target[1])

    return brentq(height_miss, 5.0, 15.0, xtol=1e-10)


def test_brancazio_minimum_speed_free_throw_without_drag() -> None:
    """No drag: min-speed launch = 45 deg + half the angle to the rim (51.2 deg, 7.15 m/s; docs/physics.md, P2)."""
    params = PhysicsParams(cd=0.0, buoyancy=False, g_mps2=9.81)
    start = np.array([0.0, 2.13, 0.0])
    rim = np.array([4.19, 3.05, 0.0])
    res = minimize_scalar(lambda e: _speed_through(rim, start, e, params), bounds=(40.0, 65.0),
                          method="bounded", options={"xatol": 1e-4})
    expected = 45.0 + 0.5 * math.degrees(math.atan2(rim[1] - start[1], rim[0] - start[0]))
    assert abs(res.x - expected) < 0.05
    assert abs(res.x - 51.2) < 0.1
    assert abs(res.fun - 7.15) < 0.01
    # With drag the same shot needs more speed (the solver is not blind to the physics).
    with_drag = minimize_scalar(lambda e: _speed_through(rim, start, e, PhysicsParams()), bounds=(40.0, 65.0),
                                method="bounded", options={"xatol": 1e-3})
    assert with_drag.fun > res.fun + 0.05


def test_plane_crossing_and_apex_without_drag_match_closed_form() -> None:
    params = PhysicsParams(cd=0.0, buoyancy=False)
    p0, v0 = np.array([0.0, 2.0, 0.0]), np.array([4.0, 6.0, 0.5])
    g = params.g_eff
    t_apex, p_apex = physics.apex(p0, v0, params)
    assert abs(p_apex[1] - (2.0 + 36.0 / (2 * g))) < 1e-6
    assert abs(t_apex - 6.0 / g) < 1e-6
    t, pos, vel = physics.plane_crossing(p0, v0, params, 3.05)
    # y(t) = 2 + 6t - g t^2 / 2 = 3.05, falling branch
    disc = 36 - 2 * g * 1.05
    t_exact = (6 + math.sqrt(disc)) / g
    assert abs(t - t_exact) < 1e-6
    assert np.allclose(pos, p0 + v0 * t_exact + 0.5 * params.gravity_vec * t_exact**2, atol=1e-5)
    assert vel[1] < 0
