"""Calibration: parsing, solving, handedness, warnings, uncertainty, projection round trips.

Every case builds a known camera (rvec/tvec constructed here), projects known world points through
it with distortion, adds click noise from a seeded generator, and checks what the solver recovers.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from worker.pipeline import camera as C
from worker.pipeline.camera import lens_presets
from worker.pipeline.errors import CalibrationError, HandednessError
from worker.pipeline.types import CameraPose, Intrinsics

LENS = Intrinsics("pinhole", 1035.0, 1032.0, 962.0, 538.0, (-0.06, 0.03, 0.0008, -0.0005, -0.004), (1920, 1080))
# A true wide-angle fisheye (close to equidistant, about 125 deg across 1920 px, like an action
# camera's "Wide" mode). (Gyroflow's profiles of "Linear" modes have k1 near 1/3: the fisheye model
# fitted to an already rectilinear picture, too close to a pinhole to test distortion with.)
FISHEYE = Intrinsics("fisheye", 880.0, 881.5, 960.8, 542.6, (0.045, -0.012, 0.004, -0.0012), (1920, 1080))

# A lab like the study's, in our right-handed frame (X toward the board, Y up, Z toward the camera):
# floor tape corners, table-top corners, a pole, and marks on a wall and a stand, not coplanar.
LAB_POINTS = np.array([
    [0.0, 0.0, 0.0], [3.3, 0.0, 0.0], [0.0, 0.0, -2.0], [3.3, 0.0, -2.0], [1.65, 0.0, -1.0],
    [3.1, 1.55, -0.6], [3.1, 1.55, -1.4], [0.3, 1.8, -2.0], [2.0, 2.4, -2.1], [2.6, 1.0, 0.2],
])
# The study's Appendix C points (its frame: X toward the board, Y up, Z AWAY from the camera).
APPENDIX_C = np.array([
    [0.002955, 0.081709, 0.012093], [0.050017, 0.030884, 1.955751], [3.297116, 0.0, 0.046505],
    [3.110943, 1.562576, 0.639417], [3.140699, 1.546863, 1.433986], [0.0, 0.0, 1.0],
])


def look_at(position: np.ndarray, target: np.ndarray, intr: Intrinsics = LENS, roll_deg: float = 0.0
            ) -> CameraPose:
    """A camera at ``position`` looking at ``target`` with world Y up in the image (right-handed)."""
    position = np.asarray(position, dtype=np.float64)
    z = np.asarray(target, dtype=np.float64) - position
    z /= np.linalg.norm(z)
    x = np.cross(z, [0.0, 1.0, 0.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z])
    roll = cv2.Rodrigues(np.array([0.0, 0.0, math.radians(roll_deg)]))[0]
    R = roll @ R
    assert np.linalg.det(R) > 0.999
    return CameraPose(intr, cv2.Rodrigues(R)[0].ravel(), -R @ position)


LAB_CAMERA = look_at(np.array([1.6, 1.2, 3.6]), np.array([1.65, 0.9, -1.0]), roll_deg=1.5)


def calib_doc(world: np.ndarray, uv: np.ndarray, intr: Intrinsics = LENS, **extra: object) -> dict:
    intr_doc = {"model": intr.model, "fx": intr.fx, "fy": intr.fy, "cx": intr.cx, "cy": intr.cy,
                "dist": list(intr.dist)}
    doc = {"image_size": list(intr.image_size), "intrinsics": intr_doc,
           "points": [{"name": f"P{i}", "world": [float(v) for v in w], "image": [float(v) for v in u]}
                      for i, (w, u) in enumerate(zip(world, uv, strict=True))]}
    doc.update(extra)
    return doc


def clicks(pose: CameraPose, world: np.ndarray, sigma_px: float, rng: np.random.Generator) -> np.ndarray:
    return C.project_points(pose, world) + rng.normal(0.0, sigma_px, (len(world), 2))


def rotation_error_deg(a: CameraPose, b: CameraPose) -> float:
    return math.degrees(float(np.linalg.norm(cv2.Rodrigues(a.R @ b.R.T)[0])))


@pytest.mark.parametrize("seed", [0, 1, 2], ids=["seed0", "seed1", "seed2"])
def test_known_camera_recovered_from_ten_spread_points(seed: int) -> None:
    rng = np.random.default_rng(seed)
    uv = clicks(LAB_CAMERA, LAB_POINTS, 1.0, rng)
    assert np.all((uv > 0) & (uv < [1920, 1080])), "test geometry must keep points inside the image"
    report = C.solve_calibration(C.load_calibration(calib_doc(LAB_POINTS, uv)))
    pos_err = np.linalg.norm(report.camera_position_m - LAB_CAMERA.position_m)
    # docs/physics.md, P10: 10+ well-spread non-coplanar points at 1-3 px give 1-3.5 cm and 0.04-0.23 deg.
    assert pos_err < 0.04, pos_err
    assert rotation_error_deg(report.pose, LAB_CAMERA) < 0.2
    # 2-D noise of 1 px per axis: per-point error about sqrt(2 (1 - 6/20)) = 1.18 px RMS.
    assert 0.6 < report.rms_px < 1.7, report.rms_px
    assert all(report.inliers)
    assert report.warnings == ()
    assert len(report.point_errors_px) == len(LAB_POINTS)


def test_report_dict_has_service_fields() -> None:
    uv = clicks(LAB_CAMERA, LAB_POINTS, 1.0, np.random.default_rng(3))
    d = C.report_to_dict(C.solve_calibration(C.load_calibration(calib_doc(LAB_POINTS, uv))))
    assert set(d) >= {"reprojection_error_px", "points", "camera_position_m", "warnings"}
    assert [p["name"] for p in d["points"]] == [f"P{i}" for i in range(len(LAB_POINTS))]
    assert all(set(p) == {"name", "error_px", "inlier"} for p in d["points"])
    assert np.allclose(d["camera_position_m"], LAB_CAMERA.position_m, atol=0.05)
    json.dumps(d)  # JSON-ready


def test_outlier_rejected_by_ransac_and_named() -> None:
    rng = np.random.default_rng(4)
    uv = clicks(LAB_CAMERA, LAB_POINTS, 1.0, rng)
    uv[6] += [35.0, -20.0]  # one careless click
    report = C.solve_calibration(C.load_calibration(calib_doc(LAB_POINTS, uv)))
    assert report.inliers[6] is False and sum(report.inliers) == len(LAB_POINTS) - 1
    assert any("'P6'" in w and "outlier" in w for w in report.warnings)
    assert np.linalg.norm(report.camera_position_m - LAB_CAMERA.position_m) < 0.05
    assert report.rms_px < 2.0


def test_four_floor_points_solve_with_warnings() -> None:
    floor = LAB_POINTS[:4]
    cam = look_at(np.array([1.6, 1.6, 3.0]), np.array([1.65, 0.0, -1.0]))
    uv = clicks(cam, floor, 0.5, np.random.default_rng(5))
    report = C.solve_calibration(C.load_calibration(calib_doc(floor, uv)))
    assert np.linalg.norm(report.camera_position_m - cam.position_m) < 0.15
    # docs/physics.md, P10: only 4 floor points give 0.1 to 0.45 deg of rotation error at 1-3 px.
    assert rotation_error_deg(report.pose, cam) < 0.6
    text = " ".join(report.warnings)
    assert "only 4 calibration points" in text
    assert "one plane" in text


def test_three_points_refused() -> None:
    uv = C.project_points(LAB_CAMERA, LAB_POINTS[:3])
    with pytest.raises(CalibrationError, match="at least 4"):
        C.load_calibration(calib_doc(LAB_POINTS[:3], uv))


def test_collinear_points_refused_and_nearly_collinear_warned() -> None:
    line = np.array([[x, 0.0, 0.0] for x in (0.0, 0.8, 1.6, 2.4, 3.2, 4.0)])
    uv = C.project_points(LAB_CAMERA, line)
    with pytest.raises(CalibrationError, match="one line"):
        C.solve_calibration(C.load_calibration(calib_doc(line, uv)))
    near = line.copy()
    near[:, 2] = [0.0, 0.04, -0.04, 0.05, -0.03, 0.02]  # a strip 9 cm wide along 4 m
    near[:, 1] = [0.0, 0.03, 0.0, -0.02, 0.04, 0.0]
    uv = C.project_points(LAB_CAMERA, near) + np.random.default_rng(6).normal(0, 0.3, (len(near), 2))
    report = C.solve_calibration(C.load_calibration(calib_doc(near, uv)))
    assert any("nearly collinear" in w for w in report.warnings)


def test_study_appendix_c_frame_detected_as_left_handed() -> None:
    # The same physical scene in our right-handed frame is the study's with Z negated.
    physical = APPENDIX_C * [1.0, 1.0, -1.0]
    cam = look_at(np.array([1.6, 1.0, 3.2]), np.array([1.6, 0.8, -1.0]))
    uv = clicks(cam, physical, 1.0, np.random.default_rng(7))
    doc = calib_doc(APPENDIX_C, uv)
    with pytest.raises(HandednessError) as err:
        C.solve_calibration(C.load_calibration(doc))
    msg = str(err.value)
    assert "LEFT-handed" in msg and "Z" in msg and "handedness" in msg
    assert err.value.code == "calibration_left_handed"


def test_left_handedness_declared_is_accepted_and_reported_in_user_frame() -> None:
    physical = APPENDIX_C * [1.0, 1.0, -1.0]
    cam = look_at(np.array([1.6, 1.0, 3.2]), np.array([1.6, 0.8, -1.0]))
    uv = clicks(cam, physical, 1.0, np.random.default_rng(8))
    ci = C.load_calibration(calib_doc(APPENDIX_C, uv, handedness="left"))
    assert ci.handedness == "left"
    assert ci.points[1].world == tuple(APPENDIX_C[1])  # points stay in the user's frame
    report = C.solve_calibration(ci)
    # The internal pose is the right-handed one; the user sees the camera at negative Z.
    assert np.linalg.norm(report.pose.position_m - cam.position_m) < 0.12
    user_cam = C.report_to_dict(report)["camera_position_m"]
    assert user_cam[2] < -2.5 and abs(user_cam[2] + cam.position_m[2]) < 0.12
    assert report.handedness == "left" and report.rms_px < 2.0
    # Mirroring back: a user-frame point projects to its click through from_user_frame.
    uv_back = C.project_points(report.pose, C.from_user_frame(APPENDIX_C, "left"))
    assert np.sqrt(np.mean(np.sum((uv_back - uv) ** 2, axis=1))) < 2.0


def test_right_handed_points_declared_left_refused() -> None:
    uv = clicks(LAB_CAMERA, LAB_POINTS, 1.0, np.random.default_rng(9))
    with pytest.raises(HandednessError, match="right-handed"):
        C.solve_calibration(C.load_calibration(calib_doc(LAB_POINTS, uv, handedness="left")))


def test_floor_only_left_handed_set_detected() -> None:
    # Coplanar points fit a mirrored frame exactly (a camera under the floor); the up test decides.
    floor = LAB_POINTS[:5]
    cam = look_at(np.array([1.6, 1.6, 3.0]), np.array([1.65, 0.0, -1.0]))
    uv = clicks(cam, floor, 0.5, np.random.default_rng(10))
    with pytest.raises(HandednessError, match="Z"):
        C.solve_calibration(C.load_calibration(calib_doc(floor * [1, 1, -1], uv)))


def test_y_down_frame_refused() -> None:
    uv = clicks(LAB_CAMERA, LAB_POINTS, 1.0, np.random.default_rng(11))
    with pytest.raises(CalibrationError, match="Y must point up"):
        C.solve_calibration(C.load_calibration(calib_doc(LAB_POINTS * [1, -1, -1], uv)))


def test_gyroflow_profile_imported_and_scaled(tmp_path: Path) -> None:
    k4 = FISHEYE.scaled(3840, 2160)
    profile = {"name": "test", "calib_dimension": {"w": 3840, "h": 2160},
               "fisheye_params": {"RMS_error": 0.7, "camera_matrix": [[k4.fx, 0, 1921.9], [0, k4.fy, 1085.7], [0, 0, 1]],
                                  "distortion_coeffs": list(FISHEYE.dist), "radial_distortion_limit": None},
               "some_future_key": {"ignored": True}}
    (tmp_path / "lens.json").write_text(json.dumps(profile))
    intr = C.load_gyroflow_profile(tmp_path / "lens.json", video_size=(1920, 1080))
    assert intr.model == "fisheye" and intr.image_size == (1920, 1080)
    assert intr.fx == pytest.approx(k4.fx / 2) and intr.fy == pytest.approx(k4.fy / 2)
    assert intr.cx == pytest.approx((1921.9 + 0.5) / 2 - 0.5) and intr.cy == pytest.approx((1085.7 + 0.5) / 2 - 0.5)
    assert intr.dist == FISHEYE.dist
    # Referenced from a calibration file (relative path), points clicked on the 1080p video.
    cam = look_at(np.array([1.6, 1.2, 3.6]), np.array([1.65, 0.9, -1.0]), intr=intr)
    uv = clicks(cam, LAB_POINTS, 1.0, np.random.default_rng(12))
    doc = calib_doc(LAB_POINTS, uv)
    doc["intrinsics"] = {"gyroflow": "lens.json"}
    (tmp_path / "calib.json").write_text(json.dumps(doc))
    ci = C.load_calibration(tmp_path / "calib.json", video_size=(1920, 1080))
    assert ci.intrinsics == intr
    report = C.solve_calibration(ci)
    assert np.linalg.norm(report.camera_position_m - cam.position_m) < 0.05 and report.rms_px < 1.8
    # A 4:3 profile cannot be scaled onto 16:9 video.
    with pytest.raises(CalibrationError, match="aspect ratios differ"):
        C.load_gyroflow_profile(profile | {"calib_dimension": {"w": 4000, "h": 3000}}, video_size=(1920, 1080))
    with pytest.raises(CalibrationError, match="lens profile"):
        C.load_calibration(profile)
    with pytest.raises(CalibrationError, match="distortion_model"):
        C.load_gyroflow_profile(profile | {"distortion_model": "poly3"})


def test_fisheye_project_undistort_round_trip() -> None:
    rng = np.random.default_rng(13)
    # Directions up to 60 deg off axis (a wide lens), at 1 to 8 m.
    theta = rng.uniform(0, math.radians(60), 200)
    phi = rng.uniform(0, 2 * math.pi, 200)
    dirs = np.stack([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)], axis=1)
    pts = dirs * rng.uniform(1, 8, (200, 1))
    identity = CameraPose(FISHEYE, np.zeros(3), np.zeros(3))
    uv = C.project_points(identity, pts)
    xy = C.undistort_points(FISHEYE, uv)
    assert np.abs(xy - pts[:, :2] / pts[:, 2:]).max() < 1e-6
    # Distortion really acts: pinhole pixels differ by many pixels off axis.
    pinhole = Intrinsics("pinhole", FISHEYE.fx, FISHEYE.fy, FISHEYE.cx, FISHEYE.cy, (0, 0, 0, 0), FISHEYE.image_size)
    assert np.abs(C.project_points(CameraPose(pinhole, np.zeros(3), np.zeros(3)), pts) - uv).max() > 50


def test_pinhole_undistort_converges_at_corners() -> None:
    strong = Intrinsics("pinhole", 1000.0, 1000.0, 960.0, 540.0, (-0.3, 0.12, 0.001, 0.001, -0.02), (1920, 1080))
    identity = CameraPose(strong, np.zeros(3), np.zeros(3))
    xy = np.array([[x, y] for x in np.linspace(-0.85, 0.85, 9) for y in np.linspace(-0.5, 0.5, 7)])
    uv = C.project_points(identity, np.concatenate([xy, np.ones((len(xy), 1))], axis=1))
    assert np.abs(C.undistort_points(strong, uv) - xy).max() < 1e-7


def test_pixel_rays_are_unit_and_reproject_to_their_pixel() -> None:
    small = FISHEYE.scaled(192, 108)
    rays = C.pixel_rays(small, 192, 108)
    assert rays.shape == (108, 192, 3)
    assert np.allclose(np.linalg.norm(rays, axis=2), 1.0)
    assert not rays.flags.writeable
    sample = rays[[0, 50, 107], [0, 96, 191]]
    uv = C.project_points(CameraPose(small, np.zeros(3), np.zeros(3)), sample * 3.0)
    assert np.allclose(uv, [[0, 0], [96, 50], [191, 107]], atol=1e-5)
    assert C.pixel_rays(small, 192, 108) is rays  # cached


def test_video_size_mismatch_scales_or_refuses() -> None:
    lens4k = LENS.scaled(3840, 2160)
    cam4k = look_at(np.array([1.6, 1.2, 3.6]), np.array([1.65, 0.9, -1.0]), intr=lens4k)
    uv = clicks(cam4k, LAB_POINTS, 1.0, np.random.default_rng(14))
    doc = calib_doc(LAB_POINTS, uv, intr=lens4k)
    full = C.solve_calibration(C.load_calibration(doc))
    ci = C.load_calibration(doc, video_size=(1920, 1080))
    assert ci.image_size == (1920, 1080) and ci.intrinsics.image_size == (1920, 1080)
    assert ci.intrinsics.fx == pytest.approx(lens4k.fx / 2)
    assert ci.points[0].image[0] == pytest.approx((uv[0, 0] + 0.5) / 2 - 0.5)
    half = C.solve_calibration(ci)
    assert np.linalg.norm(half.camera_position_m - full.camera_position_m) < 1e-3
    assert half.rms_px == pytest.approx(full.rms_px / 2, rel=0.02)
    with pytest.raises(CalibrationError, match="aspect ratios differ"):
        C.load_calibration(doc, video_size=(1440, 1080))
    with pytest.raises(CalibrationError, match="aspect ratios differ"):
        C.load_calibration(doc, video_size=(2160, 3840))  # a rotated video


@pytest.mark.parametrize("mutate, message", [
    (lambda d: d["points"][2].update(world=[1.0, float("nan"), 0.0]), "finite"),
    (lambda d: d["points"][2].update(world=["1", 0, 0]), "must be a number"),
    (lambda d: d["points"][2].update(world=[1.0, 2.0]), "list of 3 numbers"),
    (lambda d: d["points"][2].update(image=[2500.0, 100.0]), "outside the 1920x1080 image"),
    (lambda d: d["points"][3].update(world=list(d["points"][1]["world"])), "same world position"),
    (lambda d: d["points"][3].update(image=list(d["points"][1]["image"])), "same pixel"),
    (lambda d: d["points"][0].pop("image"), "needs both"),
    (lambda d: d["intrinsics"].update(model="kannala"), "pinhole' or 'fisheye"),
    (lambda d: d["intrinsics"].update(dist=[0.1, 0.2, 0.3]), "4, 5 or 8"),
    (lambda d: d["intrinsics"].update(fx=True), "must be a number"),
    (lambda d: d.update(handedness="up"), "handedness"),
    (lambda d: d.update(points="many"), "list 'points'"),
    (lambda d: d.pop("intrinsics"), "needs 'intrinsics'"),
], ids=["nan", "string", "short", "outside", "dup-world", "dup-image", "missing-image", "model", "dist",
        "bool", "handedness", "points-type", "no-intrinsics"])
def test_malformed_files_refused_with_clear_message(mutate, message: str) -> None:
    doc = calib_doc(LAB_POINTS, C.project_points(LAB_CAMERA, LAB_POINTS))
    mutate(doc)
    with pytest.raises(CalibrationError, match=message):
        C.load_calibration(doc)


def test_load_from_path_text_and_unknown_keys(tmp_path: Path) -> None:
    doc = calib_doc(LAB_POINTS, C.project_points(LAB_CAMERA, LAB_POINTS), comment="made by hand", version=7)
    doc["points"][0]["note"] = "tape corner"
    path = tmp_path / "c.json"
    path.write_text(json.dumps(doc))
    a = C.load_calibration(path)
    assert C.load_calibration(str(path)) == a == C.load_calibration(json.dumps(doc))
    assert C.load_calibration(C.calibration_to_dict(a)) == a
    with pytest.raises(CalibrationError, match="not found"):
        C.load_calibration(tmp_path / "missing.json")
    (tmp_path / "bad.json").write_text("{ not json")
    with pytest.raises(CalibrationError, match="not valid JSON"):
        C.load_calibration(tmp_path / "bad.json")


def test_weak_geometry_warnings() -> None:
    rng = np.random.default_rng(15)
    # A tight cluster far from the camera: covers little of the image.
    cluster = LAB_POINTS * 0.15 + [1.5, 0.5, -1.5]
    uv = clicks(LAB_CAMERA, cluster, 0.3, rng)
    report = C.solve_calibration(C.load_calibration(calib_doc(cluster, uv)))
    assert any("cover only" in w for w in report.warnings)
    # Sloppy clicks everywhere: RMS above 3 px.
    uv = clicks(LAB_CAMERA, LAB_POINTS, 4.0, rng)
    report = C.solve_calibration(C.load_calibration(calib_doc(LAB_POINTS, uv), ), ransac_threshold_px=30.0)
    assert report.rms_px > 3.0 and any("above 3 px" in w for w in report.warnings)


def test_nonsense_correspondences_refused() -> None:
    rng = np.random.default_rng(16)
    uv = rng.uniform([100, 100], [1800, 1000], (len(LAB_POINTS), 2))
    with pytest.raises(CalibrationError, match="agree on one camera pose|fit no camera pose|in front"):
        C.solve_calibration(C.load_calibration(calib_doc(LAB_POINTS, uv)))
    # Four random clicks: no RANSAC, but the error is far beyond any real calibration.
    with pytest.raises(CalibrationError):
        C.solve_calibration(C.load_calibration(calib_doc(LAB_POINTS[[0, 3, 5, 8]], uv[:4])))


def test_pose_covariance_matches_monte_carlo_and_shrinks_with_noise() -> None:
    rng = np.random.default_rng(17)
    positions = {0.5: [], 2.0: []}
    predicted = {}
    for sigma in positions:
        for _ in range(120):
            uv = clicks(LAB_CAMERA, LAB_POINTS, sigma, rng)
            rep = C.solve_calibration(C.load_calibration(calib_doc(LAB_POINTS, uv)))
            positions[sigma].append(rep.camera_position_m)
        cov = rep.pose_covariance
        assert cov is not None and cov.shape == (6, 6)
        assert np.all(np.linalg.eigvalsh(cov) > 0)
        _, predicted[sigma] = C.pose_sigmas(rep.pose, cov)
    for sigma, pos in positions.items():
        empirical = np.std(np.array(pos), axis=0)
        ratio = predicted[sigma] / empirical
        assert np.all((ratio > 0.5) & (ratio < 2.0)), (sigma, predicted[sigma], empirical)
    assert np.all(predicted[0.5] < predicted[2.0] / 2.5)


def test_presets_load_and_scale() -> None:
    doc = calib_doc(LAB_POINTS, C.project_points(LAB_CAMERA, LAB_POINTS))
    doc["intrinsics"] = {"preset": "gopro-hero7-black-linear-1080p"}
    ci = C.load_calibration(doc)
    assert ci.intrinsics.model == "pinhole" and 1000 < ci.intrinsics.fx < 1060
    doc["intrinsics"] = {"preset": "GoPro_HERO7_Black_Linear_4K"}
    assert C.load_calibration(doc).intrinsics.fx == pytest.approx(ci.intrinsics.fx, rel=1e-3)  # scaled to 1080p
    doc["intrinsics"] = {"preset": "nokia"}
    with pytest.raises(CalibrationError, match="known presets"):
        C.load_calibration(doc)


def test_every_preset_states_its_focal_tolerance_and_description() -> None:
    """A preset added without a tolerance or description fails here, not in a user's job."""
    names = lens_presets.preset_names()
    assert names
    for name in names:
        assert name in lens_presets.FOCAL_SIGMA_REL, f"{name}: add its FOCAL_SIGMA_REL entry"
        assert 0.0 < lens_presets.FOCAL_SIGMA_REL[name] < 0.5, name
        assert lens_presets.focal_sigma_rel(name.upper().replace("-", "_")) == lens_presets.FOCAL_SIGMA_REL[name]
        assert lens_presets.DESCRIPTIONS.get(name), f"{name}: add its description"
    assert set(lens_presets.FOCAL_SIGMA_REL) == set(names)      # no tolerance for a preset that is gone
    assert lens_presets.DEFAULT_FOCAL_SIGMA_REL >= max(lens_presets.FOCAL_SIGMA_REL.values())
    with pytest.raises(CalibrationError, match="unknown lens preset"):
        lens_presets.focal_sigma_rel("no-such-camera")


def test_fisheye_solve_matches_pinhole_accuracy() -> None:
    cam = look_at(np.array([1.6, 1.2, 3.0]), np.array([1.65, 0.9, -1.0]), intr=FISHEYE)
    uv = clicks(cam, LAB_POINTS, 1.0, np.random.default_rng(18))
    report = C.solve_calibration(C.load_calibration(calib_doc(LAB_POINTS, uv, intr=FISHEYE)))
    assert np.linalg.norm(report.camera_position_m - cam.position_m) < 0.05
    assert rotation_error_deg(report.pose, cam) < 0.25
    assert report.pose_covariance is not None


@pytest.mark.parametrize("position, target", [
    ([1.6, 1.2, -5.6], [1.65, 0.9, -1.0]),   # filmed from the other side: the shot runs right to left
    ([1.6, 5.0, 2.5], [1.65, 0.6, -1.0]),    # high and steep (about 50 deg down), like a balcony
    ([-2.5, 1.5, 2.0], [2.0, 1.0, -1.0]),    # from behind the shooter, at an angle
], ids=["other-side", "steep", "behind-shooter"])
def test_right_handed_frames_from_any_side_accepted(position: list[float], target: list[float]) -> None:
    cam = look_at(np.array(position), np.array(target))
    for world in (LAB_POINTS, LAB_POINTS[:5]):  # spread points, and floor points only
        uv = clicks(cam, world, 0.7, np.random.default_rng(19))
        assert np.all((uv > 0) & (uv < [1920, 1080]))
        report = C.solve_calibration(C.load_calibration(calib_doc(world, uv)))
        assert np.linalg.norm(report.camera_position_m - cam.position_m) < 0.1


def test_covariance_is_in_rvec_tvec_order_and_orientation_sigma_reported() -> None:
    uv = clicks(LAB_CAMERA, LAB_POINTS, 1.0, np.random.default_rng(20))
    rep = C.solve_calibration(C.load_calibration(calib_doc(LAB_POINTS, uv)))
    d = C.report_to_dict(rep)
    assert 0.01 < d["rotation_sigma_deg"] < 0.5
    assert len(d["camera_position_sigma_m"]) == 3 and max(d["camera_position_sigma_m"]) < 0.05
    # Perturbing tvec by its sigma moves the reprojection by about the click noise: the covariance's
    # last three entries are the translation's.
    sig_t = np.sqrt(np.diag(rep.pose_covariance)[3:])
    moved = CameraPose(LENS, rep.pose.rvec, rep.pose.tvec + sig_t * [1, 0, 0])
    shift = np.abs(C.project_points(moved, LAB_POINTS) - C.project_points(rep.pose, LAB_POINTS)).mean()
    assert 0.05 < shift < 3.0


def test_focal_length_estimated_for_a_phone_without_profile() -> None:
    true_lens = Intrinsics("pinhole", 1442.0 * 1.08, 1442.0 * 1.08, 959.5, 539.5, (0.0,) * 5, (1920, 1080))
    cam = look_at(np.array([1.6, 1.3, 5.0]), np.array([1.65, 0.9, -1.0]), intr=true_lens)
    uv = clicks(cam, LAB_POINTS, 1.0, np.random.default_rng(21))
    doc = calib_doc(LAB_POINTS, uv)
    doc["intrinsics"] = {"preset": "phone-main-1080p"}  # 8 % short of the truth
    plain = C.solve_calibration(C.load_calibration(doc))
    doc["intrinsics"] = {"preset": "phone-main-1080p", "estimate_focal": True}
    ci = C.load_calibration(doc)
    assert ci.intrinsics.fx == pytest.approx(true_lens.fx, rel=0.02)
    assert ci.intrinsics.fy / ci.intrinsics.fx == pytest.approx(1.0)
    est = C.solve_calibration(ci)
    err_plain = np.linalg.norm(plain.camera_position_m - cam.position_m)
    err_est = np.linalg.norm(est.camera_position_m - cam.position_m)
    assert err_est < 0.08 and err_plain > 2 * err_est, (err_plain, err_est)
    assert est.rms_px < plain.rms_px
    # Floor points alone cannot tell focal length from distance.
    doc["points"] = doc["points"][:5]
    with pytest.raises(CalibrationError, match="not all in one plane"):
        C.load_calibration(doc)


@pytest.mark.parametrize(("size", "fx", "centre"), [
    ((960, 544), 721.0, (479.5, 271.5)),        # 16:9 padded to a macroblock multiple (real clip)
    ((640, 368), 1442.0 / 3, (319.5, 183.5)),   # the same at 640 wide (real clip)
    ((720, 1280), 1442.0 * 720 / 1080, (359.5, 639.5)),    # portrait: the sensor turned
    ((2160, 3840), 2884.0, (1079.5, 1919.5)),   # portrait 4K
], ids=["960x544", "640x368", "portrait", "portrait-4k"])
def test_a_phone_preset_fits_padded_and_portrait_frames(size: tuple[int, int], fx: float,
                                                        centre: tuple[float, float]) -> None:
    from worker.pipeline.camera import calibration_file as F

    doc = {"image_size": list(size), "intrinsics": {"preset": "phone-main-1080p"},
           "points": [{"name": f"p{i}", "world": [float(i % 3), 0.0, float(i // 3)],
                       "image": [50.0 + 40 * i, 60.0 + 25 * (i % 2)]} for i in range(5)]}
    intr = F.load_calibration(doc, video_size=size).intrinsics
    assert intr.image_size == size
    assert intr.fx == pytest.approx(fx) and intr.fy == pytest.approx(fx)
    assert (intr.cx, intr.cy) == pytest.approx(centre)


def test_a_phone_preset_is_still_refused_on_a_4_3_frame() -> None:
    from worker.pipeline.camera import intrinsics as I
    from worker.pipeline.camera import lens_presets

    with pytest.raises(CalibrationError, match="aspect ratios differ"):
        I.fit_preset(lens_presets.get_preset("phone-main-1080p"), 640, 480)
