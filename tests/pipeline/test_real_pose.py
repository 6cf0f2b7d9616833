"""The full hybrid release (kinematic + wrist trigger + ReleaseRelationNet + the hand-reach bound) with
the offline BlazePose backend, end to end on the two real phone clips.

``analyze_video`` runs exactly as ``monoshot analyze --pose-model blazepose`` does. The clips live in
``../shared/real`` (never committed) and the pose model is installed by ``monoshot models install
--pose`` (``make test`` does it); without either every test here is skipped with that reason.

What is asserted (facts, not tuned to pass; docs/release-model.md):

- the release frame within the tolerance of the frame a person judged on the frames (the first
  frame with a visible gap between fingertips and ball: indoor 4, 2 frames at 60 fps; outdoor 97,
  1 frame at 30 fps: the same table as tests/pipeline/test_real_clips.py);
- the shooting wrist is tracked around the release, and it is within a hand's reach of the ball
  (3.25 ball radii from its centre: 1 radius plus a large adult hand of 1.72 radii, plus half a
  radius for pose and ball errors: ``release_net.HAND_REACH_R``, restated here)
  in the frame before the release and beyond it from the frame after the release on. The ball where
  the tracker has no observation (the indoor tracker picks the ball up as it leaves the hand) is a
  parabola through the flight's first observations, computed here independently of the engine;
- the cost of pose per shot is in the result document.

The shipped detector picks the outdoor ball (dark against the sky) up at frame 100, three frames
after the release; the hand-reach bound puts the release time half a frame before 97 all the same, and
the reported release frame is the first video frame at or after the release time, observed or not
(docs/result-format.md): the release frame and time must agree (asserted for both clips).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from .real_helpers import INDOOR, OUTDOOR, RELEASE_BY_EYE, ROOT, SKIP_WITHOUT_CLIPS, result, the_shot

MODEL = ROOT / "worker" / "models" / "pose_landmark_full.onnx"
HAND_REACH_R = 3.25

pytestmark = [
    SKIP_WITHOUT_CLIPS,
    pytest.mark.skipif(not MODEL.is_file(), reason=f"pose model not installed: {MODEL} is missing "
                       "(run 'monoshot models install --pose'; 'make test' does)"),
    pytest.mark.slow,
    pytest.mark.timeout(300),
]

BOTH = [pytest.param(INDOOR, id="indoor"), pytest.param(OUTDOOR, id="outdoor")]


def _result(name: str) -> dict[str, Any]:
    """``monoshot analyze --pose-model blazepose`` on one clip."""
    return result(name, pose_model="blazepose")



def _ball_at(shot: dict[str, Any], frames: list[int]) -> dict[int, tuple[float, float, float]]:
    """Ball centre and radius (pixels) per frame: the track (interpolated over bridged frames, radius
    the track's median where a sample has none), and before its first frame a parabola through its
    first six samples (free flight; the release is at most a few frames before the track)."""
    obs = sorted(shot["observations"], key=lambda o: o["frame"])
    r_med = float(np.median([o["radius_px"] for o in obs if o["radius_px"] is not None]))
    f = np.array([o["frame"] for o in obs], dtype=float)
    u = np.array([o["u"] for o in obs])
    v = np.array([o["v"] for o in obs])
    r = np.array([o["radius_px"] if o["radius_px"] is not None else r_med for o in obs])
    cu, cv = np.polyfit(f[:6], u[:6], 2), np.polyfit(f[:6], v[:6], 2)
    out = {}
    for t in frames:
        if f[0] <= t <= f[-1]:
            out[t] = (float(np.interp(t, f, u)), float(np.interp(t, f, v)), float(np.interp(t, f, r)))
        elif t < f[0]:
            out[t] = (float(np.polyval(cu, t)), float(np.polyval(cv, t)), float(r[0]))
    return out


def _check_release(shot: dict[str, Any], name: str) -> None:
    frame, tol = RELEASE_BY_EYE[name]
    rel = shot["release"]
    assert abs(rel["frame"] - frame) <= tol, f"{name}: release {rel} vs judged {frame} +- {tol}"
    # the release frame is the first frame at or after the release time, on the track's time base
    times = sorted((o["frame"], o["time_s"]) for o in shot["observations"])
    fps = (times[-1][0] - times[0][0]) / (times[-1][1] - times[0][1])
    at = times[0][0] + (rel["time_s"] - times[0][1]) * fps   # the release time in frames
    assert rel["frame"] - 1 < at + 1e-6 and at <= rel["frame"] + 1e-6, \
        f"{name}: release frame {rel['frame']} does not hold the release time ({at:.2f} frames)"
    assert shot.get("wrist"), f"{name}: no wrist track in the shot (pose found no wrist near the ball)"


def _check_wrist(shot: dict[str, Any], name: str) -> None:
    frame, _ = RELEASE_BY_EYE[name]
    wrist = {w["frame"]: (w["u"], w["v"]) for w in shot.get("wrist") or []}
    need = [frame - 2, frame - 1, frame, frame + 1, frame + 2]
    missing = [f for f in need if f not in wrist]
    assert not missing, f"{name}: the wrist track misses frames {missing} around the release"
    ball = _ball_at(shot, need)
    dist = {f: float(np.hypot(wrist[f][0] - ball[f][0], wrist[f][1] - ball[f][1]) / ball[f][2])
            for f in need if f in ball}
    assert frame - 1 in dist and frame + 1 in dist and frame + 2 in dist, (name, sorted(dist))
    # held in the frame before the release (fingertips on the ball), free from the frame after it
    assert dist[frame - 1] <= HAND_REACH_R, f"{name}: wrist-ball distances (ball radii) {dist}"
    assert dist[frame + 1] > HAND_REACH_R and dist[frame + 2] > dist[frame - 1], \
        f"{name}: wrist-ball distances (ball radii) {dist}"


@pytest.mark.parametrize("name", BOTH)
def test_hybrid_release_within_the_judged_tolerance(name: str) -> None:
    _check_release(the_shot(_result(name), name), name)


@pytest.mark.parametrize("name", BOTH)
def test_wrist_holds_the_ball_before_the_release_and_leaves_it_after(name: str) -> None:
    _check_wrist(the_shot(_result(name), name), name)


def test_pose_cost_per_shot_is_in_the_result() -> None:
    shot = the_shot(_result(INDOOR), INDOOR)
    cost = shot.get("pose")
    assert isinstance(cost, dict), f"no 'pose' entry in the shot: {sorted(shot)}"
    # pose runs on the frames around the release only: a few dozen, not the clip's 107
    assert 5 <= cost["frames"] <= 60, cost
    assert cost["pose_ms"] > 0.0 and cost["decode_ms"] > 0.0, cost
