"""worker.pipeline.fit: camera model, closed-form start, reprojection fit, the study's fixed-depth fit, outputs.

The observations come from tests/pipeline/fit_helpers.py: a truth flight with drag, buoyancy and a
constant-spin Magnus force (not the engine's lift model), imaged by fitting circles to the projected
sphere outline through OpenCV's distortion, plus pixel noise; the hand phase precedes the release.
"""

from __future__ import annotations

import math
import time
from dataclasses import replace

import cv2
import numpy as np
import pytest

from tests.pipeline import fit_helpers as fh
from worker.pipeline import physics
from worker.pipeline.fit import closed_form, fixed_depth, image_model
from worker.pipeline.fit import reprojection as fit
from worker.pipeline.fit.flight import flight_state
from worker.pipeline.fit.observations import FitError
from worker.pipeline.release.change_point import find_release
from worker.pipeline.result.build import shot_document
from worker.pipeline.types import (
    CameraPose,
    Flight,
    Intrinsics,
    Observation,
    PipelineConfig,
    Release,
    ShotFit,
)

CONFIG = PipelineConfig()


def _errors(shot: fh.Shot, f, at_true_release: bool = True) -> dict[str, float]:
    """Errors of the fitted state; by default at the TRUE release time (the study's aligned comparison,
    which separates the 3D fit from the release-time error), else as reported (at the fit's own t0)."""
    if at_true_release:
        p, v = flight_state(f, shot.t_release)
        p_true, v_true = shot.p0, shot.v0
    else:
        p, v = f.p0_m, f.v0_mps
        p_true, v_true = fh.true_state_at(shot, f.release_time_s)
    s, e, a = physics.release_angles(v)
    S, E, A = physics.release_angles(v_true)
    return {"speed": s - S, "elev": e - E, "azim": a - A, "pos": float(np.linalg.norm(p - p_true))}


@pytest.mark.parametrize("dist", [(-0.1, 0.02, 0.001, -0.0005, 0.003), (-0.2, 0.05, 0.0, 0.0, 0.0, 0.01, 0.002, 0.0)],
                         ids=["k5", "rational8"])
def test_distort_normalised_matches_opencv(dist: tuple[float, ...]) -> None:
    intr = Intrinsics("pinhole", 1035.0, 1030.0, 962.0, 538.0, dist, (1920, 1080))
    rng = np.random.default_rng(0)
    xy = rng.uniform(-0.8, 0.8, (200, 2))
    ref, _ = cv2.projectPoints(np.c_[xy, np.ones(200)], np.zeros(3), np.zeros(3), intr.K, intr.dist_array)
    assert np.max(np.abs(image_model.distort_normalised(intr, xy) - ref.reshape(-1, 2))) < 1e-9
    back = image_model.undistort_pixels(intr, ref.reshape(-1, 2))
    assert np.max(np.abs(back - xy)) < 1e-7


def test_distort_normalised_matches_opencv_fisheye() -> None:
    intr = Intrinsics("fisheye", 900.0, 900.0, 960.0, 540.0, (0.05, -0.02, 0.004, -0.001), (1920, 1080))
    xy = np.random.default_rng(1).uniform(-1.2, 1.2, (200, 2))
    ref, _ = cv2.fisheye.projectPoints(np.c_[xy, np.ones(200)].reshape(-1, 1, 3), np.zeros(3), np.zeros(3),
                                       intr.K, intr.dist_array)
    assert np.max(np.abs(image_model.distort_normalised(intr, xy) - ref.reshape(-1, 2))) < 1e-9


def test_sphere_silhouette_model_matches_a_circle_fitted_to_the_outline() -> None:
    """The analytic outline model agrees with the outline itself; the naive centre projection does not."""
    geom = fh.lab_geometry(distance_m=2.5, k1=-0.15)
    pose = geom.pose
    # ball centres spread over the image, out to about 35 deg off-axis
    C = pose.position_m
    rays = []
    for x in np.linspace(-0.6, 0.6, 5):
        for y in np.linspace(-0.35, 0.35, 3):
            d = np.array([x, y, 1.0])
            rays.append(C + 2.5 * (pose.R.T @ d) / np.linalg.norm(d))
    pts = np.array(rays)
    uv_ref, r_ref = fh.image_ball(pose, pts, 0.12)
    uv, r = image_model.ball_image(pose, pts, 0.12, silhouette=True)
    uv_naive, r_naive = image_model.ball_image(pose, pts, 0.12, silhouette=False)
    err = np.linalg.norm(uv - uv_ref, axis=1)
    err_naive = np.linalg.norm(uv_naive - uv_ref, axis=1)
    assert err.max() < 0.05
    assert np.max(np.abs(r - r_ref)) < 0.05
    assert err_naive.max() > 0.3            # the outline's centre is not the centre's image off axis
    assert np.max(np.abs(r_naive - r_ref) / r_ref) > 0.03  # and f R / Z misses the size (= depth) by %


@pytest.mark.parametrize("geom", [fh.lab_geometry(), fh.court_geometry()], ids=["lab", "court"])
def test_closed_form_start_is_close(geom: fh.Geometry) -> None:
    shot = fh.make_shot(geom, np.random.default_rng(3), noise_px=1.0)
    obs = shot.flight.observations[shot.first_flight_index:]
    t = np.array([o.time_s for o in obs])
    uv = np.array([[o.u, o.v] for o in obs])
    r = np.array([o.radius_px for o in obs])
    p0, v0 = closed_form.closed_form_start(geom.pose, t, uv, r, shot.t_release, shot.params)
    assert np.linalg.norm(p0 - shot.p0) < 0.15
    assert np.linalg.norm(v0 - shot.v0) < 0.5


def _fisheye_geometry() -> fh.Geometry:
    """An action camera in its fisheye mode, 2.5 m from a lab shot."""
    intr = Intrinsics("fisheye", 800.0, 800.0, 960.0, 540.0, (0.04, -0.01, 0.002, -0.0005), (1920, 1080))
    pose = fh.look_at_pose(np.array([0.9, 1.3, 2.5]), np.array([0.9, 1.4, 0.0]), intr)
    g = fh.lab_geometry()
    return fh.Geometry("fisheye", pose, g.fps, g.p0, g.speed_mps, g.elevation_deg, g.azimuth_deg, g.flight_s)


GEOMS = {"lab-3m": fh.lab_geometry(3.0), "lab-4m": fh.lab_geometry(4.0), "court-7m-60": fh.court_geometry(7.0),
         "court-6m-30": fh.court_geometry(6.0, fps=30.0), "fisheye-2.5m": _fisheye_geometry()}


@pytest.mark.parametrize("name", list(GEOMS), ids=list(GEOMS))
def test_reprojection_fit_recovers_the_release_state(name: str) -> None:
    """Fit alone (true release time): medians over noise seeds at 1 px are within the goals."""
    geom = GEOMS[name]
    errs = []
    for seed in range(6):
        shot = fh.make_shot(geom, np.random.default_rng(seed), noise_px=1.0)
        f = fit.fit_reprojection(shot.flight, shot.true_release, geom.pose, CONFIG)
        errs.append(_errors(shot, f))
    med = {k: float(np.median([abs(e[k]) for e in errs])) for k in errs[0]}
    print(name, {k: round(v, 4) for k, v in med.items()})
    assert med["speed"] < 0.05
    assert med["elev"] < 0.5
    assert med["azim"] < 1.0
    assert med["pos"] < 0.03


def test_reprojection_fit_residuals_and_noise_estimates_are_sane() -> None:
    geom = fh.lab_geometry()
    shot = fh.make_shot(geom, np.random.default_rng(11), noise_px=1.5, noise_r_px=0.4)
    f = fit.fit_reprojection(shot.flight, shot.true_release, geom.pose, CONFIG)
    assert 1.2 < f.diagnostics.sigma_uv_px < 1.8
    assert 0.3 < f.diagnostics.sigma_r_px < 0.5
    assert 1.5 < f.rmse_px < 2.6          # ~ sqrt(2) sigma for 2D residuals
    assert f.n_points == len(shot.flight.observations) - shot.first_flight_index
    assert f.inlier_mask.mean() > 0.95


def test_lift_term_removes_the_elevation_bias_of_backspin() -> None:
    """Without a lift term the backspin's lift reads as a biased launch; fitting it removes the bias."""
    geom = fh.court_geometry()
    e_no, e_lift = [], []
    for seed in range(4):
        shot = fh.make_shot(geom, np.random.default_rng(seed), noise_px=0.5, lift_frac=0.04)
        for lift, acc in ((False, e_no), (True, e_lift)):
            f = fit.fit_reprojection(shot.flight, shot.true_release, geom.pose, CONFIG, fit_lift=lift)
            acc.append(_errors(shot, f)["elev"])
    assert abs(np.mean(e_no)) > 0.4
    assert abs(np.mean(e_lift)) < 0.5 * abs(np.mean(e_no))


def test_outliers_are_down_weighted() -> None:
    geom = fh.lab_geometry()
    shot = fh.make_shot(geom, np.random.default_rng(5), noise_px=1.0)
    obs = list(shot.flight.observations)
    rng = np.random.default_rng(6)
    for i in rng.choice(np.arange(shot.first_flight_index + 3, len(obs)), 5, replace=False):
        o = obs[i]
        obs[i] = Observation(o.frame, o.time_s, o.u + 25.0, o.v - 20.0, o.radius_px * 1.3, "detected")
    f = fit.fit_reprojection(Flight(tuple(obs)), shot.true_release, geom.pose, CONFIG)
    e = _errors(shot, f)
    assert abs(e["speed"]) < 0.06 and abs(e["elev"]) < 0.6 and e["pos"] < 0.04
    assert int(np.sum(~f.inlier_mask)) >= 5


def test_predicted_observations_are_not_used() -> None:
    geom = fh.lab_geometry()
    shot = fh.make_shot(geom, np.random.default_rng(8), noise_px=1.0)
    obs = list(shot.flight.observations)
    k = shot.first_flight_index + 10
    for i in range(k, k + 4):  # a bridged gap with wildly wrong predictions
        o = obs[i]
        obs[i] = Observation(o.frame, o.time_s, o.u + 80.0, o.v + 80.0, float("nan"), "predicted")
    f = fit.fit_reprojection(Flight(tuple(obs)), shot.true_release, geom.pose, CONFIG)
    assert f.n_points == len(obs) - shot.first_flight_index - 4
    assert f.rmse_px < 2.0


def test_too_few_points_is_a_fit_error() -> None:
    geom = fh.lab_geometry()
    shot = fh.make_shot(geom, np.random.default_rng(0), noise_px=1.0)
    obs = shot.flight.observations[shot.first_flight_index:shot.first_flight_index + 3]
    with pytest.raises(FitError):
        fit.fit_reprojection(Flight(obs), Release(obs[0].frame, obs[0].time_s, 1.0, "truth", 0),
                             geom.pose, CONFIG)


def _statistical(f: ShotFit) -> ShotFit:
    """The fit with only the noise's part of its covariance (the radius-bias consider term removed)."""
    return replace(f, covariance=f.covariance - f.diagnostics.covariance_radius_bias)


def test_uncertainty_shrinks_with_noise_and_matches_the_scatter() -> None:
    """1-sigma from the Jacobian: smaller at lower noise, and close to the scatter over noise seeds."""
    geom = fh.court_geometry()
    sig_by_noise = {}
    for noise in (0.5, 2.0):
        shot = fh.make_shot(geom, np.random.default_rng(1), noise_px=noise, noise_r_px=0.3 * noise)
        f = _statistical(fit.fit_reprojection(shot.flight, shot.true_release, geom.pose, CONFIG))
        m = shot_document(f, geom.pose, [o.frame for o in shot.flight.observations], geom.fps)
        sig_by_noise[noise] = m["uncertainty"]
    for key in ("speed_mps", "elevation_deg", "azimuth_deg"):
        assert sig_by_noise[0.5][key] < 0.5 * sig_by_noise[2.0][key]
    # calibration of the 1-sigma: repeated noise on the same flight (same release phase)
    speeds, elevs, azims, sig = [], [], [], []
    for seed in range(16):
        shot = fh.make_shot(geom, np.random.default_rng(100 + seed), noise_px=1.0, release_phase=0.4)
        f = _statistical(fit.fit_reprojection(shot.flight, shot.true_release, geom.pose, CONFIG))
        s, e, a = physics.release_angles(f.v0_mps)
        speeds.append(s), elevs.append(e), azims.append(a)
        m = shot_document(f, geom.pose, [o.frame for o in shot.flight.observations], geom.fps)
        sig.append([m["uncertainty"]["speed_mps"], m["uncertainty"]["elevation_deg"], m["uncertainty"]["azimuth_deg"]])
    ratio = np.array([np.std(speeds, ddof=1), np.std(elevs, ddof=1), np.std(azims, ddof=1)]) / np.mean(sig, axis=0)
    print("observed scatter / predicted 1-sigma (speed, elevation, azimuth):", np.round(ratio, 2))
    assert np.all(ratio > 0.5) and np.all(ratio < 2.0)


def test_pose_uncertainty_is_propagated() -> None:
    """With the calibration's pose covariance the 1-sigma covers the scatter over pose errors."""
    geom = fh.court_geometry()
    shot = fh.make_shot(geom, np.random.default_rng(0), noise_px=0.3, noise_r_px=0.1)
    cov_q = np.diag([np.radians(0.1) ** 2] * 3 + [0.01**2] * 3)   # 0.1 deg, 1 cm
    f0 = fit.fit_reprojection(shot.flight, shot.true_release, geom.pose, CONFIG, pose_covariance=cov_q)
    J = physics.angles_jacobian(f0.v0_mps)
    predicted = np.sqrt(np.diag(J @ f0.diagnostics.covariance_pose[3:, 3:] @ J.T))
    rng = np.random.default_rng(1)
    q0 = np.concatenate([geom.pose.rvec, geom.pose.tvec])
    angles = []
    for _ in range(16):
        q = rng.multivariate_normal(q0, cov_q)
        f = fit.fit_reprojection(shot.flight, shot.true_release, CameraPose(geom.pose.intrinsics, q[:3], q[3:]),
                                 CONFIG)
        angles.append(physics.release_angles(f.v0_mps))
    ratio = np.std(angles, axis=0, ddof=1) / predicted
    print("pose term: observed scatter / predicted (speed, elevation, azimuth):", np.round(ratio, 2))
    assert np.all(ratio > 0.6) and np.all(ratio < 1.6)
    # and it is part of the reported covariance
    assert np.all(np.diag(f0.covariance) >= np.diag(f0.diagnostics.covariance_fit_only))


def test_rolling_shutter_is_modelled_when_the_readout_is_known() -> None:
    geom = fh.lab_geometry()
    e_plain, e_rs = [], []
    for seed in range(3):
        shot = fh.make_shot(geom, np.random.default_rng(seed), noise_px=0.5, readout_s=0.008)
        for ro, acc in ((0.0, e_plain), (0.008, e_rs)):
            f = fit.fit_reprojection(shot.flight, shot.true_release, geom.pose, CONFIG, readout_s=ro)
            acc.append(_errors(shot, f))
    az_plain = np.mean([abs(e["azim"]) for e in e_plain])
    az_rs = np.mean([abs(e["azim"]) for e in e_rs])
    pos_rs = np.mean([e["pos"] for e in e_rs])
    print(f"8 ms rolling shutter: |azimuth error| unmodelled {az_plain:.2f} deg, modelled {az_rs:.2f} deg")
    assert az_rs < 0.5 * az_plain and pos_rs < 0.01


@pytest.mark.parametrize("name", ["lab-4m", "court-7m-60"])
def test_fixed_depth_shows_the_study_errors_when_depth_is_not_3m(name: str) -> None:
    geom = GEOMS[name]
    shot = fh.make_shot(geom, np.random.default_rng(2), noise_px=1.0)
    fd = fixed_depth.fit_fixed_depth(shot.flight, shot.true_release, geom.pose, CONFIG)
    rp = fit.fit_reprojection(shot.flight, shot.true_release, geom.pose, CONFIG)
    e_fd, e_rp = _errors(shot, fd), _errors(shot, rp)
    print(name, "fixed-depth", {k: round(v, 3) for k, v in e_fd.items()}, "reprojection",
          {k: round(v, 3) for k, v in e_rp.items()})
    assert abs(e_fd["speed"]) > 0.3 and e_fd["pos"] > 0.3
    assert abs(e_fd["speed"]) > 10 * abs(e_rp["speed"])
    # the fixed-depth method is the study's: every 3D point at depth 3 m from the camera
    assert fd.diagnostics.depth_m == 3.0
    # ...and its depth from size at release is much closer
    fd_size = fixed_depth.fit_fixed_depth(shot.flight, shot.true_release, geom.pose, PipelineConfig(fixed_depth_m=None))
    assert abs(_errors(shot, fd_size)["speed"]) < abs(e_fd["speed"])


def test_fixed_depth_is_close_when_the_ball_is_at_3m_in_a_fronto_parallel_flight() -> None:
    """Sanity: the study's method is not broken, it is only wrong when its assumption is."""
    geom = fh.lab_geometry(3.0)
    shot = fh.make_shot(geom, np.random.default_rng(4), noise_px=0.2)
    fd = fixed_depth.fit_fixed_depth(shot.flight, shot.true_release, geom.pose, CONFIG)
    e = _errors(shot, fd)
    assert abs(e["speed"]) < 0.4 and e["pos"] < 0.15


def test_end_to_end_release_then_fit_within_goals() -> None:
    errs, times = [], []
    for geom in (fh.lab_geometry(), fh.court_geometry()):
        for seed in range(4):
            shot = fh.make_shot(geom, np.random.default_rng(50 + seed), noise_px=1.0)
            rel = find_release(shot.flight, geom.fps)
            t = time.process_time()
            f = fit.fit_reprojection(shot.flight, rel, geom.pose, CONFIG)
            times.append(time.process_time() - t)
            errs.append(_errors(shot, f) | {"t": abs(rel.time_s - shot.t_release) * geom.fps})
    med = {k: float(np.median([abs(e[k]) for e in errs])) for k in errs[0]}
    print("end-to-end medians", {k: round(v, 4) for k, v in med.items()},
          f"fit CPU ms median {1e3 * np.median(times):.1f} max {1e3 * np.max(times):.1f}")
    assert med["t"] < 1.0
    assert med["speed"] < 0.05 and med["elev"] < 0.5 and med["azim"] < 1.0 and med["pos"] < 0.05
    # the goal is 50 ms per shot; process CPU time, so waiting on a shared machine does not count
    assert np.median(times) < 0.05


def test_shot_document() -> None:
    geom = fh.court_geometry()
    shot = fh.make_shot(geom, np.random.default_rng(9), noise_px=1.0)
    rel = shot.true_release
    f = fit.fit_reprojection(shot.flight, rel, geom.pose, CONFIG)
    frames = [o.frame for o in shot.flight.observations]
    rim = np.array([4.19, 3.05, 0.0])
    m = shot_document(f, geom.pose, frames, geom.fps, rim=rim, release=rel)
    for key in ("release", "speed_mps", "elevation_deg", "azimuth_deg", "uncertainty", "apex_height_m",
                "trajectory", "fit", "rim", "warnings"):
        assert key in m
    assert set(m["release"]) >= {"frame", "time_s", "position_m", "velocity_mps", "height_m"}
    assert m["release"]["frame"] == rel.frame
    assert abs(m["release"]["height_m"] - f.p0_m[1]) < 1e-12
    traj = m["trajectory"]
    assert [p["frame"] for p in traj] == list(range(rel.frame, frames[-1] + 1))
    true_pos = shot.positions[shot.first_flight_index:]
    got = np.array([p["position_m"] for p in traj])
    assert np.sqrt(np.mean(np.sum((got - true_pos) ** 2, axis=1))) < 0.03   # 3D RMSE
    assert len(m["uncertainty"]["position_m"]) == 3
    assert m["apex_height_m"] > m["release"]["height_m"]
    assert m["fit"]["method"] == "reprojection" and m["fit"]["n_points"] == f.n_points
    rim_doc = m["rim"]
    assert rim_doc is not None
    # truth at the rim plane
    t_dense = np.linspace(0, 1.2, 2401)
    truth = fh.truth_flight(shot.p0, shot.v0, t_dense, shot.params, shot.lift_frac)
    i = int(np.argmax((truth[1:, 1] < 3.05) & (truth[:-1, 1] >= 3.05) & (np.diff(truth[:, 1]) < 0)))
    vel = (truth[i + 1] - truth[i]) / (t_dense[1] - t_dense[0])
    entry_true = math.degrees(math.atan2(-vel[1], math.hypot(vel[0], vel[2])))
    assert abs(rim_doc["entry_angle_deg"] - entry_true) < 0.6
    assert abs(rim_doc["depth_m"] - (truth[i, 0] - 4.19)) < 0.05
    assert abs(rim_doc["left_right_m"] - truth[i, 2]) < 0.05  # facing +X with Y up, +Z is the right
    assert set(rim_doc["uncertainty"]) == {"entry_angle_deg", "depth_m", "left_right_m"}
    # no rim: null
    assert shot_document(f, geom.pose, frames, geom.fps)["rim"] is None


def test_frames_after_an_impact_are_cut_from_the_fit() -> None:
    """A track carried on past a rim hit: the bounce is not free flight and must not bend the fit."""
    geom = fh.court_geometry()
    shot = fh.make_shot(geom, np.random.default_rng(12), noise_px=1.0)
    obs = list(shot.flight.observations)
    last = obs[-1]
    # the ball bounces back off the rim: horizontal velocity reversed and halved, from the last point
    p_end, v_end = fh.true_state_at(shot, last.time_s)
    v_b = np.array([-0.5 * v_end[0], 0.5 * abs(v_end[1]), v_end[2]])
    ts = last.time_s + np.arange(1, 9) / geom.fps
    pos = p_end + np.outer(ts - last.time_s, v_b) + 0.5 * np.outer((ts - last.time_s) ** 2, [0.0, -9.67, 0.0])
    uv, r = fh.image_ball(geom.pose, pos, 0.12)
    obs += [Observation(last.frame + 1 + i, float(t), float(u), float(v), float(rr), "detected")
            for i, (t, (u, v), rr) in enumerate(zip(ts, uv, r, strict=True))]
    f = fit.fit_reprojection(Flight(tuple(obs)), shot.true_release, geom.pose, CONFIG)
    e = _errors(shot, f)
    assert any("do not follow it" in w for w in f.warnings)
    assert f.n_points <= len(shot.flight.observations) - shot.first_flight_index + 2
    assert abs(e["speed"]) < 0.05 and abs(e["elev"]) < 0.5 and e["pos"] < 0.03


def test_a_radius_bias_can_be_fitted() -> None:
    """A detector that reads the ball 0.6 px too big: with the bias fitted, depth falls back on gravity."""
    geom = fh.court_geometry()
    e_plain, e_bias, b_est = [], [], []
    for seed in range(3):
        shot = fh.make_shot(geom, np.random.default_rng(seed), noise_px=0.3, noise_r_px=0.1)
        obs = tuple(Observation(o.frame, o.time_s, o.u, o.v, o.radius_px + 0.6, o.source)
                    for o in shot.flight.observations)
        f0 = fit.fit_reprojection(Flight(obs), shot.true_release, geom.pose, CONFIG)
        f1 = fit.fit_reprojection(Flight(obs), shot.true_release, geom.pose, CONFIG, fit_radius_bias=True)
        e_plain.append(_errors(shot, f0)["pos"])
        e_bias.append(_errors(shot, f1)["pos"])
        b_est.append(f1.diagnostics.radius_bias_px)
    print(f"radius +0.6 px: position error plain {np.mean(e_plain):.3f} m, bias fitted {np.mean(e_bias):.3f} m (bias {np.mean(b_est):.2f} px)")
    assert np.mean(e_bias) < 0.5 * np.mean(e_plain)
    assert 0.3 < np.mean(b_est) < 0.8


def test_a_constant_radius_bias_is_covered_by_the_consider_term() -> None:
    """A detector whose radius is 0.25 px small in every frame (what the classic detector does on the
    benchmark): the fit moves the ball away by several of its noise sigmas, but stays within about one
    sigma once the consider term is counted; the term does not shrink with the noise."""
    geom = fh.court_geometry()
    shot = fh.make_shot(geom, np.random.default_rng(4), noise_px=0.3, noise_r_px=0.1)
    biased = Flight(tuple(replace(o, radius_px=o.radius_px - fit.RADIUS_BIAS_CONSIDER_PX)
                          for o in shot.flight.observations))
    f = fit.fit_reprojection(biased, shot.true_release, geom.pose, CONFIG)
    p_true, _ = fh.true_state_at(shot, shot.true_release.time_s)
    depth_axis = geom.pose.R[2]
    err = float((f.p0_m - p_true) @ depth_axis)
    sd_stat = math.sqrt(float(depth_axis @ f.diagnostics.covariance_fit_only[:3, :3] @ depth_axis))
    sd_all = math.sqrt(float(depth_axis @ f.covariance[:3, :3] @ depth_axis))
    print(f"radius -0.25 px: depth error {err:+.3f} m, noise sigma {sd_stat:.3f} m, with the term {sd_all:.3f} m")
    assert err > 4 * sd_stat                    # the ball is seen smaller: farther
    assert abs(err) < 1.5 * sd_all
    noisy = fit.fit_reprojection(fh.make_shot(geom, np.random.default_rng(4), noise_px=1.2, noise_r_px=0.4).flight,
                                 shot.true_release, geom.pose, CONFIG)
    a, b = (np.trace(x.diagnostics.covariance_radius_bias[:3, :3]) for x in (f, noisy))
    assert 0.5 < a / b < 2.0
