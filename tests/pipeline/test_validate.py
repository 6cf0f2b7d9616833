"""Validation (the study's Section 5) on constructed truths with known answers."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from tests.pipeline.validate_helpers import (
    Session,
    ShotSpec,
    drop_truth,
    motive_csv_text,
    render_drop_clip,
    result_doc,
)
from worker.pipeline import physics
from worker.pipeline.errors import TruthError
from worker.validation import gt_release, metrics, sync, validate
from worker.validation.report import format_table, write_report
from worker.validation.truth_io import Truth, write_truth_csv

FPS = 120000 / 1001
REPO = Path(__file__).resolve().parents[2]

# Release times deliberately between mocap samples (240 Hz) and video frames.
ONE = [ShotSpec(1.0013)]
THREE = [ShotSpec(1.0013), ShotSpec(3.7021, speed_mps=4.5, elevation_deg=55.0, azimuth_deg=-2.0),
         ShotSpec(6.5007, push_s=0.25, p_release_m=(0.1, 1.0, 1.2), azimuth_deg=4.0)]


@pytest.fixture(scope="module")
def one() -> Session:
    return Session(ONE, 2.6)


@pytest.fixture(scope="module")
def three() -> Session:
    return Session(THREE, 8.5)


def _gt_times(truth: Truth) -> list[float]:
    return [g.t_gt_s for g in gt_release.find_gt_releases(truth)]


# ----------------------------------------------------------------------------- GT release heuristic


def test_gt_release_heuristic_on_a_clean_flight(one):
    truth = one.truth()
    shots = gt_release.find_gt_releases(truth)
    assert len(shots) == 1
    g = shots[0]
    t_rel = ONE[0].t_release_s
    first_flight = math.ceil(t_rel * 240) / 240  # the first sample labelled "flight"
    assert g.true_release_s == pytest.approx(first_flight)
    delay_samples = g.delay_s * 240
    # The window-25 smoothing can only see free fall once most of its window is past the release:
    # the study's heuristic is late by a few samples, never early, never more than half a window.
    assert 1 <= delay_samples <= 12, delay_samples
    assert g.t_gt_s == pytest.approx(first_flight + g.delay_s)
    # The change-point estimate recovers the exact (sub-sample) release.
    assert abs(g.t_refined_s - t_rel) * 240 < 1.0
    # The GT fit (the study's physics equals the constructed flight's) gives the state at T_GT.
    v_true = one.velocity(0, g.t_gt_s)
    sp, el, az = physics.release_angles(v_true)
    assert g.speed_mps == pytest.approx(sp, abs=1e-3)
    assert g.elevation_deg == pytest.approx(el, abs=0.01)
    assert g.azimuth_deg == pytest.approx(az, abs=0.01)
    np.testing.assert_allclose(g.p0_m, one.positions(np.array([g.t_gt_s]))[0], atol=1e-4)
    # The segment runs to the board impact (within one mocap sample) and not past it.
    assert one.impacts[0] - 1.5 / 240 <= g.t_end_s <= one.impacts[0] + 1.0 / 240


def test_phase_column_is_not_used_to_find_the_release(one):
    with_phase = gt_release.find_gt_releases(one.truth())
    without = gt_release.find_gt_releases(one.truth(with_phase=False))
    assert [g.t_gt_s for g in with_phase] == [g.t_gt_s for g in without]
    assert without[0].delay_s is None and without[0].true_release_s is None


def test_refine_option_uses_the_change_point(one):
    g = gt_release.find_gt_releases(one.truth(), gt_release.GtReleaseParams(refine=True))[0]
    # T_GT becomes the first sample at or after the change point: the first free-flight sample.
    assert g.t_gt_s == pytest.approx(math.ceil(ONE[0].t_release_s * 240) / 240)
    assert g.delay_s == pytest.approx(0.0)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_heuristic_with_mocap_noise(three, seed):
    truth = three.truth(noise_m=0.0005, rng=np.random.default_rng(seed))
    shots = gt_release.find_gt_releases(truth)
    assert len(shots) == 3
    for g, spec in zip(shots, THREE, strict=True):
        assert 0 < g.delay_s * 240 <= 12
        sp, _, _ = physics.release_angles(three.velocity(THREE.index(spec), g.t_gt_s))
        assert g.speed_mps == pytest.approx(sp, abs=0.05)


def test_bounces_and_drops_are_not_shots(three):
    # The constructed session bounces off the board and the floor after every shot.
    assert len(gt_release.find_gt_releases(three.truth())) == 3
    drop, _ = drop_truth(offset_s=0.0, duration_s=4.0, t_drop_video_s=0.5)
    assert gt_release.find_gt_releases(drop) == []
    kept = gt_release.find_gt_releases(drop, gt_release.GtReleaseParams(reject_bounces=False))
    assert len(kept) >= 1  # without the rule the first bounce would count as a launch


# ----------------------------------------------------------------------------- metrics


@pytest.mark.parametrize("with_velocity", [False, True], ids=["trajectory", "fitted-state"])
def test_result_shifted_5cm_gives_rmse_5cm(one, with_velocity):
    truth = one.truth()
    t_gt = _gt_times(truth)
    doc = result_doc(one, t_gt, shift_m=(0.03, 0.0, 0.04), with_velocity=with_velocity)
    out = validate.validate(truth, doc)
    assert (out["matched"], out["truth_shots"], out["false_shots"]) == (1, 1, 0)
    m = out["metrics"]
    assert m["rmse_m"]["mean"] == pytest.approx(0.05, abs=1e-3)
    assert m["max_deviation_m"]["mean"] == pytest.approx(0.05, abs=1e-3)
    assert m["initial_offset_m"]["mean"] == pytest.approx(0.05, abs=1e-3)
    assert m["release_position_error_m"]["mean"] == pytest.approx(0.05, abs=1e-3)
    assert m["temporal_error_s"]["mean"] == pytest.approx(0.0, abs=1e-12)
    assert m["tracked_pct"]["mean"] > 99.0
    assert m["speed_error_mps"]["mean"] < 0.01
    assert m["elevation_error_deg"]["mean"] < 0.05
    assert m["azimuth_error_deg"]["mean"] < 0.05
    shot = out["shots"][0]
    assert shot["mono"]["source"] == ("velocity" if with_velocity else "trajectory")
    assert shot["n_compared"] > 50


@pytest.mark.parametrize("with_velocity", [False, True], ids=["trajectory", "fitted-state"])
def test_release_two_frames_late(one, with_velocity):
    truth = one.truth()
    t_gt = _gt_times(truth)
    late = 2.0 / FPS
    doc = result_doc(one, [t_gt[0] + late], with_velocity=with_velocity)
    out = validate.validate(truth, doc)
    shot = out["shots"][0]
    assert shot["temporal_error_s"] == pytest.approx(late, abs=1e-9)
    assert shot["temporal_error_signed_s"] == pytest.approx(late, abs=1e-9)
    # The monocular flight is evaluated back at T_GT: no spatial error comes from the timing alone...
    assert shot["initial_offset_m"] < 2e-3
    assert shot["rmse_m"] < 1e-4
    # ...but its release position (at T_mono) is where the ball was two frames later.
    moved = np.linalg.norm(one.positions(np.array([t_gt[0] + late]))[0] - one.positions(np.array([t_gt[0]]))[0])
    assert shot["release_position_error_m"] == pytest.approx(moved, abs=1e-3)
    # Two frames of the GT window are not covered by the monocular samples.
    expected = 100.0 * (1.0 - late / shot["gt_window_s"])
    assert shot["tracked_pct"] == pytest.approx(expected, abs=0.3)
    assert shot["speed_error_mps"] < 0.01


def test_offset_moves_detections_onto_the_truth_time_base(one):
    truth = one.truth()
    t_gt = _gt_times(truth)
    offset = 12.5  # truth time = video time + offset
    doc = result_doc(one, [t_gt[0]])
    for s in doc["shots"]:
        s["release"]["time_s"] -= offset
        for q in s["trajectory"]:
            q["time_s"] -= offset
    assert validate.validate(truth, doc)["matched"] == 0
    out = validate.validate(truth, doc, offset_s=offset)
    assert out["matched"] == 1
    assert out["metrics"]["rmse_m"]["mean"] == pytest.approx(0.0, abs=1e-4)


def test_x_end_limits_the_window(one):
    truth = one.truth()
    t_gt = _gt_times(truth)
    doc = result_doc(one, t_gt, shift_m=(0.0, 0.0, 0.05))
    full = validate.validate(truth, doc, x_end=None)["shots"][0]
    short = validate.validate(truth, doc, x_end=1.5)["shots"][0]
    assert short["gt_window_s"] < full["gt_window_s"]
    # X(t) of the constructed flight reaches 1.5 m at this time:
    t = np.linspace(t_gt[0], one.impacts[0], 20001)
    t_cross = t[np.argmax(one.positions(t)[:, 0] >= 1.5)]
    assert short["gt_window_s"] == pytest.approx(t_cross - t_gt[0], abs=1e-3)
    assert short["tracked_pct"] > 99.0


def test_matching_multiple_shots_with_false_and_missed(three):
    truth = three.truth()
    t_gt = _gt_times(truth)
    assert len(t_gt) == 3
    # shot 0 detected 10 ms late and again (a duplicate) 0.3 s late; shot 1 missed; shot 2 20 ms early;
    # a false detection 0.8 s before shot 2.
    times = [t_gt[0] + 0.01, t_gt[0] + 0.3, t_gt[2] - 0.02, t_gt[2] - 0.8]
    doc = result_doc(three, times, shot_ids=[0, 0, 2, -1])
    out = validate.validate(truth, doc)
    assert (out["matched"], out["truth_shots"], out["false_shots"]) == (2, 3, 2)
    by_status: dict[str, list[dict]] = {}
    for r in out["shots"]:
        by_status.setdefault(r["status"], []).append(r)
    matched = {r["detection_index"]: r["gt_index"] for r in by_status["matched"]}
    assert matched == {0: 0, 2: 2}
    assert sorted(r["detection_index"] for r in by_status["false_shot"]) == [1, 3]
    assert [r["gt_index"] for r in by_status["missed"]] == [1]
    errs = sorted(r["temporal_error_s"] for r in by_status["matched"])
    assert errs == pytest.approx([0.01, 0.02], abs=1e-9)
    assert out["metrics"]["temporal_error_s"]["mean"] == pytest.approx(0.015, abs=1e-9)
    # The heuristic's delay is reported for every GT shot (matched or missed) with phases.
    assert 1 / 240 <= out["gt_release_delay_s"]["mean"] <= 12 / 240


def test_match_shots_is_one_to_one_closest_first():
    pairs = metrics.match_shots([1.0, 1.1, 5.0, 9.0], [1.08, 4.6, 20.0], tolerance_s=0.5)
    assert pairs == [(1, 0), (2, 1)]


def test_json_document_has_the_issue_keys(three):
    truth = three.truth()
    out = validate.validate(truth, result_doc(three, _gt_times(truth)))
    assert list(out) == ["matched", "truth_shots", "false_shots", "metrics", "shots", "gt_release_delay_s"]
    no_phase = validate.validate(three.truth(with_phase=False), result_doc(three, _gt_times(truth)))
    assert list(no_phase) == ["matched", "truth_shots", "false_shots", "metrics", "shots"]
    assert list(out["metrics"]) == list(metrics.METRIC_KEYS) == [
        "temporal_error_s", "release_position_error_m", "initial_offset_m", "rmse_m", "max_deviation_m",
        "tracked_pct", "speed_error_mps", "elevation_error_deg", "azimuth_error_deg"]
    for stats in out["metrics"].values():
        assert list(stats) == ["mean", "sd", "median", "iqr"]
    json.dumps(out, allow_nan=False)  # strictly JSON: NaN became null


# ----------------------------------------------------------------------------- aggregation


def _record(**values: float) -> dict:
    rec = {"status": "matched", **{k: values.get(k, 0.0) for k in metrics.METRIC_KEYS}}
    rec["signed"] = {"speed_mps": values.get("d_speed", 0.0), "elevation_deg": 0.0, "azimuth_deg": 0.0}
    rec["gt"] = {"speed_mps": 4.0, "elevation_deg": 50.0, "azimuth_deg": 0.0}
    return rec


def test_aggregate_uses_the_study_columns():
    vals = [0.1, 0.4, 0.2, 0.9, 0.3]
    records = [_record(rmse_m=v) for v in vals] + [{"status": "false_shot"}, {"status": "missed", "gt": {}}]
    stats = metrics.aggregate(records)["rmse_m"]
    arr = np.array(vals)
    assert stats["mean"] == pytest.approx(arr.mean())
    assert stats["sd"] == pytest.approx(arr.std(ddof=1))
    assert stats["median"] == pytest.approx(0.3)
    assert stats["iqr"] == pytest.approx(np.percentile(arr, 75) - np.percentile(arr, 25))
    assert metrics.aggregate([_record(rmse_m=0.2)])["rmse_m"]["sd"] is None  # one shot: no SD


def test_bland_altman_bias_and_limits():
    diffs = [0.5, 0.7, 0.4, 0.6, 0.65]
    ba = metrics.bland_altman([_record(d_speed=d) for d in diffs])["speed_mps"]
    arr = np.array(diffs)
    assert ba["n"] == 5
    assert ba["bias"] == pytest.approx(arr.mean())
    assert ba["loa_low"] == pytest.approx(arr.mean() - 1.96 * arr.std(ddof=1))
    assert ba["loa_high"] == pytest.approx(arr.mean() + 1.96 * arr.std(ddof=1))
    assert ba["mean"] == pytest.approx(list(4.0 + arr / 2))


def test_combine_pools_clips(one, three):
    t1, t3 = one.truth(), three.truth()
    a = validate.validate(t1, result_doc(one, _gt_times(t1), shift_m=(0, 0, 0.05)))
    b = validate.validate(t3, result_doc(three, _gt_times(t3)[:2], shift_m=(0, 0, 0.02)))
    both = metrics.combine([a, b])
    assert (both["matched"], both["truth_shots"], both["false_shots"]) == (3, 4, 0)
    assert both["metrics"] == metrics.aggregate(a["shots"] + b["shots"])
    assert both["metrics"]["rmse_m"]["mean"] == pytest.approx((0.05 + 0.02 + 0.02) / 3, abs=1e-4)
    json.loads(json.dumps(both))


def test_study_table_constant():
    assert metrics.STUDY_TABLE_1["azimuth_error_deg"] == {"mean": 8.8472, "sd": 3.2349, "median": 9.0655,
                                                           "iqr": 4.1196}
    assert metrics.STUDY_TABLE_1["temporal_error_s"]["mean"] == 0.0270
    assert metrics.STUDY_TABLE_1["tracked_pct"]["median"] == 100.0
    assert set(metrics.STUDY_TABLE_1) == set(metrics.METRIC_KEYS)


# ----------------------------------------------------------------------------- bad results


@pytest.mark.parametrize("doc,message", [
    ([], "not a JSON object"),
    ({"schema": "other/1", "shots": []}, "is not a monoshot result"),
    ({"schema": "monoshot.result/1"}, "no 'shots' list"),
    ({"shots": [{"speed_mps": 4}]}, r"shots\[0\] has no 'release'"),
    ({"shots": [{"release": {"frame": 3}}]}, r"shots\[0\].release.time_s is missing"),
    ({"shots": [{"release": {"time_s": "1.2"}}]}, "must be a finite number"),
    ({"shots": [{"release": {"time_s": 1.0, "position_m": [1, 2]}}]}, "must be 3 finite numbers"),
    ({"shots": [{"release": {"time_s": 1.0}, "trajectory": [{"time_s": 1.0}]}]}, r"trajectory\[0\].position_m"),
], ids=["list", "schema", "no-shots", "no-release", "no-time", "string-time", "short-position", "traj"])
def test_bad_result_documents(one, doc, message):
    with pytest.raises(TruthError, match=message):
        validate.validate(one.truth(), doc)


# ----------------------------------------------------------------------------- report and CLI


def test_report_writes_markdown_and_pngs(tmp_path, three):
    truth = three.truth()
    t_gt = _gt_times(truth)
    out = validate.validate(truth, result_doc(three, [t + 0.01 for t in t_gt], shift_m=(0.05, 0.0, 0.02)))
    paths = write_report(out, tmp_path / "rep", title="constructed")
    text = paths["report"].read_text()
    assert text.startswith("# constructed")
    assert "| Azimuth angle MAE (deg) | 8.8472 | 3.2349 | 9.0655 | 4.1196 |" in text
    assert "| 3D RMSE (m) | 0.2392 | 0.0751 | 0.2361 | 0.0750 | 0.05" in text
    for key in ("speed_mps", "elevation_deg", "azimuth_deg"):
        png = paths[key].read_bytes()
        assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 5000
        assert f"]({paths[key].name})" in text
    table = format_table(out)
    assert "recall 100.0%" in table and "8.8472" in table


def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "worker.cli", *args], cwd=REPO, capture_output=True,
                          text=True, timeout=120)


@pytest.mark.slow
@pytest.mark.timeout(240)
def test_cli_validate_json_report_and_motive(tmp_path, three):
    truth = three.truth()
    csv_path = tmp_path / "truth.csv"
    write_truth_csv(csv_path, truth)
    res = tmp_path / "result.json"
    res.write_text(json.dumps(result_doc(three, _gt_times(truth), shift_m=(0.0, 0.0, 0.05))))
    out_json = tmp_path / "v.json"
    p = _cli("validate", "--truth", str(csv_path), "--result", str(res), "--json", str(out_json),
             "--report", str(tmp_path / "rep"))
    assert p.returncode == 0, p.stderr
    doc = json.loads(out_json.read_text())
    assert (doc["matched"], doc["truth_shots"], doc["false_shots"]) == (3, 3, 0)
    assert doc["metrics"]["rmse_m"]["mean"] == pytest.approx(0.05, abs=1e-3)
    assert (tmp_path / "rep" / "report.md").is_file()
    assert "3D RMSE (m)" in p.stdout and "0.2392" in p.stdout
    # The same truth as a Motive take in mm with Z mirrored.
    motive = tmp_path / "take.csv"
    motive.write_text(motive_csv_text(truth, to_file=np.diag([1.0, 1.0, -1.0])))
    p2 = _cli("validate", "--truth", str(motive), "--result", str(res), "--rigid-body", "Ball",
              "--axis-remap", "x,y,-z", "--json", str(tmp_path / "m.json"))
    assert p2.returncode == 0, p2.stderr
    doc2 = json.loads((tmp_path / "m.json").read_text())
    assert doc2["matched"] == 3 and "gt_release_delay_s" not in doc2  # Motive has no phase
    assert doc2["metrics"]["rmse_m"]["mean"] == pytest.approx(0.05, abs=1e-3)


@pytest.mark.slow
@pytest.mark.parametrize("case", ["bad-truth", "missing-result", "bad-json", "two-bodies"])
def test_cli_errors_exit_2(tmp_path, one, case):
    truth = one.truth()
    good = tmp_path / "truth.csv"
    write_truth_csv(good, truth)
    res = tmp_path / "result.json"
    res.write_text(json.dumps(result_doc(one, [1.0])))
    if case == "bad-truth":
        bad = tmp_path / "bad.csv"
        bad.write_text("time_s,x,y,z\n0,1,oops,3\n0.1,1,2,3\n0.2,1,2,3\n")
        args, msg = ["--truth", str(bad), "--result", str(res)], "line 2: not a number"
    elif case == "missing-result":
        args, msg = ["--truth", str(good), "--result", str(tmp_path / "nope.json")], "result file not found"
    elif case == "bad-json":
        (tmp_path / "r.json").write_text("{not json")
        args, msg = ["--truth", str(good), "--result", str(tmp_path / "r.json")], "not a JSON result document"
    else:
        motive = tmp_path / "take.csv"
        motive.write_text(motive_csv_text(truth))
        args, msg = ["--truth", str(motive), "--result", str(res)], "pick one with --rigid-body"
    p = _cli("validate", *args)
    assert p.returncode == 2
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("monoshot validate: error:") and msg in lines[0]


# ----------------------------------------------------------------------------- synchronisation


@pytest.fixture(scope="module")
def drop_clip(tmp_path_factory) -> tuple[Path, float]:
    path = tmp_path_factory.mktemp("drop") / "drop.mp4"
    t_imp = render_drop_clip(str(path), duration_s=1.3, t_drop_s=0.25)
    return path, t_imp


@pytest.mark.parametrize("detector", ["auto", "simple"])
def test_sync_offset_from_a_ball_drop(drop_clip, detector):
    clip, t_imp_video = drop_clip
    offset = 3.2109
    truth, t_imp_truth = drop_truth(offset, duration_s=6.0, t_drop_video_s=0.25)
    assert t_imp_truth - t_imp_video == pytest.approx(offset)
    r = sync.sync_offset(clip, truth, detector=detector)
    # Both sides refined to sub-sample time: well inside one frame (8.3 ms); the study's
    # frame/sample figure is within one frame too.
    assert abs(r.offset_s - offset) < 3e-3, r
    assert abs(r.offset_frame_s - offset) < 1.0 / FPS
    assert abs(r.truth_impact_s - t_imp_truth) < 1e-3
    assert r.video_impact_frame == round(t_imp_video * FPS) or abs(r.video_impact_frame / FPS - t_imp_video) < 1 / FPS


@pytest.mark.slow
@pytest.mark.timeout(240)
def test_cli_sync(tmp_path, drop_clip):
    clip, _ = drop_clip
    truth, _ = drop_truth(1.5, duration_s=5.0, t_drop_video_s=0.25)
    path = tmp_path / "drop_truth.csv"
    write_truth_csv(path, truth)
    p = _cli("sync", "--clip", str(clip), "--truth", str(path), "--json", str(tmp_path / "s.json"))
    assert p.returncode == 0, p.stderr
    assert json.loads((tmp_path / "s.json").read_text())["offset_s"] == pytest.approx(1.5, abs=3e-3)
    assert "offset_s 1.50" in p.stdout
    # A truth without a drop is a clear error.
    flat = tmp_path / "flat.csv"
    flat.write_text("time_s,x,y,z\n" + "".join(f"{i / 240:.6f},0,1,0\n" for i in range(500)))
    p = _cli("sync", "--clip", str(clip), "--truth", str(flat))
    assert p.returncode == 2 and "no ball drop found" in p.stderr


# ----------------------------------------------------------------------------- with the renderer's truth


def test_renderer_truth(tmp_path):
    """One extra check on the real renderer's truth.csv (buoyancy, Magnus lift, a shooter's hand)."""
    synth = pytest.importorskip("worker.synth.clip", reason="the renderer (worker/pipeline/synth.py) is not in this build")
    from worker.validation.truth_io import load_truth

    scene = REPO / "worker" / "scenes" / "test_small.json"
    synth.render_scene(scene, tmp_path)
    truth = load_truth(tmp_path / "truth.csv")
    shot = json.loads((tmp_path / "shots.json").read_text())["shots"][0]
    study = gt_release.find_gt_releases(truth)
    free = gt_release.find_gt_releases(truth, gt_release.GtReleaseParams(fit_model="free"))
    assert len(study) == len(free) == 1
    t_rel = shot["release_time_s"]
    assert 0 < (study[0].t_gt_s - t_rel) * 240 <= 12  # the study's heuristic: a few samples late
    assert abs(free[0].t_refined_s - t_rel) * 240 < 1.5  # the change point: within a sample or so
    # Free gravity and lift follow the truth's flight much better than the study's fixed 9.81 m/s^2.
    assert free[0].fit_rmse_m < 0.2 * study[0].fit_rmse_m
    g = free[0]
    _, v_at_release = physics.state_at(g.p0_m, g.v0_mps, t_rel, g.physics, g.t_gt_s)
    assert physics.release_angles(v_at_release)[0] == pytest.approx(shot["speed_mps"], abs=0.02)


def test_slow_free_flights_are_not_shots():
    """A ball tossed at 1.5 m/s (a small bounce, a roll off the rim) is no shot unless asked."""
    slow = Session([ShotSpec(1.0013, speed_mps=1.5, elevation_deg=60.0)], 2.6)
    truth = slow.truth()
    assert gt_release.find_gt_releases(truth) == []
    found = gt_release.find_gt_releases(truth, gt_release.GtReleaseParams(min_speed_mps=1.0))
    assert len(found) == 1 and found[0].speed_mps < 1.5
