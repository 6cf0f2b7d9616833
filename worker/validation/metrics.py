"""Matching and metrics (the study's Sections 5.4 and 5.5; docs/validation.md, steps 2 and 3).

Entry points: :func:`match_shots` (detections to GT shots, one to one), :func:`shot_errors` (one matched
shot's errors), :func:`summarize` / :func:`aggregate` / :func:`combine` (the validation document and its
pooled metrics) and :func:`bland_altman`; the study's figures (``STUDY_TABLE_1`` ...) to compare with.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from worker.pipeline import physics
from worker.pipeline.types import PhysicsParams
from worker.validation.gt_release import GtShot
from worker.validation.jsonable import json_ready
from worker.validation.truth_io import Truth

if TYPE_CHECKING:
    # the detected shot is parsed with its result document (validate.parse_result)
    from worker.validation.validate import MonoShot

#: Metric keys of the ``metrics`` object, in the study's Table 1 order.
METRIC_KEYS: tuple[str, ...] = (
    "temporal_error_s", "release_position_error_m", "initial_offset_m", "rmse_m", "max_deviation_m",
    "tracked_pct", "speed_error_mps", "elevation_error_deg", "azimuth_error_deg",
)


#: Row labels of Table 1 for each metric key.
METRIC_LABELS: dict[str, str] = {
    "temporal_error_s": "Temporal error (s)",
    "release_position_error_m": "Initial release position error (m)",
    "initial_offset_m": "Initial spatial offset at T_GT (m)",
    "rmse_m": "3D RMSE (m)",
    "max_deviation_m": "Maximum deviation (m)",
    "tracked_pct": "GT trajectory tracked (%)",
    "speed_error_mps": "Speed MAE (m/s)",
    "elevation_error_deg": "Elevation angle MAE (deg)",
    "azimuth_error_deg": "Azimuth angle MAE (deg)",
}


#: The study's Table 1 (N = 67 shots): mean, SD, median, IQR per metric.
STUDY_TABLE_1: dict[str, dict[str, float]] = {
    "temporal_error_s": {"mean": 0.0270, "sd": 0.0164, "median": 0.0250, "iqr": 0.0209},
    "release_position_error_m": {"mean": 0.4202, "sd": 0.1407, "median": 0.4052, "iqr": 0.1894},
    "initial_offset_m": {"mean": 0.3831, "sd": 0.1242, "median": 0.3725, "iqr": 0.1828},
    "rmse_m": {"mean": 0.2392, "sd": 0.0751, "median": 0.2361, "iqr": 0.0750},
    "max_deviation_m": {"mean": 0.3863, "sd": 0.1498, "median": 0.3830, "iqr": 0.1534},
    "tracked_pct": {"mean": 94.75, "sd": 11.28, "median": 100.00, "iqr": 3.55},
    "speed_error_mps": {"mean": 0.5710, "sd": 0.2233, "median": 0.6047, "iqr": 0.2938},
    "elevation_error_deg": {"mean": 13.6223, "sd": 4.4362, "median": 13.8966, "iqr": 5.7872},
    "azimuth_error_deg": {"mean": 8.8472, "sd": 3.2349, "median": 9.0655, "iqr": 4.1196},
}
STUDY_N_SHOTS = 67

#: The study's Bland-Altman figures (Section 6.2, Figure 5): bias and 95% limits of agreement, mono - GT.
STUDY_BLAND_ALTMAN: dict[str, dict[str, float]] = {
    "speed_mps": {"bias": 0.57, "loa_low": 0.1, "loa_high": 1.01},
    "elevation_deg": {"bias": -13.62, "loa_low": -22.4, "loa_high": -4.99},
    "azimuth_deg": {"bias": -8.85, "loa_low": -15.0, "loa_high": -2.55},
}


PARAM_KEYS: tuple[str, ...] = ("speed_mps", "elevation_deg", "azimuth_deg")
_PARAM_ERROR_KEY = {"speed_mps": "speed_error_mps", "elevation_deg": "elevation_error_deg",
                    "azimuth_deg": "azimuth_error_deg"}


class _MonoModel:
    """Positions and velocities of a detected shot at any time.

    With ``release.velocity_mps`` the result's fitted state is integrated with its own physics
    (``options.physics``). Otherwise the trajectory samples are used: linear interpolation inside
    their span, and a local quadratic (fitted to the samples within ``local_s`` of the asked time)
    for velocities and for extrapolation outside it; that needs no assumption about the physics.
    """

    def __init__(self, shot: MonoShot, phys: PhysicsParams, local_s: float = 0.1) -> None:
        self.shot = shot
        self.phys = phys
        self.local_s = local_s
        self._state: tuple[np.ndarray, np.ndarray, float] | None = None
        if shot.v0_mps is not None and shot.p0_m is not None:
            self._state = (shot.p0_m, shot.v0_mps, shot.t_release_s)
            self.source = "velocity"
        elif shot.traj_t_s.size >= 3:
            self.source = "trajectory"
        else:
            self.source = "none"

    def samples(self, t_lo: float, t_hi: float, rate_hz: float = 240.0) -> tuple[np.ndarray, np.ndarray]:
        """The reconstructed trajectory as reported: its samples, else the model at ``rate_hz``."""
        s = self.shot
        if s.traj_t_s.size >= 2:
            return s.traj_t_s, s.traj_xyz
        if self._state is None:
            return np.empty(0), np.empty((0, 3))
        start = s.t_release_s
        if t_hi <= start:
            return np.empty(0), np.empty((0, 3))
        times = start + np.arange(0.0, t_hi - start + 1e-9, 1.0 / rate_hz)
        return times, self.position(times)

    def _local_quadratic(self, t_s: float) -> np.ndarray | None:
        """Polynomial coefficients (deg + 1, 3) [p, v, a/2, ...] about t_s from the nearest samples."""
        s = self.shot
        if s.traj_t_s.size < 3:
            return None
        ts = s.traj_t_s
        anchor = float(np.clip(t_s, ts[0], ts[-1]))
        sel = np.abs(ts - anchor) <= self.local_s
        if int(sel.sum()) < 3:
            sel = np.zeros(ts.size, dtype=bool)
            sel[np.argsort(np.abs(ts - anchor))[:3]] = True
        tau = ts[sel] - t_s
        # A cubic where the samples allow: drag changes the acceleration along a 0.1 s window.
        deg = 3 if int(sel.sum()) >= 6 else 2
        A = np.stack([tau**k for k in range(deg + 1)], axis=1)
        coef, *_ = np.linalg.lstsq(A, s.traj_xyz[sel], rcond=None)
        return coef

    def position(self, times: np.ndarray) -> np.ndarray:
        """(N, 3) positions; inside the sample span by interpolation, outside by the model."""
        times = np.asarray(times, dtype=np.float64).reshape(-1)
        s = self.shot
        out = np.full((times.size, 3), np.nan)
        inside = np.zeros(times.size, dtype=bool)
        if s.traj_t_s.size >= 2:
            inside = (times >= s.traj_t_s[0] - 1e-9) & (times <= s.traj_t_s[-1] + 1e-9)
            for c in range(3):
                out[inside, c] = np.interp(times[inside], s.traj_t_s, s.traj_xyz[:, c])
        outside = np.flatnonzero(~inside)
        if outside.size and self._state is not None:
            p0, v0, t0 = self._state
            out[outside] = physics.simulate(p0, v0, times[outside], self.phys, t0)
        elif outside.size:
            for k in outside:
                coef = self._local_quadratic(float(times[k]))
                if coef is not None:
                    out[k] = coef[0]
        return out

    def velocity(self, t_s: float) -> np.ndarray | None:
        """(3,) velocity at t_s, m/s (None when the result gives no way to know)."""
        if self._state is not None:
            p0, v0, t0 = self._state
            return physics.state_at(p0, v0, t_s, self.phys, t0)[1]
        coef = self._local_quadratic(t_s)
        return None if coef is None else coef[1]


def match_shots(t_mono_s: Sequence[float], t_gt_s: Sequence[float], tolerance_s: float = 0.5
                ) -> list[tuple[int, int]]:
    """One-to-one pairs (detection index, GT index) within +/- tolerance_s, closest pairs first."""
    pairs = sorted(((abs(a - b), i, j) for i, a in enumerate(t_mono_s) for j, b in enumerate(t_gt_s)
                    if abs(a - b) <= tolerance_s), key=lambda x: (x[0], x[1], x[2]))
    used_i: set[int] = set()
    used_j: set[int] = set()
    out: list[tuple[int, int]] = []
    for _, i, j in pairs:
        if i in used_i or j in used_j:
            continue
        used_i.add(i)
        used_j.add(j)
        out.append((i, j))
    return sorted(out)


def _wrap_deg(d: float) -> float:
    return (d + 180.0) % 360.0 - 180.0


def _gt_window_end(truth: Truth, gt: GtShot, x_end: float | None) -> float:
    """End of the GT analysis window: the first crossing of X = x_end after T_GT, else the impact."""
    t = truth.times_s[gt.index:gt.end_index + 1]
    x = truth.xyz[gt.index:gt.end_index + 1, 0]
    if x_end is None:
        return float(t[-1])
    return _first_crossing(t, x, x_end, float(t[-1]))


def _first_crossing(t: np.ndarray, x: np.ndarray, x_end: float, default: float) -> float:
    """Time at which x first reaches x_end (linear between samples), else ``default``."""
    if x.size and x[0] >= x_end:
        return float(t[0])
    above = np.flatnonzero(np.isfinite(x) & (x >= x_end))
    if above.size == 0:
        return default
    k = int(above[0])
    frac = (x_end - x[k - 1]) / (x[k] - x[k - 1])
    return float(t[k - 1] + frac * (t[k] - t[k - 1]))


def _interp_truth(truth: Truth, times: np.ndarray) -> np.ndarray:
    """Raw truth positions at ``times`` (linear between the 240 Hz samples, over lost ones), (N, 3) m."""
    ok = np.all(np.isfinite(truth.xyz), axis=1)
    return np.stack([np.interp(times, truth.times_s[ok], truth.xyz[ok, c]) for c in range(3)], axis=1)


def shot_errors(truth: Truth, gt: GtShot, mono: MonoShot, phys_mono: PhysicsParams,
                 x_end: float | None = 2.8) -> dict[str, Any]:
    """The study's Section 5.5 metrics for one matched shot.

    Returns:
        A JSON-ready record: the nine metric keys (absolute errors), signed parameter errors, the GT
        and monocular parameters at T_GT and details (overlap, sources).
    """
    model = _MonoModel(mono, phys_mono)
    t_gt = gt.t_gt_s
    rec: dict[str, Any] = {"status": "matched", "detection_index": mono.index, "t_mono_s": mono.t_release_s,
                           "t_gt_s": t_gt}
    rec["temporal_error_signed_s"] = mono.t_release_s - t_gt
    rec["temporal_error_s"] = abs(mono.t_release_s - t_gt)
    rec["release_position_error_m"] = (float(np.linalg.norm(mono.p0_m - gt.p0_m))
                                       if mono.p0_m is not None else math.nan)
    p_at = model.position(np.array([t_gt]))[0]
    rec["initial_offset_m"] = float(np.linalg.norm(p_at - gt.p0_m))

    # Trajectory comparison over the analysis window [T_GT, GT reaches X = x_end (or its impact)],
    # on the monocular samples inside it (up to the monocular track's natural end), GT interpolated
    # to their times. The window is the GT's, in time, for both: a monocular X bias must show in the
    # RMSE, not as a shorter "tracked" percentage.
    t_win_end = _gt_window_end(truth, gt, x_end)
    tm, pm = model.samples(t_gt, t_win_end)
    if tm.size:
        keep = tm >= t_gt - 1e-9
        tm, pm = tm[keep], pm[keep]
    t_mono_end = float(tm[-1]) if tm.size else math.nan
    ov_lo = max(t_gt, float(tm[0])) if tm.size else math.nan
    ov_hi = min(t_win_end, t_mono_end) if tm.size else math.nan
    gt_dur = t_win_end - t_gt
    if tm.size and ov_hi >= ov_lo:
        sel = (tm >= ov_lo - 1e-9) & (tm <= ov_hi + 1e-9)
        ts, ps = tm[sel], pm[sel]
    else:
        ts, ps = np.empty(0), np.empty((0, 3))
    if ts.size:
        d = np.linalg.norm(ps - _interp_truth(truth, ts), axis=1)
        rec["rmse_m"] = float(np.sqrt(np.mean(d * d)))
        rec["max_deviation_m"] = float(np.max(d))
        overlap = ov_hi - ov_lo
        rec["tracked_pct"] = float(100.0 * min(1.0, overlap / gt_dur)) if gt_dur > 0 else 100.0
    else:
        overlap = 0.0
        rec["rmse_m"] = math.nan
        rec["max_deviation_m"] = math.nan
        rec["tracked_pct"] = 0.0
    rec["n_compared"] = int(ts.size)
    rec["overlap_s"] = overlap
    rec["gt_window_s"] = gt_dur

    # Release parameters on the aligned trajectories: both at T_GT.
    v_mono = model.velocity(t_gt)
    if v_mono is not None:
        sp, el, az = physics.release_angles(v_mono)
        source = model.source
    elif None not in (mono.speed_mps, mono.elevation_deg, mono.azimuth_deg):
        sp, el, az = mono.speed_mps, mono.elevation_deg, mono.azimuth_deg  # type: ignore[assignment]
        source = "reported"
    else:
        sp = el = az = math.nan
        source = "none"
    mono_params = {"speed_mps": sp, "elevation_deg": el, "azimuth_deg": az}
    signed = {"speed_mps": sp - gt.speed_mps, "elevation_deg": el - gt.elevation_deg,
              "azimuth_deg": _wrap_deg(az - gt.azimuth_deg) if math.isfinite(az) else math.nan}
    for k, ek in _PARAM_ERROR_KEY.items():
        rec[ek] = abs(signed[k])
    rec["signed"] = signed
    rec["mono"] = {**mono_params, "params_at": "t_gt", "source": source, "p0_m": mono.p0_m,
                   "position_at_t_gt_m": p_at}
    # What the user reads: the reported parameters at the detected release, against the GT free
    # flight's state at that same instant (extrapolated back through the hand phase when early).
    reported: dict[str, Any] = {}
    if None not in (mono.speed_mps, mono.elevation_deg, mono.azimuth_deg):
        _, v_gt_at = physics.state_at(gt.p0_m, gt.v0_mps, mono.t_release_s, gt.physics, t_gt)
        g_sp, g_el, g_az = physics.release_angles(v_gt_at)
        reported = {"speed_mps": mono.speed_mps - g_sp, "elevation_deg": mono.elevation_deg - g_el,  # type: ignore[operator]
                    "azimuth_deg": _wrap_deg(mono.azimuth_deg - g_az)}  # type: ignore[operator]
    rec["reported_signed_at_release"] = reported
    rec["gt"] = gt.to_dict()
    return rec


def _stats(values: Iterable[float]) -> dict[str, float | None]:
    """mean, SD (ddof 1), median and IQR (75th - 25th percentile) of the finite values (None if none)."""
    arr = np.asarray([v for v in values if v is not None and math.isfinite(v)], dtype=np.float64)
    if arr.size == 0:
        return {"mean": None, "sd": None, "median": None, "iqr": None}
    q25, q50, q75 = np.percentile(arr, [25, 50, 75])
    return {"mean": float(np.mean(arr)), "sd": float(np.std(arr, ddof=1)) if arr.size > 1 else None,
            "median": float(q50), "iqr": float(q75 - q25)}


def _matched(records: Iterable[Mapping[str, Any]]) -> list[Mapping[str, Any]]:
    return [r for r in records if r.get("status", "matched") == "matched"]


def aggregate(records: Iterable[Mapping[str, Any]]) -> dict[str, dict[str, float | None]]:
    """The ``metrics`` object from per-shot records (matched ones; any number of clips pooled).

    Args:
        records: per-shot dicts as in ``validate(...)["shots"]`` (records whose ``status`` is not
            ``matched`` are ignored, so the ``shots`` lists of several clips can simply be concatenated).

    Returns:
        ``{metric: {"mean", "sd", "median", "iqr"}}`` for the nine METRIC_KEYS (None where no value).
    """
    rows = _matched(records)
    return {k: _stats(r.get(k, math.nan) if r.get(k) is not None else math.nan for r in rows)
            for k in METRIC_KEYS}


def bland_altman(records: Iterable[Mapping[str, Any]]) -> dict[str, dict[str, Any]]:
    """Bias and 95% limits of agreement (bias +/- 1.96 SD) of mono - GT for speed, elevation, azimuth.

    Returns:
        ``{param: {"n", "bias", "sd", "loa_low", "loa_high", "mean": [...], "diff": [...]}}``; the
        per-shot means ((mono + GT) / 2) and differences are kept for the plots.
    """
    rows = _matched(records)
    out: dict[str, dict[str, Any]] = {}
    for k in PARAM_KEYS:
        diffs, means = [], []
        for r in rows:
            d = (r.get("signed") or {}).get(k)
            g = (r.get("gt") or {}).get(k)
            if d is None or g is None or not math.isfinite(d):
                continue
            diffs.append(float(d))
            # mono = GT + diff; the Bland-Altman x axis is the mean of the two methods.
            means.append(float(g) + 0.5 * float(d))
        arr = np.asarray(diffs)
        if arr.size:
            bias = float(arr.mean())
            sd = float(arr.std(ddof=1)) if arr.size > 1 else math.nan
            out[k] = {"n": int(arr.size), "bias": bias, "sd": sd, "loa_low": bias - 1.96 * sd,
                      "loa_high": bias + 1.96 * sd, "mean": means, "diff": diffs}
        else:
            out[k] = {"n": 0, "bias": None, "sd": None, "loa_low": None, "loa_high": None,
                      "mean": [], "diff": []}
    return json_ready(out)


def _delay_stats(records: Iterable[Mapping[str, Any]]) -> dict[str, float | None] | None:
    raw = [(r.get("gt") or {}).get("release_delay_s") for r in records if r.get("status") in
           ("matched", "missed")]
    delays = [float(d) for d in raw if d is not None]
    return _stats(delays) if delays else None


def summarize(records: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """The validation document from per-shot records (matched, ``false_shot`` and ``missed``).

    Exactly ``matched``, ``truth_shots``, ``false_shots``, ``metrics`` and ``shots``, plus
    ``gt_release_delay_s`` when the GT shots know their true release (a phase column). Bland-Altman
    figures are derived from ``shots`` with :func:`bland_altman`.
    """
    matched = _matched(records)
    doc: dict[str, Any] = {
        "matched": len(matched),
        "truth_shots": sum(1 for r in records if r.get("status", "matched") in ("matched", "missed")),
        "false_shots": sum(1 for r in records if r.get("status") == "false_shot"),
        "metrics": aggregate(records),
        "shots": [dict(r) for r in records],
    }
    delay = _delay_stats(records)
    if delay is not None:
        doc["gt_release_delay_s"] = delay
    return json_ready(doc)


def combine(docs: Iterable[Mapping[str, Any]]) -> dict[str, Any]:
    """Pool several clips' validation documents into one (counts summed, metrics over all shots)."""
    records: list[Mapping[str, Any]] = []
    for d in docs:
        records.extend(d.get("shots", []))
    return summarize(records)
