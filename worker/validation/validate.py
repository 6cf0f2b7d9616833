"""Validation against ground truth: the reference study's Section 5, so our figures stand beside its Table 1.

Steps (see docs/validation.md), each in its module: ``gt_release`` (1), ``metrics`` (2, 3), ``sync``
(the offset); this one reads the result document and runs them (:func:`validate`).

1. GT release ``T_GT`` (Section 5.3): Savitzky-Golay (window 25, order 2) second derivative of the
   240 Hz vertical position; after an initial upward acceleration (a_y above ``launch_accel_mps2``),
   the first sample where a_y stays within +/-1.0 m/s^2 of -9.81 for at least 0.05 s. The GT segment
   runs from ``T_GT`` to the impact (the smoothed acceleration leaves the band, vertically or
   horizontally, then extended sample by sample while the raw positions still follow the free-flight
   fit) and is fitted with the drag ODE (``physics.fit_3d``, g 9.81, no buoyancy as in the study) to
   give P0_GT, speed, elevation and azimuth at ``T_GT``. The truth's ``phase`` column is never used to
   find ``T_GT``; when present it gives the true release, and the heuristic's delay is reported.
2. Matching (Section 5.4): each detected release time (+ the synchronisation offset) is paired with
   the nearest ``T_GT`` within +/-0.5 s, one to one, closest pairs first. Unpaired detections are
   false shots; unpaired GT shots are misses.
3. Metrics (Section 5.5) per matched shot, aggregated as mean, SD (ddof 1), median and IQR.

Time convention: ``t_truth = t_video + offset_s`` (``offset_s`` is what ``sync_offset`` returns).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from worker.pipeline.errors import ResultError, TruthError
from worker.pipeline.result import read as result_read
from worker.pipeline.types import PhysicsParams
from worker.validation.gt_release import GtReleaseParams, GtShot, find_gt_releases
from worker.validation.metrics import match_shots, shot_errors, summarize
from worker.validation.truth_io import Truth, regrid

logger = logging.getLogger(__name__)

# --------------------------------------------------------------------------------------------------
# Result documents


@dataclass(frozen=True)
class MonoShot:
    """One detected shot of a result document, times already on the truth's time base."""

    index: int
    t_release_s: float
    p0_m: np.ndarray | None
    v0_mps: np.ndarray | None
    traj_t_s: np.ndarray
    traj_xyz: np.ndarray
    speed_mps: float | None
    elevation_deg: float | None
    azimuth_deg: float | None


def _vec3(value: Any, where: str) -> np.ndarray | None:
    if value is None:
        return None
    try:
        arr = np.asarray(value, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError) as exc:
        raise TruthError(f"result: {where} must be 3 numbers ({exc})") from exc
    if arr.size != 3 or not np.all(np.isfinite(arr)):
        raise TruthError(f"result: {where} must be 3 finite numbers, got {value!r}")
    return arr


def _num(value: Any, where: str, required: bool = False) -> float | None:
    if value is None:
        if required:
            raise TruthError(f"result: {where} is missing")
        return None
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(float(value)):
        raise TruthError(f"result: {where} must be a finite number, got {value!r}")
    return float(value)


def parse_result(result_doc: Mapping[str, Any], offset_s: float = 0.0) -> list[MonoShot]:
    """The detected shots of a ``monoshot.result/1`` document, shifted to the truth's time base.

    Raises:
        TruthError: the document is not a result or a shot lacks its release time.
    """
    out: list[MonoShot] = []
    try:
        shots = result_read.read_document(result_doc, any_version=True)["shots"]
        for k, shot in enumerate(shots):
            n = result_read.shot_numbers(result_read.read_shot(shot, k), k)
            flight = result_read.trajectory(shot, k)
            assert n.release_time_s is not None  # read_shot requires it
            traj_t = flight.time_s + offset_s
            traj_p = flight.position_m
            order = np.argsort(traj_t, kind="stable")
            traj_t, traj_p = traj_t[order], traj_p[order]
            if traj_t.size > 1:
                keep = np.concatenate([[True], np.diff(traj_t) > 0])
                traj_t, traj_p = traj_t[keep], traj_p[keep]
            out.append(MonoShot(
                index=k, t_release_s=n.release_time_s + offset_s,
                p0_m=None if n.release_position_m is None else np.asarray(n.release_position_m, dtype=np.float64),
                v0_mps=None if n.release_velocity_mps is None else np.asarray(n.release_velocity_mps, dtype=np.float64),
                traj_t_s=traj_t, traj_xyz=traj_p,
                speed_mps=n.speed_mps, elevation_deg=n.elevation_deg, azimuth_deg=n.azimuth_deg))
    except ResultError as exc:
        raise TruthError(f"result: {exc}") from exc
    return out


def result_physics(result_doc: Mapping[str, Any]) -> PhysicsParams:
    """The physics a result was fitted with (its ``options.physics``), else the engine's default."""
    opts = result_doc.get("options") if isinstance(result_doc, Mapping) else None
    phys = opts.get("physics") if isinstance(opts, Mapping) else None
    if not isinstance(phys, Mapping):
        return PhysicsParams()
    names = {f.name for f in fields(PhysicsParams)}
    kwargs = {k: v for k, v in phys.items() if k in names}
    try:
        return PhysicsParams(**kwargs)
    except TypeError as exc:
        raise TruthError(f"result: options.physics is not usable ({exc})") from exc


def validate(truth: Truth, result_doc: Mapping[str, Any], offset_s: float = 0.0, x_end: float | None = 2.8,
             physics: PhysicsParams | None = None, gt_params: GtReleaseParams | None = None,
             tolerance_s: float = 0.5, gt_shots: list[GtShot] | None = None) -> dict[str, Any]:
    """Validate a result document against a truth trajectory (the study's Section 5).

    Args:
        truth: the ground truth (see ``truth_io.load_truth``).
        result_doc: a ``monoshot.result/1`` document.
        offset_s: truth time = video time + offset_s (from ``sync_offset``).
        x_end: the trajectory comparison stops where X reaches this (metres; the study: 2.8 in its lab;
            None compares up to the impact).
        physics: physics of the GT fit (default: the study's, g 9.81, no buoyancy).
        gt_params: settings of the release heuristic.
        tolerance_s: matching window (+/- seconds).
        gt_shots: precomputed ``find_gt_releases`` output (to validate several results on one truth).

    Returns:
        ``{"matched", "truth_shots", "false_shots", "metrics", "shots"[, "gt_release_delay_s"]}``;
        ``shots`` holds one record per matched shot, per false shot
        (``status: false_shot``) and per missed GT shot (``status: missed``).

    Raises:
        TruthError: a malformed result document.
    """
    truth = regrid(truth)  # GT indices refer to the uniform grid
    gts = gt_shots if gt_shots is not None else find_gt_releases(truth, gt_params, physics)
    monos = parse_result(result_doc, offset_s)
    phys_mono = result_physics(result_doc)
    pairs = match_shots([m.t_release_s for m in monos], [g.t_gt_s for g in gts], tolerance_s)
    records: list[dict[str, Any]] = []
    paired_mono = {i for i, _ in pairs}
    paired_gt = {j for _, j in pairs}
    for i, j in pairs:
        rec = shot_errors(truth, gts[j], monos[i], phys_mono, x_end)
        rec["gt_index"] = j
        records.append(rec)
    for i, m in enumerate(monos):
        if i not in paired_mono:
            near = min((abs(m.t_release_s - g.t_gt_s) for g in gts), default=math.nan)
            records.append({"status": "false_shot", "detection_index": i, "t_mono_s": m.t_release_s,
                            "nearest_gt_s": near})
    for j, g in enumerate(gts):
        if j not in paired_gt:
            records.append({"status": "missed", "gt_index": j, "t_gt_s": g.t_gt_s, "gt": g.to_dict()})
    return summarize(records)
