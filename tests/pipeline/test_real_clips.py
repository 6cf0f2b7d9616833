"""The engine on two real phone clips that nobody rendered (no truth, no calibration of their own).

The clips live in ``../shared/real`` next to the repository root and are never committed (other
people's footage). Without them every test here is skipped with that reason. The calibrations are
ours, made by hand from what the frames show (``bench/real_calibrations``, docs/real-footage.md).

What we know without truth, and assert as it is (the bounds are the facts, not tuned to pass):
each clip holds exactly one free throw; the indoor one is a make, so the reconstructed flight comes
down through the ring (ball centre within the inner radius, 0.2286 m, at the rim's height); free
throws leave the hand at about 6.5-7.5 m/s and 45-58 deg; judged by eye on the frames
(docs/real-footage.md), the ball leaves the fingertips between frames 3 and 4 indoors and between
96 and 97 outdoors, so the first free-flight frames are 4 and 97.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import pytest

from .real_helpers import CALIB, CLIPS, INDOOR, RELEASE_BY_EYE, SKIP_WITHOUT_CLIPS, result, the_shot

RIM_INNER_RADIUS_M = 0.4572 / 2

pytestmark = [SKIP_WITHOUT_CLIPS, pytest.mark.slow, pytest.mark.timeout(300)]


def _result(name: str) -> dict[str, Any]:
    """The ``monoshot.result/1`` document of ``monoshot analyze`` (default options) on one clip."""
    return result(name)


def _the_shot(name: str) -> dict[str, Any]:
    return the_shot(_result(name), name)


@pytest.mark.parametrize("name", CLIPS, ids=["indoor", "outdoor"])
def test_calibration_file_solves(name: str) -> None:
    from worker.pipeline.camera.calibration_file import load_calibration
    from worker.pipeline.camera.solve import solve_calibration

    ci = load_calibration(CALIB / (Path(name).stem + ".json"))
    report = solve_calibration(ci)
    # the camera films the shot from the shooter's left-hand side: Z < 0 in our frame (Z is the
    # shooter's right), and above the floor
    assert report.camera_position_m[2] < 0 and report.camera_position_m[1] > 0.3
    if name == INDOOR:
        # 18 lane points + the rim: a good calibration by the engine's own standard (3 px)
        assert report.rms_px < 3.0, report.rms_px


# The outdoor ball (dark against the sky) is lost in the shooter's hands and picked up only at frame
# 100, three frames after it left the hand (97): the release is bracketed by the held ball's last
# observations on the track that ended before (release.release_from_held_tail, docs/method.md).
@pytest.mark.parametrize("name", CLIPS, ids=["indoor", "outdoor"])
def test_exactly_one_shot(name: str) -> None:
    _the_shot(name)


def test_indoor_make_passes_through_the_ring() -> None:
    shot = _the_shot(INDOOR)
    rim = shot.get("rim")
    assert rim is not None, "the fitted flight does not come down through the rim plane"
    d = math.hypot(rim["depth_m"], rim["left_right_m"])
    assert d < RIM_INNER_RADIUS_M, (f"the make's flight crosses the rim plane {d:.3f} m from the rim centre "
                                    f"(depth {rim['depth_m']:+.3f}, left-right {rim['left_right_m']:+.3f})")


@pytest.mark.parametrize("name", CLIPS, ids=["indoor", "outdoor"])
def test_release_speed_and_angle_of_a_free_throw(name: str) -> None:
    shot = _the_shot(name)
    assert 6.5 <= shot["speed_mps"] <= 7.5, f"speed {shot['speed_mps']:.2f} m/s"
    assert 45.0 <= shot["elevation_deg"] <= 58.0, f"elevation {shot['elevation_deg']:.1f} deg"


@pytest.mark.parametrize("name", CLIPS, ids=["indoor", "outdoor"])
def test_release_frame_where_the_ball_leaves_the_fingers(name: str) -> None:
    shot = _the_shot(name)
    frame, tol = RELEASE_BY_EYE[name]
    assert abs(shot["release"]["frame"] - frame) <= tol, shot["release"]


def test_indoor_time_base_is_the_frame_spacing_not_the_average_rate() -> None:
    doc = _result(INDOOR)
    # the container says 64200/1067 = 60.17 on average; the frames sit 1/60 s apart
    assert doc["video"]["fps_fraction"] == "60/1"
