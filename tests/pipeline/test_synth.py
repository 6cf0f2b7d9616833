"""Tests of the synthetic renderer: determinism, exactness of the image, the truth files, the scene format."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from fractions import Fraction
from pathlib import Path

import cv2
import numpy as np
import pytest

from tests.pipeline.synth_helpers import ffprobe, read_truth, shipped, small_lab_scene, variant
from worker.pipeline.errors import SceneError
from worker.synth.camera import TrueCamera, camera_rotation
from worker.synth.clip import SceneRender, load_scene, release_frame, render_scene
from worker.synth.physics import Air, release_velocity, spin_vector
from worker.synth.render import SphereMotion

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def small_clip(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict, dict]:
    """One rendered 640x360 60 fps lab clip (2 s, one shot) shared by the file-level tests."""
    out = tmp_path_factory.mktemp("small_clip")
    scene = small_lab_scene(click_noise_px=1.5, intrinsics_rel_error=0.02)
    summary = render_scene(scene, out)
    return out, scene, summary


# ---------------------------------------------------------------- determinism

def test_same_seed_gives_identical_truth_and_frames() -> None:
    scene = small_lab_scene(duration_s=1.3)
    a, b = SceneRender(load_scene(scene)), SceneRender(load_scene(scene))
    assert a.truth_rows() == b.truth_rows()
    assert a.calibration_doc() == b.calibration_doc()
    rel = release_frame(0.9, Fraction(60))
    for i in (0, 30, rel, rel + 5):
        assert np.array_equal(a.frame(i), b.frame(i)), f"frame {i} differs between two renders with the same seed"
    # and the seed matters: another seed gives other noise and other clicks
    c = SceneRender(load_scene(variant(scene, seed=99)))
    assert not np.array_equal(a.frame(rel), c.frame(rel))
    assert a.calibration_doc()[0]["points"] != c.calibration_doc()[0]["points"]


def test_same_seed_gives_identical_clip_files(tmp_path: Path) -> None:
    scene = small_lab_scene(duration_s=1.0, release_time_s=0.5)
    render_scene(scene, tmp_path / "a")
    render_scene(scene, tmp_path / "b")
    for name in ("truth.csv", "shots.json", "calibration.json"):
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes(), name
    fa = _decode(tmp_path / "a" / "clip.mp4", 3)
    fb = _decode(tmp_path / "b" / "clip.mp4", 3)
    assert all(np.array_equal(x, y) for x, y in zip(fa, fb, strict=True))


def _decode(path: Path, n: int) -> list[np.ndarray]:
    cap = cv2.VideoCapture(str(path))
    frames = []
    for _ in range(n):
        ok, f = cap.read()
        assert ok
        frames.append(f)
    cap.release()
    return frames


# ---------------------------------------------------------------- image exactness

@pytest.mark.parametrize(("model", "dist"), [
    ("pinhole", [-0.018, 0.006, 0.0, 0.0, 0.0]),
    ("pinhole", [-0.25, 0.006, 0.0, 0.0, 0.0]),
    ("fisheye", [0.08, -0.02, 0.0, 0.0]),
], ids=["gopro-linear", "strong-barrel", "fisheye"])
def test_rendered_ball_centre_matches_projection_of_truth(model: str, dist: list[float]) -> None:
    """Clean render (no noise, no shooter, no blur): the ball's image centroid is the truth's projection."""
    scene = variant(small_lab_scene(noise_sigma=0.0, shooter=False, exposure_s=0.0),
                    **{"camera.model": model, "camera.dist": dist})
    sr = SceneRender(load_scene(scene))
    p = sr.paths[0]
    frames = [i for i in range(sr.n_frames)
              if p.release_time_s + 0.02 < sr.frame_time(i) < p.end_time_s - 0.02][::6]
    assert len(frames) >= 5
    undistorted_miss = []
    for i in frames:
        t = sr.frame_time(i)
        uv_true = sr.project_truth(np.array([t]))[0]
        # 1) the renderer's own coverage (alpha) centroid
        (r0, r1, c0, c1), alpha, _ = sr.ball.coverage_and_colour(sr.motions[0], t)
        ys, xs = np.mgrid[r0:r1, c0:c1]
        cen = np.array([np.sum(alpha * xs), np.sum(alpha * ys)]) / np.sum(alpha)
        assert np.linalg.norm(cen - uv_true) < 1.0, (i, cen, uv_true)
        # 2) measured in the image: the blob that differs from the background
        img = sr.frame(i, noise=False)
        diff = np.abs(img.astype(np.int16) - sr.background.astype(np.int16)).sum(axis=2)
        mask = (diff > 30).astype(np.uint8)
        n, labels, stats, cents = cv2.connectedComponentsWithStats(mask)
        k = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
        assert np.linalg.norm(cents[k] - uv_true) < 1.0, (i, cents[k], uv_true)
        # the same point projected WITHOUT distortion is elsewhere when distortion is strong
        pc = sr.cam.to_camera(p.position(np.array([t])))[0]
        uv_pin = sr.cam.K @ (pc / pc[2])
        undistorted_miss.append(float(np.linalg.norm(uv_pin[:2] - uv_true)))
    if abs(dist[0]) > 0.05:
        assert max(undistorted_miss) > 3.0, "strong distortion must visibly move the ball in the image"


def test_ball_image_is_the_exact_perspective_ellipse() -> None:
    """Without distortion the image of a sphere is an ellipse centred at (tan(th+a) + tan(th-a)) / 2
    along the radial direction (th: off-axis angle of the centre, a = asin(r / D)); the renderer's
    coverage centroid sits there to a few thousandths of a pixel, i.e. NOT at the projected centre."""
    scene = variant(small_lab_scene(noise_sigma=0.0, shooter=False, exposure_s=0.0, width=1280, height=720),
                    **{"camera.dist": [0.0, 0.0, 0.0, 0.0, 0.0]})
    sr = SceneRender(load_scene(scene))
    p = sr.paths[0]
    offsets = []
    for i in range(int(p.release_time_s * 60) + 2, int(p.end_time_s * 60) - 1, 5):
        t = sr.frame_time(i)
        (r0, r1, c0, c1), alpha, _ = sr.ball.coverage_and_colour(sr.motions[0], t)
        ys, xs = np.mgrid[r0:r1, c0:c1]
        cen = np.array([np.sum(alpha * xs), np.sum(alpha * ys)]) / np.sum(alpha)
        pc = sr.cam.to_camera(p.position(np.array([t])))[0]
        dist = float(np.linalg.norm(pc))
        th, a = math.acos(pc[2] / dist), math.asin(sr.scene.physics.radius_m / dist)
        rho = 0.5 * (math.tan(th + a) + math.tan(th - a))
        ellipse_centre = sr.cam.K[:2, :2] @ (rho * pc[:2] / np.linalg.norm(pc[:2])) + sr.cam.K[:2, 2]
        assert np.linalg.norm(cen - ellipse_centre) < 0.02, (i, cen, ellipse_centre)
        offsets.append(float(np.linalg.norm(cen - sr.project_truth(np.array([t]))[0])))
    assert max(offsets) > 0.2  # the perspective offset is real, and a detector must not ignore it at 1080p


def test_camera_orientation_convention() -> None:
    """yaw/pitch/roll as documented in docs/scenes.md; look_at puts the target on the optical axis."""
    R0 = camera_rotation(0.0, 0.0, 0.0)  # columns: camera x (right), y (down), z (forward) in the world
    assert np.allclose(R0[:, 0], [1, 0, 0]) and np.allclose(R0[:, 1], [0, -1, 0]) and np.allclose(R0[:, 2], [0, 0, -1])
    assert camera_rotation(0.0, 10.0, 0.0)[1, 2] > 0  # positive pitch looks up
    assert camera_rotation(10.0, 0.0, 0.0)[0, 2] < 0  # positive yaw turns the view toward -X
    assert camera_rotation(0.0, 0.0, 10.0)[1, 0] > 0  # positive roll lifts the camera's right side
    for R in (camera_rotation(23.0, -11.0, 7.0), R0):
        assert np.allclose(R.T @ R, np.eye(3)) and np.linalg.det(R) == pytest.approx(1.0)
    scene = load_scene(variant(small_lab_scene(), **{"camera.position_m": [1.0, 2.0, 5.0],
                                                      "camera.look_at_m": [3.0, 1.0, 0.0]}))
    cam = TrueCamera.from_spec(scene.camera)
    uv = cam.project(np.array([[3.0, 1.0, 0.0]]))[0]
    assert np.allclose(uv, [scene.camera.cx, scene.camera.cy], atol=1e-6)
    # a point to the camera's right (+X seen from +Z) is right of centre; a higher point is higher
    assert cam.project(np.array([[3.5, 1.0, 0.0]]))[0, 0] > uv[0]
    assert cam.project(np.array([[3.0, 1.5, 0.0]]))[0, 1] < uv[1]


def test_rolling_shutter_and_blur_follow_the_row_times() -> None:
    """With a rolling shutter the ball is drawn where it is at its rows' time, not at the frame time."""
    scene = small_lab_scene(noise_sigma=0.0, shooter=False, exposure_s=0.0, readout_s=0.016)
    sr = SceneRender(load_scene(scene))
    p = sr.paths[0]
    # a frame late in the flight: the ball is low in the image (late rows) and fast
    i = int(math.floor(p.end_time_s * 60)) - 2
    t = sr.frame_time(i)
    (r0, r1, c0, c1), alpha, _ = sr.ball.coverage_and_colour(sr.motions[0], t)
    ys, xs = np.mgrid[r0:r1, c0:c1]
    cen = np.array([np.sum(alpha * xs), np.sum(alpha * ys)]) / np.sum(alpha)
    # the row of the ball's centre is read about v / H * readout after the frame time
    t_row = t + cen[1] / sr.cam.height * 0.016
    assert cen[1] > 120
    assert np.linalg.norm(cen - sr.project_truth(np.array([t_row]))[0]) < 1.0
    assert np.linalg.norm(cen - sr.project_truth(np.array([t]))[0]) > 2.0


# ---------------------------------------------------------------- output files

def test_clip_has_the_exact_frame_rate(tmp_path: Path) -> None:
    scene = small_lab_scene(fps="120000/1001", duration_s=0.5, release_time_s=0.3, width=320, height=180)
    summary = render_scene(scene, tmp_path)
    info = ffprobe(tmp_path / "clip.mp4")
    assert info["r_frame_rate"] == "120000/1001"
    assert info["codec_name"] == "h264" and info["pix_fmt"] == "yuv420p"
    assert int(info["nb_read_frames"]) == summary["frame_count"] == math.floor(Fraction(1, 2) * Fraction(120000, 1001))


def test_calibration_file_has_no_pose_and_honest_errors(small_clip: tuple[Path, dict, dict]) -> None:
    out, scene, _ = small_clip
    doc = json.loads((out / "calibration.json").read_text())
    assert set(doc) == {"image_size", "intrinsics", "points"}
    text = json.dumps(doc).lower()
    for word in ("rvec", "tvec", "position_m", "yaw", "pitch", "roll", "rotation", "pose"):
        assert word not in text
    assert doc["image_size"] == [640, 360]
    fx_true = scene["camera"]["intrinsics"]["fx"]
    assert doc["intrinsics"]["fx"] == pytest.approx(fx_true * 1.02, abs=1e-3)
    names = [p["name"] for p in doc["points"]]
    assert "behind the camera" not in names and len(names) == 6
    truth = json.loads((out / "scene_truth.json").read_text())
    sr = SceneRender(load_scene(scene))
    errs = []
    for p in doc["points"]:
        uv = sr.cam.project(np.array([p["world"]]))[0]
        errs.append(np.asarray(p["image"]) - uv)
        assert 0 <= p["image"][0] < 640 and 0 <= p["image"][1] < 360
    errs = np.array(errs)
    assert 0.2 < float(np.sqrt(np.mean(errs**2))) < 4.0  # click noise 1.5 px per axis
    # scene_truth.json does hold the true pose, consistent with the camera position
    R = np.array(truth["R"])
    assert np.allclose(-R.T @ np.array(truth["tvec"]), scene["camera"]["position_m"], atol=1e-9)
    assert np.allclose(cv2.Rodrigues(np.array(truth["rvec"]))[0], R, atol=1e-9)


def test_truth_csv_is_240hz_on_the_video_time_base(small_clip: tuple[Path, dict, dict]) -> None:
    out, scene, _ = small_clip
    header, data, phases = read_truth(out / "truth.csv")
    assert header == ["time_s", "x", "y", "z", "phase"]
    assert np.allclose(np.diff(data[:, 0]), 1 / 240, atol=2e-6)
    assert np.allclose(data[:, 0] * 240, np.round(data[:, 0] * 240), atol=1e-3)  # on the 240 Hz grid from time 0
    assert set(phases) == {"hand", "flight", "after"}
    order = [ph for k, ph in enumerate(phases) if k == 0 or ph != phases[k - 1]]
    assert order == ["hand", "flight", "after"]
    t_rel = scene["shots"][0]["release_time_s"]
    assert data[phases == "flight", 0].min() >= t_rel
    assert data[phases == "hand", 0].max() <= t_rel


def test_motion_before_release_is_not_ballistic(small_clip: tuple[Path, dict, dict]) -> None:
    out, scene, _ = small_clip
    _, data, phases = read_truth(out / "truth.csv")
    t, y = data[:, 0], data[:, 2]
    ay = (y[2:] - 2 * y[1:-1] + y[:-2]) * 240**2
    tc = t[1:-1]
    t_rel = scene["shots"][0]["release_time_s"]
    before = (tc > t_rel - 0.1) & (tc < t_rel - 2 / 240)
    after = (tc > t_rel + 2 / 240) & (tc < t_rel + 0.3)
    assert ay[before].max() > 2 * 9.81, "the hand must accelerate the ball upward much harder than gravity"
    assert np.all(np.abs(ay[after] + 9.67) < 0.6), "after release the ball is in free flight (g less buoyancy)"


@pytest.mark.parametrize("push", ["abrupt", "fade"])
def test_release_state_is_exact_and_continuous(push: str) -> None:
    sr = SceneRender(load_scene(small_lab_scene(push=push, duration_s=1.5)))
    p = sr.paths[0]
    t_rel = p.release_time_s
    doc = sr.shots_doc()["shots"][0]
    v = np.array(doc["release_velocity_mps"])
    # the derivative of the truth on both sides of release equals the reported release velocity
    h = 1e-6
    v_before = (p.position(np.array([t_rel]))[0] - p.position(np.array([t_rel - h]))[0]) / h
    v_after = (p.position(np.array([t_rel + h]))[0] - p.position(np.array([t_rel]))[0]) / h
    assert np.allclose(v_before, v, atol=1e-3) and np.allclose(v_after, v, atol=1e-3)
    assert np.allclose(p.position(np.array([t_rel]))[0], doc["release_position_m"], atol=1e-9)
    shot = sr.scene.shots[0]
    assert doc["speed_mps"] == pytest.approx(shot.speed_mps, abs=1e-9)
    assert doc["elevation_deg"] == pytest.approx(shot.elevation_deg, abs=1e-9)
    assert doc["azimuth_deg"] == pytest.approx(shot.azimuth_deg, abs=1e-9)
    # acceleration jump at release: large for abrupt, none for fade
    d = 2e-3
    a_before = (p.position(np.array([t_rel]))[0] - 2 * p.position(np.array([t_rel - d]))[0]
                + p.position(np.array([t_rel - 2 * d]))[0]) / d**2
    a_after = (p.position(np.array([t_rel + 2 * d]))[0] - 2 * p.position(np.array([t_rel + d]))[0]
               + p.position(np.array([t_rel]))[0]) / d**2
    jump = float(np.linalg.norm(a_before - a_after))
    assert (jump > 20.0) if push == "abrupt" else (jump < 1.0)
    assert doc["release_frame"] == math.ceil(t_rel * 60 - 1e-9)
    assert sr.frame_time(doc["release_frame"]) >= t_rel > sr.frame_time(doc["release_frame"] - 1)


def test_truth_physics_differs_from_a_drag_only_model() -> None:
    """Buoyancy and Magnus lift are in the truth: 2 to 6 % of g lift at 1 to 3 rev/s, in the flight plane."""
    scene = load_scene(small_lab_scene())
    air = Air(scene.physics)
    shot = scene.shots[0]
    v = release_velocity(shot)
    for rps in (1.0, 3.0):
        w = spin_vector(shot) * rps / shot.backspin_rps
        lift = air.accel(v, w) - air.accel(v, np.zeros(3))
        assert 0.015 * 9.81 < np.linalg.norm(lift) < 0.07 * 9.81
        assert abs(lift @ np.cross(v, [0.0, 1.0, 0.0])) < 1e-9  # no sideways component
        assert lift[1] > 0
    assert air.g_eff == pytest.approx(9.67, abs=0.02)


def test_flights_end_at_the_board_or_rim_or_floor_and_continue_after() -> None:
    sr = SceneRender(load_scene(shipped("test_small_court")))
    p = sr.paths[0]
    assert p.end_kind in {"rim", "board", "net", "floor"}
    after = [s for s in p.segments if s.phase == "after"]
    assert after and after[-1].t1 > p.end_time_s + 0.3
    # the ball never goes through the floor
    ts = np.linspace(p.t_start, p.t_stop, 2000)
    assert np.nanmin(p.position(ts)[:, 1]) >= sr.scene.physics.radius_m - 1e-6
    doc = sr.shots_doc()["shots"][0]
    assert doc["flight_end"]["kind"] == p.end_kind


def test_nuisances_render(tmp_path: Path) -> None:
    """Distractor, second ball, occluder and lighting change all change the image where expected."""
    base = small_lab_scene(noise_sigma=0.0, duration_s=1.6)
    plain = SceneRender(load_scene(base))
    i = release_frame(0.9, Fraction(60)) + 10
    t = plain.frame_time(i)
    ex = {"distractor_orange": {"position_m": [2.2, 0.87, -3.2], "radius_m": 0.12},
          "second_ball_rolling": {"start_m": [2.0, -1.6], "velocity_mps": [-1.0, 0.0]},
          "occluder": {"start_m": [2.4, 0.95, 0.6], "velocity_mps": [0.0, 0.0, 0.0], "size_m": [0.3, 1.9, 0.3]},
          "lighting_change": {"time_s": 0.5, "gain": 0.6, "ramp_s": 0.0}}
    full = SceneRender(load_scene(variant(base, **{"extras": {**base["extras"], **ex}})))
    a, b = plain.frame(i, noise=False), full.frame(i, noise=False)
    assert float(np.mean(b)) < 0.75 * float(np.mean(a))  # the lights went down
    rolling_uv = full.cam.project(full.rolling.position(np.array([t])))[0]
    u, v = int(round(rolling_uv[0])), int(round(rolling_uv[1]))
    px = b[v - 2:v + 3, u - 2:u + 3].reshape(-1, 3).astype(float).mean(axis=0)
    assert px[2] > px[0] + 20  # orange (R > B) where the second ball is
    occ_uv = full.cam.project(np.array([[2.4, 0.95, 0.6]]))[0]
    assert 0 < occ_uv[0] < 640
    assert np.all(b[int(occ_uv[1]), int(occ_uv[0])] < 60)  # the dark occluder
    dist_uv = full.cam.project(np.array([[2.2, 0.87, -3.2]]))[0]
    u, v = int(round(dist_uv[0])), int(round(dist_uv[1]))
    px = full.background[v - 2:v + 3, u - 2:u + 3].reshape(-1, 3).astype(float).mean(axis=0)
    assert px[2] > px[0] + 40


def test_no_ball_scene_renders_empty_truth(tmp_path: Path) -> None:
    summary = render_scene(variant(shipped("robust_no_ball"), duration_s=0.5), tmp_path)
    header, data, _ = read_truth(tmp_path / "truth.csv")
    assert header == ["time_s", "x", "y", "z", "phase"] and data.shape[0] == 0
    assert json.loads((tmp_path / "shots.json").read_text())["shots"] == []
    assert summary["frame_count"] == 30


def test_sphere_motion_outside_view_is_skipped() -> None:
    sr = SceneRender(load_scene(small_lab_scene(duration_s=1.0)))
    behind = SphereMotion(lambda t: np.tile([1.6, 1.0, 5.0], (np.size(t), 1)), 0.12, lambda t: np.eye(3))
    assert sr.ball.coverage_and_colour(behind, 0.0) is None


# ---------------------------------------------------------------- scene files

def test_shipped_scenes_are_valid() -> None:
    names = sorted(p.stem for p in (REPO / "worker" / "scenes").glob("*.json"))
    for required in ("lab", "court_phone60", "court_phone30", "court_gopro120", "test_small"):
        assert required in names
    bench = sorted((REPO / "bench" / "scenes").glob("*.json"))
    scenes = [load_scene(p) for p in bench]
    assert len(scenes) >= 6 and sum(len(s.shots) for s in scenes) >= 30
    assert {float(s.camera.fps) for s in scenes} >= {30.0, float(Fraction(60000, 1001)), float(Fraction(120000, 1001))}
    for p in (REPO / "worker" / "scenes").glob("*.json"):
        load_scene(p)
    lab = load_scene(REPO / "worker" / "scenes" / "lab.json")
    assert lab.camera.fps == Fraction(120000, 1001) and (lab.camera.width, lab.camera.height) == (1920, 1080)
    assert len(lab.calibration.points) >= 8
    # the study's points are in our right-handed frame: Z mirrored, camera on the +Z side
    p2 = next(p for p in lab.calibration.points if p.name.startswith("P2"))
    assert p2.world[2] == pytest.approx(-1.955751)
    assert lab.camera.position_m[2] > 0


@pytest.mark.parametrize(("change", "needle"), [
    ({"camera.fps": "fast"}, "camera.fps"),
    ({"shots.0.push": "gentle"}, "shots[0].push"),
    ({"shots.0.speed_mps": -3}, "shots[0].speed_mps"),
    ({"camera.width": 641}, "even"),
    ({"camera.wobble": 1}, "camera.wobble"),
    ({"calibration.points": []}, "calibration.points"),
    ({"shots.0.release_position_m": [0, 1]}, "release_position_m"),
], ids=["fps", "push", "speed", "odd-width", "unknown-field", "no-points", "short-vector"])
def test_bad_scene_raises_scene_error_naming_the_field(change: dict, needle: str) -> None:
    with pytest.raises(SceneError) as exc:
        load_scene(variant(small_lab_scene(), **change))
    assert needle in str(exc.value)
    assert exc.value.code == "scene_invalid"


def test_bad_scene_file_exits_2_with_one_line(tmp_path: Path) -> None:
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(variant(small_lab_scene(), **{"shots.0.elevation_deg": "steep"})))
    proc = subprocess.run([sys.executable, "-m", "worker.cli", "synth", str(bad), str(tmp_path / "out")],
                          capture_output=True, text=True, cwd=REPO, timeout=120)
    assert proc.returncode == 2
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "shots[0].elevation_deg" in lines[0]
    (tmp_path / "broken.json").write_text("{not json")
    proc = subprocess.run([sys.executable, "-m", "worker.cli", "synth", str(tmp_path / "broken.json"),
                           str(tmp_path / "out")], capture_output=True, text=True, cwd=REPO, timeout=120)
    assert proc.returncode == 2 and "not valid JSON" in proc.stderr


def test_cli_renders_a_shipped_scene_by_name(tmp_path: Path) -> None:
    proc = subprocess.run([sys.executable, "-m", "worker.cli", "synth", "test_small", str(tmp_path), "--frames-only",
                           "--seed", "3", "--no-progress"], capture_output=True, text=True, cwd=REPO, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert "test_small" in proc.stdout
    assert (tmp_path / "truth.csv").exists() and (tmp_path / "frames").is_dir()
    assert not (tmp_path / "clip.mp4").exists()
    assert json.loads((tmp_path / "scene_truth.json").read_text())["seed"] == 3


def test_ball_drop_scene_for_synchronisation() -> None:
    """sync_drop: a ball let go from rest; the flight ends on the floor after about sqrt(2 h / g)."""
    sr = SceneRender(load_scene(variant(shipped("sync_drop"), **{"camera.width": 320, "camera.height": 180,
                                                                  "camera.intrinsics.fx": 171.7,
                                                                  "camera.intrinsics.fy": 171.7,
                                                                  "camera.intrinsics.cx": 159.5,
                                                                  "camera.intrinsics.cy": 89.5})))
    p = sr.paths[0]
    assert p.end_kind == "floor"
    drop = p.release_position_m[1] - sr.scene.physics.radius_m
    t_free = math.sqrt(2 * drop / 9.667)
    assert p.end_time_s - p.release_time_s == pytest.approx(t_free, rel=0.01)  # drag slows it a little
    assert p.end_time_s - p.release_time_s > t_free
    ts = np.linspace(p.release_time_s - 0.2, p.release_time_s, 50)
    assert np.allclose(p.position(ts), p.release_position_m, atol=1e-9)  # held still, then let go


@pytest.mark.parametrize("name", ["test_small", "test_small_court", "robust_no_ball", "robust_distractor",
                                  "robust_occluder", "robust_leaves_frame", "robust_second_ball",
                                  "robust_lighting"])
def test_small_shipped_scenes_render(name: str) -> None:
    """Every small shipped scene renders: frames differ over time where a ball or nuisance moves."""
    sr = SceneRender(load_scene(shipped(name)))
    assert (sr.cam.width, sr.cam.height) == (640, 360)
    first = sr.frame(0, noise=False).copy()
    mid = sr.frame(sr.n_frames // 2, noise=False)
    assert first.shape == (360, 640, 3) and first.dtype == np.uint8
    moving = bool(sr.paths) or sr.rolling is not None or sr.scene.extras.occluder is not None
    assert (not np.array_equal(first, mid)) == moving
    doc, dropped = sr.calibration_doc()
    assert len(doc["points"]) + len(dropped) == len(sr.scene.calibration.points)
    assert len(doc["points"]) >= 4


def test_plain_background_renders() -> None:
    sr = SceneRender(load_scene(variant(small_lab_scene(duration_s=1.2), background="plain")))
    img = sr.frame(54, noise=False)
    assert img.std() > 5  # floor, walls and the shooter: not a flat image
    assert sr.world.boxes == () and sr.paths[0].end_kind == "floor"


def test_wrist_truth_follows_the_ball_then_separates(small_clip: tuple[Path, dict, dict]) -> None:
    """wrist.csv: the hand is in contact with the ball until release, then the ball leaves it."""
    out, scene, _ = small_clip
    rows = np.loadtxt(out / "wrist.csv", delimiter=",", skiprows=1)
    assert (out / "wrist.csv").read_text().splitlines()[0] == "frame,time_s,x,y,z,u,v"
    sr = SceneRender(load_scene(scene))
    p = sr.paths[0]
    t = rows[:, 1]
    carry = (t > p.set_time_s) & (t <= p.release_time_s)
    gap = np.linalg.norm(rows[:, 2:5] - p.position(t), axis=1)
    contact = float(np.linalg.norm(p.hand_contact))
    assert np.allclose(gap[carry], contact, atol=1e-6)  # the wrist rides with the ball
    later = (t > p.release_time_s + 0.15) & (t < p.end_time_s)
    assert np.all(gap[later] > contact + 0.3)  # and the ball has left the hand
    uv = sr.cam.project(rows[:, 2:5])
    assert np.allclose(uv, rows[:, 5:7], atol=1e-3)
