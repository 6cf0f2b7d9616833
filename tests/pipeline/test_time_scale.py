"""The clip's playback speed measured from its free flights (worker/pipeline/track/time_scale.py)."""

from __future__ import annotations

import math
from fractions import Fraction

import pytest

from tests.pipeline.detect_helpers import shot_states
from worker.pipeline.track import time_scale
from worker.pipeline.types import Observation, PipelineConfig, VideoInfo

W, H = 960, 540
R_PX = 10.0
G_PX = 9.67 * R_PX / 0.12  # the image gravity of a ball of R_PX at the speed of life


def _flights(fps: float, speed_up: float, n_flights: int = 3, frames: int = 40) -> list[Observation]:
    """Free flights as a clip played ``speed_up`` times faster than life would show them: image
    velocities x speed_up, acceleration x speed_up^2."""
    out: list[Observation] = []
    for k in range(n_flights):
        states = shot_states(frames, fps, width=W, height=H, release_frame=2, r=R_PX, vx_pps=300.0 * speed_up,
                             vy_pps=-520.0 * speed_up, g_pps2=G_PX * speed_up**2, u_release=100.0 + 40 * k,
                             v_release=400.0)
        base = k * 100
        out += [Observation(base + i, (base + i) / fps, s.u, s.v, s.r, track_id=k)
                for i, s in enumerate(states) if s is not None and 0 < s.v < H and 0 < s.u < W]
    return out


@pytest.mark.parametrize(("speed_up", "expected"), [(1.0, 1.0), (2.0, 2.0), (0.5, 0.5), (4.0, 4.0)],
                         ids=["real-time", "2x", "half-speed", "4x"])
def test_the_speed_up_is_measured_from_the_fall(speed_up: float, expected: float) -> None:
    fps = 60.0 if speed_up < 1 else 30.0
    ts = time_scale.estimate_time_scale(_flights(fps, speed_up), PipelineConfig(), fps)
    assert ts.factor == expected, ts
    assert ts.n_windows >= 6
    assert abs(ts.ratio - speed_up**2) < 0.1 * speed_up**2


def test_too_little_evidence_is_real_time() -> None:
    # one short flight: a handful of windows that say 4 g are not enough to re-time a clip
    obs = _flights(30.0, 2.0, n_flights=1, frames=12)
    ts = time_scale.estimate_time_scale(obs, PipelineConfig(), 30.0)
    assert 0 < ts.n_windows < time_scale.TimeScaleParams().min_windows
    assert ts.factor == 1.0 and not ts.corrected
    assert time_scale.estimate_time_scale([], PipelineConfig(), 30.0).factor == 1.0


def test_a_held_or_rolling_ball_is_no_evidence() -> None:
    # a ball carried smoothly (constant velocity) or at rest gives no falling window at all
    still = [Observation(i, i / 30.0, 300.0, 200.0, R_PX, track_id=0) for i in range(60)]
    rolling = [Observation(i, i / 30.0, 100.0 + 8.0 * i, 500.0, R_PX, track_id=1) for i in range(60)]
    assert time_scale.acceleration_ratios(still + rolling, PipelineConfig(), 30.0) == []


def test_rescaled_puts_the_clip_in_real_time_and_keeps_frame_numbers() -> None:
    info = VideoInfo(fps=Fraction(60), frame_count=120, width=W, height=H, duration_s=2.0)
    obs = [Observation(i, i / 60.0, 10.0, 10.0, R_PX) for i in range(5)]
    info2, obs2 = time_scale.rescaled(info, obs, 2.0)
    assert info2.fps == 30 and info2.time_scale == 2.0 and math.isclose(info2.duration_s, 4.0)
    assert [o.frame for o in obs2] == [o.frame for o in obs]
    assert all(math.isclose(b.time_s, 2.0 * a.time_s) for a, b in zip(obs, obs2, strict=True))
    assert all(math.isclose(o.time_s, o.frame / info2.fps_float) for o in obs2)
    assert time_scale.file_rate(info2) == 60


def test_the_warning_says_faster_or_slower() -> None:
    fast = time_scale.warning(2.0, measured=True)
    slow = time_scale.warning(0.25, measured=True)
    assert "2x faster than real time" in fast and "about 4 g" in fast
    assert "4x slower than real time (slow motion)" in slow and "faster" not in slow
    assert "as the option time_scale says" in time_scale.warning(0.5, measured=False)
