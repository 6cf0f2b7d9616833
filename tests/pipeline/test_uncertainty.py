"""The focal length's uncertainty: where it comes from, how it reaches a shot's 1-sigma, and whether
the widened 1-sigma covers the truth when the focal length is wrong.

Flights come from tests/pipeline/fit_helpers.py (truth integrated with solve_ivp and imaged through
OpenCV, independent of the engine's models) and, for the end-to-end check, from a clip rendered by
our renderer with a deliberately wrong focal length in its calibration file.
"""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest

from tests.pipeline import fit_helpers as fh
from tests.pipeline import synth_helpers as sh
from worker.pipeline import camera as C
from worker.pipeline import physics
from worker.pipeline.analyze import config_from_options, prepare_calibration, track_clip
from worker.pipeline.camera.focal import GIVEN_FOCAL_SIGMA_REL
from worker.pipeline.errors import CalibrationError
from worker.pipeline.fit import reprojection as fit
from worker.pipeline.fit import uncertainty
from worker.pipeline.fit.fixed_depth import fit_fixed_depth
from worker.pipeline.release import change_point as release
from worker.pipeline.result.build import shot_document
from worker.pipeline.track import tracker as track
from worker.pipeline.types import Intrinsics, PipelineConfig, ShotFit
from worker.synth import clip as synth

CONFIG = PipelineConfig()
# Court marks, the rim and the backboard's corners (metres; X toward the basket, Y up).
COURT_POINTS = np.array([[0, 0, 0], [0, 0, -2.45], [0, 0, 2.45], [5.8, 0, -2.45], [5.8, 0, 2.45],
                         [4.19, 3.05, 0], [5.0, 2.9, -0.9], [5.0, 2.9, 0.9], [5.0, 3.95, -0.9],
                         [5.0, 3.95, 0.9], [2.9, 0, -2.45], [2.9, 0, 2.45]], dtype=float)


def _court_calibration(geom: fh.Geometry, fx_scale: float = 1.0, seed: int = 3, **intr_extra: object) -> dict:
    """The court's points clicked (1 px noise) through the TRUE camera; fx written times fx_scale."""
    intr = geom.pose.intrinsics
    uv = cv2.projectPoints(COURT_POINTS, geom.pose.rvec, geom.pose.tvec, intr.K, intr.dist_array)[0].reshape(-1, 2)
    uv = uv + np.random.default_rng(seed).normal(0.0, 1.0, uv.shape)
    w, h = intr.image_size
    ok = (uv[:, 0] > 0) & (uv[:, 0] < w - 1) & (uv[:, 1] > 0) & (uv[:, 1] < h - 1)
    return {"image_size": [w, h],
            "intrinsics": {"model": "pinhole", "fx": intr.fx * fx_scale, "fy": intr.fy * fx_scale, "cx": intr.cx,
                           "cy": intr.cy, "dist": list(intr.dist), **intr_extra},
            "points": [{"name": f"p{i}", "world": list(p), "image": list(q)}
                       for i, (p, q) in enumerate(zip(COURT_POINTS[ok], uv[ok], strict=True))]}


def _angles_sigma(f: ShotFit) -> np.ndarray:
    u = shot_document(f, None, [], 60.0)["uncertainty"]  # type: ignore[arg-type]
    return np.array([u["speed_mps"], u["elevation_deg"], u["azimuth_deg"]])


# --------------------------------------------------------------------------------------------------
# where the focal length's sigma comes from


def test_focal_sigma_by_source_preset_given_override_and_round_trip() -> None:
    geom = fh.court_geometry()
    doc = _court_calibration(geom)
    ci = C.load_calibration(doc)
    assert (ci.focal_source, ci.focal_sigma_rel) == ("given", GIVEN_FOCAL_SIGMA_REL)
    rep = C.solve_calibration(ci)
    d = C.report_to_dict(rep)
    assert (d["focal_source"], d["focal_sigma_rel"]) == ("given", GIVEN_FOCAL_SIGMA_REL)
    assert d["focal_length_px"] == pytest.approx(geom.pose.intrinsics.fx)
    # a stated sigma wins, and the written calibration keeps sigma and source
    doc["intrinsics"]["fx_sigma_rel"] = 0.004
    ci = C.load_calibration(doc)
    assert ci.focal_sigma_rel == 0.004 and C.solve_calibration(ci).focal_sigma_rel == 0.004
    assert C.load_calibration(C.calibration_to_dict(ci)) == ci
    # presets carry their documented tolerance: the phone's 10 %, the GoPro Linear's 3 %
    for name, sigma in (("phone-main-1080p", 0.10), ("gopro-hero7-black-linear-1080p", 0.03)):
        doc["intrinsics"] = {"preset": name}
        ci = C.load_calibration(doc)
        assert (ci.focal_source, ci.focal_sigma_rel) == ("preset", sigma)
        written = C.calibration_to_dict(ci)
        assert C.load_calibration(written).focal_sigma_rel == sigma   # numbers written back stay a preset's
        assert C.load_calibration(written).focal_source == "preset"


@pytest.mark.parametrize("bad", [-0.01, 0.5, "2 %", True])
def test_a_bad_focal_sigma_is_refused_with_a_message(bad: object) -> None:
    doc = _court_calibration(fh.court_geometry(), fx_sigma_rel=bad)
    with pytest.raises(CalibrationError, match="fx_sigma_rel"):
        C.load_calibration(doc)


def test_an_estimated_focal_carries_its_own_sigma_smaller_than_the_presets() -> None:
    geom = fh.court_geometry()
    doc = _court_calibration(geom)
    doc["intrinsics"] = {"preset": "phone-main-1080p", "estimate_focal": True}
    ci = C.load_calibration(doc)
    assert ci.focal_source == "estimated"
    assert 1e-4 < ci.focal_sigma_rel < 0.05, ci.focal_sigma_rel
    # the estimate is within a few of its sigmas of the true focal length (1500 px, preset 1442)
    assert abs(ci.intrinsics.fx / geom.pose.intrinsics.fx - 1.0) < 4 * ci.focal_sigma_rel + 0.005
    # fewer, noisier points: a wider sigma
    doc2 = dict(doc)
    doc2["points"] = [dict(p, image=[p["image"][0] + e[0], p["image"][1] + e[1]])
                      for p, e in zip(doc["points"], np.random.default_rng(9).normal(0, 3, (len(doc["points"]), 2)),
                                      strict=True)]
    assert C.load_calibration(doc2).focal_sigma_rel > ci.focal_sigma_rel


def test_a_stated_sigma_next_to_an_estimate_gives_the_larger_and_round_trips() -> None:
    """estimate_focal with fx_sigma_rel: the larger of the fit's sigma and the stated one (the fitted
    fx's sigma cannot be narrowed by a statement, a wider statement is kept); source 'estimated';
    calibration_to_dict writes that back and it reloads unchanged."""
    doc = _court_calibration(fh.court_geometry())
    doc["intrinsics"] = {"preset": "phone-main-1080p", "estimate_focal": True}
    fitted = C.load_calibration(doc)
    own = fitted.focal_sigma_rel
    assert fitted.focal_source == "estimated" and 1e-4 < own < 0.05
    for stated, expected in ((0.2, 0.2), (0.0, own), (own / 2, own)):
        doc["intrinsics"] = {"preset": "phone-main-1080p", "estimate_focal": True, "fx_sigma_rel": stated}
        ci = C.load_calibration(doc)
        assert ci.intrinsics.fx == fitted.intrinsics.fx                  # the statement does not move the fit
        assert (ci.focal_source, ci.focal_sigma_rel) == ("estimated", pytest.approx(expected)), stated
        written = C.calibration_to_dict(ci)
        assert written["intrinsics"]["fx_sigma_rel"] == pytest.approx(expected)
        assert C.load_calibration(written) == ci
        assert C.solve_calibration(ci).focal_sigma_rel == pytest.approx(expected)


def test_a_pose_re_solved_at_another_focal_moves_the_camera_along_its_axis() -> None:
    geom = fh.court_geometry()
    ci = C.load_calibration(_court_calibration(geom))
    rep = C.solve_calibration(ci)
    longer = C.solve_with_focal_scale(ci, 1.1, rep)
    assert longer.pose.intrinsics.fx == pytest.approx(1.1 * ci.intrinsics.fx)
    assert longer.pose.intrinsics.cx == ci.intrinsics.cx
    move = longer.camera_position_m - rep.camera_position_m
    axis = rep.pose.R[2]                                   # the optical axis in the world frame
    assert float(move @ axis) < -0.3                       # a longer lens: the camera steps back
    assert abs(float(move @ axis)) > 0.8 * float(np.linalg.norm(move))
    assert longer.rms_px > rep.rms_px                      # the true focal length fits the clicks best
    # the warm start finds the pose the full solve finds
    full = C.solve_with_focal_scale(ci, 1.1)
    assert np.linalg.norm(full.camera_position_m - longer.camera_position_m) < 1e-4


# --------------------------------------------------------------------------------------------------
# propagation into the shot


@pytest.fixture(scope="module")
def court_shot() -> tuple[fh.Geometry, fh.Shot]:
    geom = fh.court_geometry()
    return geom, fh.make_shot(geom, np.random.default_rng(0), noise_px=0.3, noise_r_px=0.1)


def _widened(geom: fh.Geometry, shot: fh.Shot, sigma: float, fx_scale: float = 1.0
             ) -> tuple[ShotFit, ShotFit, object]:
    ci = C.load_calibration(_court_calibration(geom, fx_scale, fx_sigma_rel=sigma))
    rep = C.solve_calibration(ci)
    nominal = fit.fit_reprojection(shot.flight, shot.true_release, rep.pose, CONFIG,
                                   pose_covariance=rep.pose_covariance)
    return nominal, uncertainty.with_focal_uncertainty(shot.flight, shot.true_release, rep, ci, CONFIG, nominal), rep


def test_the_focal_term_grows_with_the_focal_sigma_and_is_nothing_when_the_focal_is_exact(court_shot) -> None:
    geom, shot = court_shot
    nominal, exact, _ = _widened(geom, shot, 0.0)
    assert exact is nominal                                # exact focal: nothing to add, nothing computed
    base = _angles_sigma(nominal)
    extra_az = []
    for sigma in (0.01, 0.03, 0.10):
        nom, wide, _ = _widened(geom, shot, sigma)
        np.testing.assert_array_equal(wide.p0_m, nom.p0_m)           # the estimate is unchanged
        np.testing.assert_array_equal(wide.v0_mps, nom.v0_mps)
        assert wide.diagnostics.focal_sigma_rel == sigma and wide.diagnostics.focal_source == "given"
        sig = _angles_sigma(wide)
        extra_az.append(np.sqrt(max(sig[2] ** 2 - base[2] ** 2, 0.0)))
        # The azimuth's focal part against an independent scan: the calibration solved from scratch
        # at fx (1 +/- sigma), the flight fitted cold through each camera; half the spread of the
        # azimuths is what the term must add (a wrong sign, a missing factor 1/2 or a term that
        # ignores the pose's move would fail this).
        scan = []
        for k in (1 + sigma, 1 - sigma):
            rep_k = C.solve_calibration(C.load_calibration(_court_calibration(geom, k)))
            scan.append(physics.release_angles(
                fit.fit_reprojection(shot.flight, shot.true_release, rep_k.pose, CONFIG).v0_mps)[2])
        half_az = 0.5 * abs(scan[0] - scan[1])
        # measured: 0.125 vs 0.136 deg (1 %), 0.399 vs 0.407 (3 %), 1.32 vs 1.17 (10 %: the term's two warm
        # Gauss-Newton steps against cold solves, whose own convergence is worth about 0.01 deg)
        assert extra_az[-1] == pytest.approx(half_az, rel=0.15), (sigma, extra_az[-1], half_az)
    # the azimuth's focal part is about linear in the focal sigma (central difference of a smooth map)
    assert extra_az[0] < extra_az[1] < extra_az[2]
    assert extra_az[2] / extra_az[1] == pytest.approx(10 / 3, rel=0.25)
    assert extra_az[2] > 2.0 * base[2]                     # a preset's 10 %: the dominant uncertainty


def test_the_focal_term_matches_a_brute_force_scan_of_the_focal_length(court_shot) -> None:
    """The term's azimuth and position sigma equal half the spread of full re-analyses at fx (1 +/- s)."""
    geom, shot = court_shot
    s = 0.05
    _, wide, _ = _widened(geom, shot, s)
    term = wide.diagnostics.covariance_focal
    fits = []
    for k in (1 + s, 1 - s):    # from scratch: the calibration solved at that fx, the flight fitted cold
        ci = C.load_calibration(_court_calibration(geom, k))
        rep = C.solve_calibration(ci)
        fits.append(fit.fit_reprojection(shot.flight, shot.true_release, rep.pose, CONFIG))
    half = 0.5 * np.abs(np.concatenate([fits[0].p0_m - fits[1].p0_m, fits[0].v0_mps - fits[1].v0_mps]))
    # the written fx (1 +/- s) of a file and fx (1 +/- s) of a solve are the same intrinsics
    np.testing.assert_allclose(np.sqrt(np.diag(term)), half, rtol=0.03, atol=1e-3)  # 2 warm steps: within 3 % or 1 mm(/s)


def test_the_widened_sigma_covers_a_wrong_focal_length(court_shot) -> None:
    """fx written 10 % long, stated +/-10 % (a phone preset's tolerance): the truth is within 1.5 widened
    sigmas, and 2.4 or more nominal sigmas off (the nominal pose covariance grows with the misfit a
    wrong focal length leaves in the clicks, so it is not hopeless, only too small)."""
    geom, shot = court_shot
    nominal, wide, _ = _widened(geom, shot, 0.10, fx_scale=1.10)
    p_true, v_true = fh.true_state_at(shot, shot.true_release.time_s)
    truth = np.array(physics.release_angles(v_true))
    err = np.concatenate([np.array(physics.release_angles(nominal.v0_mps)) - truth, nominal.p0_m - p_true])

    def z(f: ShotFit) -> np.ndarray:
        u = shot_document(f, None, [], geom.fps)["uncertainty"]  # type: ignore[arg-type]
        return err / np.array([u["speed_mps"], u["elevation_deg"], u["azimuth_deg"], *u["position_m"]])

    z_nom, z_wide = z(nominal), z(wide)
    print("z nominal", np.round(z_nom, 2), "widened", np.round(z_wide, 2))
    assert np.max(np.abs(z_nom)) > 2.4
    assert np.max(np.abs(z_wide)) < 1.5
    assert np.max(np.abs(z_wide)) < 0.5 * np.max(np.abs(z_nom))


def test_the_focal_term_is_cheap(court_shot) -> None:
    geom, shot = court_shot
    nominal, wide, _ = _widened(geom, shot, 0.05)
    # two warm calibration refinements and two warm flight solves of at most 2 Gauss-Newton steps
    # each (wall time is not asserted: the test machine is shared)
    print("focal term", round(wide.diagnostics.focal_ms, 1), "ms, fit",
          round(nominal.diagnostics.elapsed_ms, 1), "ms;",
          wide.diagnostics.focal_steps, "steps", wide.diagnostics.focal_evaluations, "evaluations; fit nfev",
          nominal.diagnostics.nfev)
    assert 2 <= wide.diagnostics.focal_steps <= 4
    assert wide.diagnostics.focal_evaluations <= 2 + wide.diagnostics.focal_steps + 2   # step halving is rare


def test_a_fit_without_covariance_or_another_method_is_returned_as_it_is(court_shot) -> None:
    geom, shot = court_shot
    ci = C.load_calibration(_court_calibration(geom, fx_sigma_rel=0.05))
    rep = C.solve_calibration(ci)
    fd = fit_fixed_depth(shot.flight, shot.true_release, rep.pose, CONFIG)
    assert uncertainty.with_focal_uncertainty(shot.flight, shot.true_release, rep, ci, CONFIG, fd) is fd


def test_a_degenerate_re_solve_keeps_the_nominal_fit_with_a_warning(court_shot) -> None:
    """A calibration OpenCV refuses to re-solve (3 distortion coefficients: solvePnPRefineLM raises
    cv2.error) and a fit whose diagnostics lack what the refit reads (FitError) end neither the analysis
    nor the shot: the nominal fit comes back with a warning and the reason in diagnostics.focal_error."""
    geom, shot = court_shot
    ci = C.load_calibration(_court_calibration(geom, fx_sigma_rel=0.05))
    rep = C.solve_calibration(ci)
    nominal = fit.fit_reprojection(shot.flight, shot.true_release, rep.pose, CONFIG,
                                   pose_covariance=rep.pose_covariance)
    i = ci.intrinsics
    degenerate = replace(ci, intrinsics=Intrinsics(i.model, i.fx, i.fy, i.cx, i.cy, tuple(i.dist[:3]), i.image_size))
    with pytest.raises(cv2.error):                         # what the term meets: OpenCV refuses the re-solve
        C.solve_with_focal_scale(degenerate, 1.05, rep)
    old_diagnostics = replace(nominal.diagnostics, sigma_r_px=None)
    for case, (ci_k, nom_k, why) in {"cv2": (degenerate, nominal, "error"),
                                     "key": (ci, replace(nominal, diagnostics=old_diagnostics), "FitError")}.items():
        out = uncertainty.with_focal_uncertainty(shot.flight, shot.true_release, rep, ci_k, CONFIG, nom_k)
        np.testing.assert_array_equal(out.covariance, nom_k.covariance)        # the nominal figures
        np.testing.assert_array_equal(out.v0_mps, nom_k.v0_mps)
        assert out.diagnostics.covariance_focal is None, case
        assert out.diagnostics.focal_error is not None and out.diagnostics.focal_error.startswith(why), (
            case, out.diagnostics.focal_error)
        assert any("could not be propagated" in w for w in out.warnings), (case, out.warnings)
        assert len(out.warnings) == len(nom_k.warnings) + 1
        # and the shot's metrics still come out (the warning travels, no traceback)
        assert shot_document(out, None, [], 60.0)["uncertainty"]["azimuth_deg"] > 0  # type: ignore[arg-type]


# --------------------------------------------------------------------------------------------------
# a rendered clip with a wrong focal length


def test_rendered_clip_with_a_wrong_focal_is_covered_by_the_widened_sigma(tmp_path: Path) -> None:
    """The renderer's lab clip, its calibration's fx written 15 % short and stated +/-10 % (a phone
    preset's tolerance): the engine's nominal sigmas miss the azimuth and elevation error; widened,
    every figure is within 2 sigma of the truth."""
    out = tmp_path / "clip"
    out.mkdir()
    synth.render_scene(sh.small_lab_scene(intrinsics_rel_error=-0.15, click_noise_px=0.3), out)
    calib = json.loads((out / "calibration.json").read_text())
    calib["intrinsics"]["fx_sigma_rel"] = 0.10
    truth = json.loads((out / "shots.json").read_text())["shots"][0]
    config = config_from_options({})
    info, observations = track_clip(out / "clip.mp4", config)
    ci, report = prepare_calibration(calib, (info.width, info.height))
    flights = track.split_flights(observations, config, info.fps_float)
    assert len(flights) == 1
    rel = release.find_release(flights[0], info.fps_float)
    # the engine's _fit_flight, then the term (what analyze does with the hook)
    nominal = fit.fit_reprojection(flights[0], rel, report.pose, config, pose_covariance=report.pose_covariance)
    wide = uncertainty.with_focal_uncertainty(flights[0], rel, report, ci, config, nominal)
    true_angles = np.array(physics.release_angles(np.array(truth["release_velocity_mps"])))
    err = np.concatenate([np.array(physics.release_angles(nominal.v0_mps)) - true_angles,
                          nominal.p0_m - np.array(truth["release_position_m"])])

    def z(f: ShotFit) -> np.ndarray:
        u = shot_document(f, report.pose, [], info.fps_float)["uncertainty"]
        return err / np.array([u["speed_mps"], u["elevation_deg"], u["azimuth_deg"], *u["position_m"]])

    z_nom, z_wide = z(nominal), z(wide)
    print("rendered: z nominal", np.round(z_nom, 2), "widened", np.round(z_wide, 2))
    assert abs(err[2]) > 1.5                               # the wrong focal length costs degrees of azimuth
    assert np.max(np.abs(z_nom)) > 2.0
    assert np.max(np.abs(z_wide)) < 2.0
    assert np.max(np.abs(z_wide)) < 0.7 * np.max(np.abs(z_nom))
