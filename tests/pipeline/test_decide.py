"""The shot decision (worker/pipeline/shots/decide.py): which fitted flights are shots."""

from __future__ import annotations

from typing import Any

import pytest

from worker.pipeline.shots import decide


def _shot(**kw: Any) -> dict[str, Any]:
    doc: dict[str, Any] = {"speed_mps": 7.0, "elevation_deg": 52.0, "apex_height_m": 4.0,
                           "fit": {"rmse_px": 0.8}}
    doc.update(kw)
    return doc


def test_a_free_throw_is_a_shot_with_or_without_a_rim() -> None:
    assert decide.plausible(_shot()) is None
    assert decide.plausible(_shot(), rim_height_m=3.05) is None


@pytest.mark.parametrize(("apex", "kept"), [(1.43, False), (2.21, False), (2.6, True), (3.62, True)],
                         ids=["toss", "bounce", "just-reaches", "shot"])
def test_a_flight_that_never_reaches_the_rim_is_not_a_shot(apex: float, kept: bool) -> None:
    # the real clips' tosses and floor bounces peak at 1.4-2.2 m, their shots at 3.6-5.0 m
    reason = decide.plausible(_shot(apex_height_m=apex, elevation_deg=70.0, speed_mps=4.5), rim_height_m=3.05)
    assert (reason is None) == kept
    if not kept:
        assert "below the rim" in reason and f"{apex:.2f} m" in reason


@pytest.mark.parametrize(("height", "kept"), [(0.26, False), (0.55, False), (0.9, True), (2.2, True)],
                         ids=["floor-bounce", "knee", "underhand", "jump-shot"])
def test_a_flight_that_leaves_the_floor_is_not_a_shot(height: float, kept: bool) -> None:
    # a real rebound bounced up from the ground (ncku_new frame 98) was fitted from 0.26 m, 7.9 m/s, 57 deg
    reason = decide.plausible(_shot(release={"height_m": height}), rim_height_m=3.05)
    assert (reason is None) == kept
    if not kept:
        assert "above the floor" in reason and f"{height:.2f} m" in reason
    # without a rim the floor is not known to be y = 0: not judged
    assert decide.plausible(_shot(release={"height_m": height})) is None


def test_without_a_rim_the_apex_is_not_judged() -> None:
    assert decide.plausible(_shot(apex_height_m=1.0)) is None


@pytest.mark.parametrize(("field", "value", "words"), [("speed_mps", 0.5, "implausible release speed"),
                                                       ("elevation_deg", -20.0, "falling"),
                                                       ("fit", {"rmse_px": 9.0}, "not ballistic")],
                         ids=["slow", "downward", "not-ballistic"])
def test_the_other_reasons_still_hold(field: str, value: Any, words: str) -> None:
    reason = decide.plausible(_shot(**{field: value}), rim_height_m=3.05)
    assert reason is not None and words in reason


_RIM = (0.0, 3.05, 0.0)


@pytest.mark.parametrize(("pos", "vel", "kept"), [
    ((0.6, 3.22, -0.44), (-2.19, 2.58, -0.53), False),  # a real rebound (ncku_new 1202): above the ring
    ((0.08, 3.42, -0.18), (0.86, 2.72, 2.18), False),   # a real one over the ring (ball.mp4 550)
    ((0.8, 2.9, 0.0), (1.5, 3.0, 0.0), False),          # off the board's foot, moving away
    ((0.7, 2.7, 0.0), (-2.5, 3.0, 0.0), True),       # a layup: next to the ring, moving at it
    ((4.2, 2.2, 0.3), (-5.0, 5.0, 0.0), True),       # a free throw
    ((0.5, 2.3, 0.0), (0.5, 4.0, 0.0), True),        # under the ring, 0.75 m below it
], ids=["rebound-above", "rebound-over", "board-foot", "layup", "free-throw", "under-the-ring"])
def test_a_flight_that_starts_at_the_ring_moving_off_it_is_not_a_shot(pos: tuple, vel: tuple, kept: bool) -> None:
    shot = _shot(release={"position_m": list(pos), "velocity_mps": list(vel), "height_m": pos[1]})
    reason = decide.starts_at_ring(shot, _RIM)
    assert (reason is None) == kept
    if not kept:
        assert "from the rim centre" in reason and "not a shot" in reason
    assert decide.starts_at_ring(shot, None) is None
