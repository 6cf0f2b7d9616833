"""shots.join.join_later_observations: a shot's later part, tracked as another track after the ball left
the frame or was lost, is joined to its flight (and only that).

Two kinds of data, both real engine runs with no stand-ins:

- tracks made by imaging a truth flight (tests/pipeline/fit_helpers.py: drag, buoyancy and the
  renderer's Magnus law, not the engine's model; circles fitted to the projected sphere outline, plus
  pixel noise) through a camera solved from projected court points, with the adversaries the join must
  refuse: a ball in the net after the rim, a bounce off the front rim, another ball at another depth on
  the same image path, the next shot's ball, a ball crossing the path;
- a clip from the project's renderer (tests/pipeline/scenes/apex_cropped_make.json) where the camera
  is too close and the ball leaves the top of the frame around its apex: the result is checked
  against the renderer's truth with and without the join.
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest

from tests.pipeline import fit_helpers as fh
from worker.pipeline import analyze, physics
from worker.pipeline import camera as calibration
from worker.pipeline.release import change_point as release
from worker.pipeline.shots import decide, join
from worker.pipeline.shots.flight_fit import fit_flight
from worker.pipeline.track import tracker as track
from worker.pipeline.types import (
    CalibrationInput,
    CalibrationPoint,
    Flight,
    Observation,
    PipelineConfig,
)
from worker.synth import clip as synth

SCENE = Path(__file__).resolve().parent / "scenes" / "apex_cropped_make.json"
CONFIG = PipelineConfig()
FPS = 60.0
RIM = np.array([4.03, 3.048, 0.02])
COURT_POINTS = [("lane FT near", (0.0, 0.0, 2.438)), ("lane FT far", (0.0, 0.0, -2.438)),
                ("lane baseline near", (5.791, 0.0, 2.438)), ("lane baseline far", (5.791, 0.0, -2.438)),
                ("free-throw circle top", (-1.829, 0.0, 0.0)), ("free-throw circle near", (0.0, 0.0, 1.829)),
                ("backboard bottom near", (4.572, 2.9, 0.915)), ("backboard bottom far", (4.572, 2.9, -0.915)),
                ("backboard top near", (4.572, 3.97, 0.915)), ("backboard top far", (4.572, 3.97, -0.915)),
                ("rim centre", tuple(RIM))]


# --------------------------------------------------------------------------------------------------
# Tracks imaged from a truth flight
# --------------------------------------------------------------------------------------------------

@dataclasses.dataclass
class Court:
    geom: fh.Geometry
    ci: CalibrationInput
    report: object
    shot: fh.Shot            # the whole tracked life of the ball (hand phase, then free flight)
    t_cross: float           # when the true flight comes down through the rim plane, s
    frame_cross: float


def make_court() -> Court:
    """A free throw from the side at 60 fps, its camera solved from the court's points and the rim."""
    geom = dataclasses.replace(fh.court_geometry(7.0, FPS), flight_s=1.25, speed_mps=7.25)
    world = np.array([w for _, w in COURT_POINTS], dtype=np.float64)
    clicks = calibration.project_points(geom.pose, world)
    ci = CalibrationInput(image_size=(1920, 1080), intrinsics=geom.pose.intrinsics,
                          points=tuple(CalibrationPoint(n, tuple(map(float, w)), tuple(map(float, c)))
                                       for (n, _), w, c in zip(COURT_POINTS, world, clicks, strict=True)))
    report = calibration.solve_calibration(ci)
    shot = fh.make_shot(geom, np.random.default_rng(3), noise_px=0.5, noise_r_px=0.2, start_frame=100,
                        release_phase=0.3)
    ts = np.arange(0.0, 1.25, 1.0 / 960.0)
    pos = fh.truth_flight(shot.p0, shot.v0, ts, shot.params, shot.lift_frac)
    i = int(np.flatnonzero((pos[:-1, 1] >= RIM[1]) & (pos[1:, 1] < RIM[1]))[-1])
    t_cross = shot.t_release + float(ts[i])
    return Court(geom, ci, report, shot, t_cross, t_cross * FPS)


@pytest.fixture(scope="module")
def court() -> Court:
    return make_court()


def _image(court: Court, frames: np.ndarray, positions: np.ndarray, track_id: int,
           rng: np.random.Generator) -> list[Observation]:
    uv, r = fh.image_ball(court.geom.pose, positions, court.shot.params.radius_m)
    uv = uv + rng.normal(0.0, 0.5, uv.shape)
    r = r + rng.normal(0.0, 0.2, r.shape)
    return [Observation(int(f), float(f) / FPS, float(a), float(b), float(c), "detected", 0.9, track_id)
            for f, (a, b), c in zip(frames, uv, r, strict=True)]


def _own_and_descent(court: Court, last_own: int = 122, first_again: int = 136
                     ) -> tuple[Flight, list[Observation]]:
    """The shot's own track up to ``last_own`` (it then leaves the frame) and its descent, tracked
    again from ``first_again`` on, as track 1, down to the true rim-plane crossing."""
    obs = court.shot.flight.observations
    own = Flight(tuple(o for o in obs if o.frame <= last_own))
    descent = [dataclasses.replace(o, track_id=1) for o in obs
               if first_again <= o.frame and o.time_s < court.t_cross]
    return own, descent


def _fit(court: Court, flight: Flight):
    rel = release.find_release(flight, FPS)
    return rel, fit_flight(flight, rel, court.report, court.ci, CONFIG, "reprojection")


def _join(court: Court, flight: Flight, pool: list[Observation]):
    rel, own_fit = _fit(court, flight)
    joined_flight, joined_fit, joined = join.join_later_observations(
        flight, rel, own_fit, pool, court.report, court.ci, CONFIG, rim=analyze._rim_point(court.ci))
    return own_fit, joined_flight, joined_fit, joined


def _truth_after(court: Court, frames: np.ndarray) -> np.ndarray:
    """True free-flight centres at ``frames`` (the flight carried on, whatever the obstacles)."""
    return fh.truth_flight(court.shot.p0, court.shot.v0, frames / FPS - court.shot.t_release,
                           court.shot.params, court.shot.lift_frac)


def test_the_descent_seen_again_is_joined_up_to_the_rim(court: Court) -> None:
    flight, descent = _own_and_descent(court)
    # in the net: the ball drops slowly, nearly straight down, from the rim-plane crossing on
    rng = np.random.default_rng(7)
    net_frames = np.arange(int(math.ceil(court.frame_cross)), int(math.ceil(court.frame_cross)) + 12)
    p_c = _truth_after(court, np.array([court.frame_cross]))[0]
    dt = (net_frames / FPS - court.t_cross)[:, None]
    in_net = _image(court, net_frames, p_c + dt * np.array([0.3, -1.2, 0.0]), 1, rng)
    own_fit, joined_flight, joined_fit, joined = _join(court, flight, descent + in_net)
    frames = [o.frame for o in joined]
    assert frames, "the descent was not joined"
    assert all(o.track_id == 1 for o in joined)
    # from the first frame the ball is seen again, in order, never the net, never past the crossing
    assert frames[0] == descent[0].frame and frames == sorted(frames)
    assert frames[-1] < court.frame_cross and not set(frames) & set(net_frames.tolist())
    assert len(frames) >= 10
    assert joined_flight.observations[:len(flight.observations)] == flight.observations
    # the fit sees the joined centres, not their radius (JoinParams.fit_joined_radius)
    later = joined_flight.observations[len(flight.observations):]
    assert [(o.frame, o.u, o.v) for o in later] == [(o.frame, o.u, o.v) for o in joined]
    assert all(math.isnan(o.radius_px) for o in later) and all(o.radius_px > 0 for o in joined)
    assert joined_fit.n_points == own_fit.n_points + len(joined)
    # the descent pins the flight down: the direction's uncertainty shrinks
    az_sigma = [math.sqrt(physics.angles_jacobian(f.v0_mps)[2] @ f.covariance[3:, 3:]
                          @ physics.angles_jacobian(f.v0_mps)[2]) for f in (own_fit, joined_fit)]
    assert az_sigma[1] < 0.8 * az_sigma[0], az_sigma


def test_a_ball_that_bounces_off_the_front_rim_is_cut_at_the_bounce(court: Court) -> None:
    flight, descent = _own_and_descent(court)
    bounce = descent[12].frame
    before = [o for o in descent if o.frame <= bounce]
    frames = np.arange(bounce + 1, bounce + 12)
    p_b = _truth_after(court, np.array([bounce]))[0]
    v_b = (p_b - _truth_after(court, np.array([bounce - 1]))[0]) * FPS
    v_out = np.array([-0.5 * v_b[0], -0.6 * v_b[1], v_b[2]])       # back and up: off the front rim
    t = (frames - bounce)[:, None] / FPS
    after = _image(court, frames, p_b + t * v_out + 0.5 * t**2 * np.array([0.0, -9.7, 0.0]), 1,
                   np.random.default_rng(8))
    _, _, _, joined = _join(court, flight, before + after)
    assert joined and max(o.frame for o in joined) <= bounce


def test_other_balls_are_never_joined(court: Court) -> None:
    flight, descent = _own_and_descent(court)
    rng = np.random.default_rng(9)
    gap = np.arange(123, 160)
    truth = _truth_after(court, gap)
    cam = court.geom.pose.position_m
    # the same flight 1.5 m nearer the camera (a bigger ball on nearly the same image path)
    nearer = truth + 1.5 * (cam - truth) / np.linalg.norm(cam - truth, axis=1, keepdims=True)
    # another ball 0.5 m under the shot's path, moving with it
    under = truth - np.array([0.0, 0.5, 0.0])
    # the next shot: a ball rising from the release point
    rise = court.shot.p0 + np.outer((gap - gap[0]) / FPS, court.shot.v0) \
        + 0.5 * np.outer(((gap - gap[0]) / FPS) ** 2, [0.0, -9.7, 0.0])
    # a ball crossing the path: on it for a single frame
    k = 20
    v_cross = np.array([0.0, 0.0, 6.0])
    crossing = truth[k] + np.outer((gap - gap[k]) / FPS, v_cross)
    others = (_image(court, gap, nearer, 2, rng) + _image(court, gap, under, 3, rng)
              + _image(court, gap, rise, 4, rng) + _image(court, gap, crossing, 5, rng))
    _, _, _, joined = _join(court, flight, others)
    assert joined == []
    # with the descent among them only the descent is joined
    _, _, _, joined = _join(court, flight, others + descent)
    assert joined and {o.track_id for o in joined} == {1}


def test_a_flight_that_ended_at_an_impact_gets_nothing_joined(court: Court) -> None:
    flight, descent = _own_and_descent(court)
    # the shot's own track goes on right after the flight's end: the splitter ended it at a change of
    # motion there (an impact), not because the ball was lost
    after = [o for o in court.shot.flight.observations if 123 <= o.frame <= 126]
    assert after and all(o.track_id == flight.observations[0].track_id for o in after)
    _, _, _, joined = _join(court, flight, after + descent)
    assert joined == []
    # lost instead (the track ends with the flight): the descent is joined
    _, _, _, joined = _join(court, flight, descent)
    assert joined


def test_nothing_to_join_leaves_the_shot_as_it_was(court: Court) -> None:
    flight, _ = _own_and_descent(court)
    rel, own_fit = _fit(court, flight)
    out = join.join_later_observations(flight, rel, own_fit, [], court.report, court.ci, CONFIG,
                                       rim=analyze._rim_point(court.ci))
    assert out[0] is flight and out[1] is own_fit and out[2] == []


def test_a_joined_descent_does_not_make_the_next_shot_an_overlap() -> None:
    def shot(release_frame: int, own: range, joined: range) -> dict:
        obs = [{"frame": f} for f in own] + [{"frame": f, "joined": True} for f in joined]
        return {"release": {"frame": release_frame}, "fit": {"n_points": len(obs)}, "observations": obs}

    warnings: list[str] = []
    kept = decide.drop_overlapping([shot(10, range(0, 40), range(60, 90)), shot(85, range(70, 120), range(0))],
                                     warnings)
    assert [s["release"]["frame"] for s in kept] == [10, 85] and warnings == []
    # the shots' own tracks overlapping is still one ball counted twice
    kept = decide.drop_overlapping([shot(10, range(0, 80), range(0)), shot(60, range(50, 120), range(0))],
                                     warnings)
    assert len(kept) == 1 and warnings


# --------------------------------------------------------------------------------------------------
# The renderer's clip: the camera crops the apex
# --------------------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def cropped(tmp_path_factory: pytest.TempPathFactory) -> dict:
    out = tmp_path_factory.mktemp("apex_cropped_make")
    synth.render_scene(synth.load_scene(SCENE), out)
    info, obs = analyze.track_clip(out / "clip.mp4", CONFIG)
    calib = json.loads((out / "calibration.json").read_text())
    ci, report = analyze.prepare_calibration(calib, (info.width, info.height))
    with_join = analyze.build_document(info, ci, report, obs, CONFIG)
    flights = track.split_flights(obs, CONFIG, info.fps_float)
    without, _ = analyze.analyze_flights(flights, report, ci, CONFIG, info.fps_float)
    return {"out": out, "info": info, "obs": obs, "flights": flights, "calib": calib, "doc": with_join,
            "without": without, "truth": json.loads((out / "shots.json").read_text()),
            "scene_truth": json.loads((out / "scene_truth.json").read_text())}


def _render_and_analyze(scene: dict, out: Path) -> dict:
    synth.render_scene(synth.load_scene(scene), out)
    info, obs = analyze.track_clip(out / "clip.mp4", CONFIG)
    calib = json.loads((out / "calibration.json").read_text())
    ci, report = analyze.prepare_calibration(calib, (info.width, info.height))
    return {"out": out, "info": info, "obs": obs, "calib": calib,
            "doc": analyze.build_document(info, ci, report, obs, CONFIG),
            "truth": json.loads((out / "shots.json").read_text()),
            "scene_truth": json.loads((out / "scene_truth.json").read_text())}


def _truth_uv(c: dict, frames: list[int]) -> np.ndarray:
    import csv

    import cv2

    rows = list(csv.DictReader((c["out"] / "truth.csv").open()))
    t = np.array([float(r["time_s"]) for r in rows])
    xyz = np.array([[float(r["x"]), float(r["y"]), float(r["z"])] for r in rows])
    when = np.asarray(frames, dtype=np.float64) / c["info"].fps_float
    p = np.column_stack([np.interp(when, t, xyz[:, k]) for k in range(3)])
    st = c["scene_truth"]
    uv, _ = cv2.projectPoints(p, np.array(st["rvec"], float), np.array(st["tvec"], float),
                              np.array(st["K"], float), np.array(st["dist"], float))
    return uv.reshape(-1, 2)


def test_the_splitter_keeps_one_flight_when_the_ball_leaves_the_frame_at_its_apex(cropped: dict) -> None:
    flights = cropped["flights"]
    shot = cropped["truth"]["shots"][0]
    assert len(flights) == 1, [(f.start_frame, f.end_frame) for f in flights]
    fl = flights[0]
    # the flight ends where the ball leaves the top of the frame (its image is cut there), and the
    # descent seen again later is never taken for a shot of its own
    top = [o for o in fl.observations if o.source == "detected"][-1]
    assert top.v < 3 * top.radius_px
    assert fl.end_frame < int(shot["flight_end"]["frame"]) - 10
    later = [o for o in cropped["obs"] if o.frame > fl.end_frame + 2 and o.source == "detected"]
    assert later, "the renderer's ball comes back into view"


def test_the_cropped_apex_shot_joins_its_descent_and_says_so(cropped: dict) -> None:
    doc = cropped["doc"]
    assert len(doc["shots"]) == 1, doc["warnings"]
    shot = doc["shots"][0]
    joined = [o for o in shot["observations"] if o.get("joined")]
    own = [o for o in shot["observations"] if not o.get("joined")]
    assert len(joined) >= 8 and shot["fit"]["n_joined"] == len(joined)
    assert min(o["frame"] for o in joined) > max(o["frame"] for o in own)
    assert all(o["source"] == "detected" for o in joined)
    # every joined observation is the shot's ball, still in free flight (before it drops into the net)
    end = cropped["truth"]["shots"][0]["flight_end"]
    assert end["kind"] == "net"
    assert max(o["frame"] for o in joined) < end["frame"]
    uv = np.array([[o["u"], o["v"]] for o in joined])
    err = np.hypot(*(uv - _truth_uv(cropped, [o["frame"] for o in joined])).T)
    assert np.all(err < 0.3 * np.array([o["radius_px"] for o in joined])), np.round(err, 2)
    # the trajectory now runs through the descent
    assert shot["trajectory"][-1]["frame"] == max(o["frame"] for o in joined)
    # without joining nothing is flagged
    assert all(not o.get("joined") for o in cropped["without"][0]["observations"])
    assert cropped["without"][0]["fit"]["n_joined"] == 0


def test_the_joined_descent_measures_the_shot_better(cropped: dict) -> None:
    truth = cropped["truth"]["shots"][0]
    speed, elev, azim = physics.release_angles(np.asarray(truth["release_velocity_mps"]))
    end = np.asarray(truth["flight_end"]["position_m"])       # where the ball came down through the ring

    def errors(shot: dict) -> dict[str, float]:
        # the engine's rim-plane crossing against the renderer's (its flight ends there, in the net)
        rim = shot["rim"]
        assert rim is not None
        return {"speed": abs(shot["speed_mps"] - speed), "elevation": abs(shot["elevation_deg"] - elev),
                "azimuth": abs(shot["azimuth_deg"] - azim),
                "rim_crossing_m": float(np.linalg.norm(np.asarray(rim["position_m"]) - end))}

    before, after = errors(cropped["without"][0]), errors(cropped["doc"]["shots"][0])
    for key in before:
        assert after[key] < before[key], (key, before, after)
    # by a margin where the descent carries the information: the direction and the crossing
    assert after["azimuth"] < 0.6 * before["azimuth"], (before, after)
    assert after["rim_crossing_m"] < 0.8 * before["rim_crossing_m"], (before, after)
    u0, u1 = cropped["without"][0]["uncertainty"], cropped["doc"]["shots"][0]["uncertainty"]
    assert u1["azimuth_deg"] < u0["azimuth_deg"]


def test_a_coachs_refit_keeps_the_joined_descent(cropped: dict) -> None:
    doc = cropped["doc"]
    shot = doc["shots"][0]
    size = (doc["video"]["width"], doc["video"]["height"])
    same = analyze.refit_shot(shot, cropped["calib"], doc["options"], video_size=size)
    assert same["fit"]["n_joined"] == shot["fit"]["n_joined"]
    assert same["release"]["frame"] == shot["release"]["frame"]
    assert abs(same["speed_mps"] - shot["speed_mps"]) < 0.02
    assert abs(same["azimuth_deg"] - shot["azimuth_deg"]) < 0.1
    # the coach rejects the joined frames: the refit is the shot's own track again
    joined = [o["frame"] for o in shot["observations"] if o.get("joined")]
    own_only = analyze.refit_shot(shot, cropped["calib"], doc["options"], excluded_frames=joined, video_size=size)
    assert own_only["fit"]["n_joined"] == 0
    assert abs(own_only["azimuth_deg"] - cropped["without"][0]["azimuth_deg"]) < 0.1
    # a release on the last frames of the shot's own track leaves no flight of its own to fit: the
    # joined descent does not stand in for it
    last_own = max(o["frame"] for o in shot["observations"] if not o.get("joined"))
    with pytest.raises(analyze.PipelineError, match="too few"):
        analyze.refit_shot(shot, cropped["calib"], doc["options"], release_frame=last_own - 1, video_size=size)


def test_the_joined_radius_adds_nothing_the_centres_do_not_carry(cropped: dict) -> None:
    """Why the joined observations' radius is left out of the fit by default: on the rendered clip
    (whose detections' size is unbiased) fitting it changes the shot by almost nothing."""
    fl = cropped["flights"][0]
    info = cropped["info"]
    ci, report = analyze.prepare_calibration(cropped["calib"], (info.width, info.height))
    rel = release.find_release(fl, info.fps_float)
    own_fit = fit_flight(fl, rel, report, ci, CONFIG, "reprojection")
    ins = {(o.frame, o.track_id) for o in fl.observations}
    pool = [o for o in cropped["obs"] if (o.frame, o.track_id) not in ins]
    angles = []
    for with_radius in (False, True):
        _, f, joined = join.join_later_observations(fl, rel, own_fit, pool, report, ci, CONFIG,
                                                    rim=analyze._rim_point(ci),
                                                    params=join.JoinParams(fit_joined_radius=with_radius))
        assert joined
        angles.append(np.array(physics.release_angles(f.v0_mps)))
    assert np.all(np.abs(angles[1] - angles[0]) < [0.03, 0.1, 0.1]), angles


def test_two_cropped_shots_join_only_their_own_ball(tmp_path: Path) -> None:
    """Two shots in one clip, both leaving the frame at the apex (the second one off the rim): each
    joins its own descent and nothing of the other ball, and nothing after its ball hits the rim."""
    scene = json.loads(SCENE.read_text())
    second = dict(scene["shots"][0], release_time_s=3.0, speed_mps=7.28, azimuth_deg=1.2)
    scene.update(name="apex_cropped_two", duration_s=4.9, shots=[scene["shots"][0], second])
    c = _render_and_analyze(scene, tmp_path)
    truth = c["truth"]["shots"]
    shots = c["doc"]["shots"]
    assert len(shots) == 2, c["doc"]["warnings"]
    assert [t["flight_end"]["kind"] for t in truth] == ["net", "rim"]
    for shot, t in zip(shots, truth, strict=True):
        joined = [o for o in shot["observations"] if o.get("joined")]
        assert joined, shot["release"]
        frames = [o["frame"] for o in joined]
        assert t["release_frame"] < min(frames) and max(frames) < t["flight_end"]["frame"]
        uv = np.array([[o["u"], o["v"]] for o in joined])
        err = np.hypot(*(uv - _truth_uv(c, frames)).T)
        assert np.all(err < 0.3 * np.array([o["radius_px"] for o in joined])), np.round(err, 2)


def test_the_join_gate_carries_the_lift_state_correlation(court: Court) -> None:
    """The lift is fitted with the release state and strongly correlated with it; the gate's predicted
    spread must use the fit's cross terms: the spread of flights sampled from the fit's joint
    covariance, not a block-diagonal one that inflates the prediction several-fold."""
    flight, _ = _own_and_descent(court)
    _, shot_fit = _fit(court, flight)
    cross = np.asarray(shot_fit.diagnostics.covariance_state_lift)
    lift_sigma = float(shot_fit.diagnostics.lift_sigma_per_s)
    t = np.array([shot_fit.release_time_s + 1.2])
    _, _, C = join._perturbed_flights(shot_fit, t)
    assert C.shape == (7, 7) and np.allclose(C[:6, 6], cross) and np.allclose(C[6, :6], cross)
    corr_vy = cross[4] / math.sqrt(C[4, 4] * lift_sigma**2)
    assert abs(corr_vy) > 0.5, corr_vy              # the correlation the gate must not drop
    # linearised spread at t vs the spread of flights drawn from the same joint covariance
    Pb, steps, C = join._perturbed_flights(shot_fit, t)   # row 0 the flight, then +/- each parameter
    J = (Pb[1::2] - Pb[2::2]) / (2.0 * steps[:, None, None])
    sigma_lin = np.sqrt(np.einsum("jta,jk,kta->ta", J, C, J))[0]
    rng = np.random.default_rng(0)
    x0 = np.r_[shot_fit.p0_m, shot_fit.v0_mps, (shot_fit.diagnostics.lift_linear_per_s or 0.0)]
    X = rng.multivariate_normal(x0, C, size=400)
    P = np.asarray(physics.simulate_batch(X[:, :3], X[:, 3:6], t, shot_fit.physics, shot_fit.release_time_s,
                                          lift_linear=X[:, 6]))[:, 0, :]
    sigma_mc = P.std(axis=0)
    assert np.allclose(sigma_lin, sigma_mc, rtol=0.25, atol=2e-4), (sigma_lin, sigma_mc)
    block = C.copy()
    block[:6, 6] = block[6, :6] = 0.0
    sigma_block = np.sqrt(np.einsum("jta,jk,kta->ta", J, block, J))[0]
    assert np.max(sigma_block / sigma_mc) > 1.3, (sigma_block, sigma_mc)
