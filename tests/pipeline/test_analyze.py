"""The whole engine on clips rendered by our own renderer: accuracy, robustness, re-fit, determinism."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from worker.pipeline.analyze import analyze_video, config_from_options, refit_shot
from worker.pipeline.errors import PipelineError
from worker.pipeline.physics import release_angles
from worker.synth import clip as synth

SCENES = Path(__file__).resolve().parents[2] / "worker" / "scenes"


@pytest.fixture(scope="module")
def rendered(tmp_path_factory: pytest.TempPathFactory):
    """Render each scene once per module: name -> output directory."""
    cache: dict[str, Path] = {}

    def get(name: str) -> Path:
        if name not in cache:
            out = tmp_path_factory.mktemp(name)
            synth.render_scene(synth.load_scene(SCENES / f"{name}.json"), out)
            cache[name] = out
        return cache[name]

    return get


def truth_shots(out: Path) -> list[dict[str, Any]]:
    return json.loads((out / "shots.json").read_text())["shots"]


def analyze(out: Path, **options: Any) -> dict[str, Any]:
    calib = json.loads((out / "calibration.json").read_text())
    return analyze_video(out / "clip.mp4", calib, config_from_options(options))


@pytest.mark.parametrize("scene", ["test_small", "test_small_court"])
def test_reprojection_recovers_the_release(rendered, scene: str) -> None:
    out = rendered(scene)
    doc = analyze(out)
    truth = truth_shots(out)
    assert len(doc["shots"]) == len(truth) == 1, doc["warnings"]
    shot, t = doc["shots"][0], truth[0]
    speed, elev, azim = release_angles(np.asarray(t["release_velocity_mps"]))
    fps = doc["video"]["fps"]
    # Goals of the issue at 60 fps and 640x360 (a coarse clip): 1 frame, a few cm, 0.1 m/s, 1 deg.
    assert abs(shot["release"]["time_s"] - t["release_time_s"]) * fps <= 1.0
    pos_err = np.linalg.norm(np.asarray(shot["release"]["position_m"]) - np.asarray(t["release_position_m"]))
    assert pos_err < 0.08
    assert abs(shot["speed_mps"] - speed) < 0.1
    assert abs(shot["elevation_deg"] - elev) < 1.0
    assert abs(shot["azimuth_deg"] - azim) < 2.0
    unc = shot["uncertainty"]
    assert 0 < unc["speed_mps"] < 0.5 and 0 < unc["elevation_deg"] < 5
    # The trajectory is sampled at every frame from release to the end of the tracked flight.
    frames = [p["frame"] for p in shot["trajectory"]]
    assert frames[0] == shot["release"]["frame"] and np.all(np.diff(frames) == 1)
    assert shot["fit"]["method"] == "reprojection" and shot["fit"]["rmse_px"] < 2.0


def test_fixed_depth_shows_the_studys_kind_of_error(rendered) -> None:
    out = rendered("test_small_court")
    t = truth_shots(out)[0]
    speed, elev, _ = release_angles(np.asarray(t["release_velocity_mps"]))
    rep = analyze(out)["shots"][0]
    fixed = analyze(out, method="fixed-depth")["shots"]
    assert len(fixed) == 1, "the same flights are shots whatever the 3D method"
    assert fixed[0]["fit"]["method"] == "fixed-depth"
    rep_err = abs(rep["speed_mps"] - speed) + abs(rep["elevation_deg"] - elev) / 10
    fixed_err = abs(fixed[0]["speed_mps"] - speed) + abs(fixed[0]["elevation_deg"] - elev) / 10
    assert fixed_err > 3 * rep_err


@pytest.mark.parametrize("scene", ["robust_no_ball", "robust_distractor", "robust_occluder",
                                   "robust_leaves_frame", "robust_second_ball", "robust_lighting"])
def test_robustness_scenes_invent_no_shot(rendered, scene: str) -> None:
    out = rendered(scene)
    doc = analyze(out)
    n_truth = len(truth_shots(out))
    assert len(doc["shots"]) <= n_truth, [s["release"] for s in doc["shots"]]
    if n_truth == 0:
        assert any("no shot" in w for w in doc["warnings"])
    for shot in doc["shots"]:
        match = min(abs(shot["release"]["time_s"] - t["release_time_s"]) for t in truth_shots(out))
        assert match < 0.1, "every reported shot is a real one"


@pytest.mark.parametrize("scene", ["robust_distractor", "robust_occluder", "robust_second_ball"])
def test_robustness_scenes_still_find_the_shot(rendered, scene: str) -> None:
    assert len(analyze(rendered(scene))["shots"]) == 1


def test_same_clip_twice_gives_identical_results(rendered) -> None:
    out = rendered("test_small")
    assert analyze(out) == analyze(out)


def test_refit_with_a_moved_release_frame_changes_the_numbers(rendered) -> None:
    out = rendered("test_small")
    doc = analyze(out)
    shot = doc["shots"][0]
    calib = json.loads((out / "calibration.json").read_text())
    same = refit_shot(shot, calib, doc["options"], video_size=(doc["video"]["width"], doc["video"]["height"]))
    assert abs(same["speed_mps"] - shot["speed_mps"]) < 0.02
    moved = refit_shot(shot, calib, doc["options"], release_frame=shot["release"]["frame"] + 4,
                       video_size=(doc["video"]["width"], doc["video"]["height"]))
    assert moved["release"]["frame"] == shot["release"]["frame"] + 4
    assert moved["correction"]["release_frame"] == shot["release"]["frame"] + 4
    assert moved["release"]["time_s"] > shot["release"]["time_s"]
    # Later in the flight the ball is higher and slower (it is rising against gravity).
    assert moved["release"]["position_m"][1] > shot["release"]["position_m"][1]
    assert moved["speed_mps"] < shot["speed_mps"]
    excluded = [o["frame"] for o in shot["observations"][-3:]]
    fewer = refit_shot(shot, calib, doc["options"], excluded_frames=excluded,
                       video_size=(doc["video"]["width"], doc["video"]["height"]))
    assert fewer["fit"]["n_points"] < shot["fit"]["n_points"]
    assert all(o.get("excluded") for o in fewer["observations"] if o["frame"] in excluded)


def test_refit_refuses_a_release_with_no_flight_after_it(rendered) -> None:
    out = rendered("test_small")
    doc = analyze(out)
    shot = doc["shots"][0]
    calib = json.loads((out / "calibration.json").read_text())
    with pytest.raises(PipelineError, match="too few"):
        refit_shot(shot, calib, doc["options"], release_frame=shot["observations"][-1]["frame"],
                   video_size=(doc["video"]["width"], doc["video"]["height"]))


def test_left_handed_calibration_reports_in_the_users_frame(rendered) -> None:
    out = rendered("test_small")
    calib = json.loads((out / "calibration.json").read_text())
    right = analyze_video(out / "clip.mp4", calib, config_from_options({}))
    mirrored = dict(calib, handedness="left",
                    points=[dict(p, world=[p["world"][0], p["world"][1], -p["world"][2]]) for p in calib["points"]])
    left = analyze_video(out / "clip.mp4", mirrored, config_from_options({}))
    a, b = right["shots"][0], left["shots"][0]
    assert b["release"]["position_m"][2] == pytest.approx(-a["release"]["position_m"][2], abs=1e-6)
    assert b["azimuth_deg"] == pytest.approx(-a["azimuth_deg"], abs=1e-6)
    assert b["speed_mps"] == pytest.approx(a["speed_mps"], abs=1e-9)
    assert left["calibration"]["camera_position_m"][2] == pytest.approx(
        -right["calibration"]["camera_position_m"][2], abs=1e-6)


def test_a_pose_model_without_a_wrist_near_the_ball_falls_back_to_the_ball(rendered, tmp_path: Path) -> None:
    from tests.pipeline.onnx_build import build_pose_model

    out = rendered("test_small")
    k = np.zeros((17, 3))
    k[:, 2] = 0.9   # a confident person in the top-left corner, far from the ball
    model = build_pose_model(tmp_path / "pose.onnx", [((40.0, 40.0, 30.0, 60.0), 0.9, k + 20.0)])
    with_pose = analyze(out, pose_model=str(model))
    without = analyze(out)
    assert len(with_pose["shots"]) == len(without["shots"]) == 1
    assert any("no wrist near the ball" in w for w in with_pose["warnings"])
    assert with_pose["shots"][0]["release"]["frame"] == without["shots"][0]["release"]["frame"]


def test_a_missing_pose_model_fails_before_decoding(rendered, tmp_path: Path) -> None:
    out = rendered("test_small")
    with pytest.raises(PipelineError, match="not found"):
        analyze(out, pose_model=str(tmp_path / "absent.onnx"))


def test_a_clip_sped_up_2x_is_measured_in_real_time(rendered, tmp_path: Path) -> None:
    """An edited clip that plays twice as fast as life (every frame kept, timestamps halved): its ball
    falls at 4 g in the file's time. The engine measures that from the flight, tracks it again in real
    time and says so; the shot's figures are those of the original clip."""
    import subprocess

    from tests.pipeline.video_helpers import FFMPEG

    out = rendered("test_small_court")
    fast = tmp_path / "fast.mp4"
    subprocess.run([FFMPEG, "-v", "error", "-y", "-itsscale", "0.5", "-i", str(out / "clip.mp4"), "-c", "copy",
                    str(fast)], check=True, timeout=60)
    calib = json.loads((out / "calibration.json").read_text())
    normal = analyze(out)
    doc = analyze_video(fast, calib, config_from_options({}))
    assert normal["video"]["time_scale"] == 1.0
    assert doc["video"]["time_scale"] == 2.0
    assert abs(doc["video"]["fps"] - 2 * normal["video"]["fps"]) < 1e-6  # the file's own rate
    assert any("2x faster than real time" in w for w in doc["warnings"]), doc["warnings"]
    assert len(doc["shots"]) == len(normal["shots"]) == 1, doc["warnings"]
    a, b = doc["shots"][0], normal["shots"][0]
    assert a["release"]["frame"] == b["release"]["frame"]
    assert abs(a["release"]["time_s"] - b["release"]["time_s"]) < 1e-6
    assert abs(a["speed_mps"] - b["speed_mps"]) < 0.02
    assert abs(a["elevation_deg"] - b["elevation_deg"]) < 0.2
    # told that the clip is real time, the engine finds no shot in it (its balls fall at 4 g)
    forced = analyze_video(fast, calib, config_from_options({"time_scale": 1}))
    assert forced["video"]["time_scale"] == 1.0 and not forced["shots"]


def test_make_or_miss_is_decided_where_the_calibration_names_the_rim(rendered) -> None:
    """The rendered free throw ends on the ring (shots.json flight_end kind "rim"): a rim shot, from
    the flight and the frames at the ring; without a rim the outcome is unknown and says why."""
    out = rendered("test_small_court")
    assert truth_shots(out)[0]["flight_end"]["kind"] == "rim"
    shot = analyze(out)["shots"][0]
    oc = shot["outcome"]
    assert oc["result"] in ("make", "miss") and oc["kind"] is not None and oc["kind"].startswith("rim"), oc
    assert oc["frames"] and 0.0 < oc["confidence"] <= 1.0 and "image" in oc["method"], oc
    no_rim = analyze(rendered("test_small"))["shots"][0]["outcome"]
    assert no_rim["result"] == "unknown" and "names no rim" in no_rim["reason"], no_rim
