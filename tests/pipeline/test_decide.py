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


def test_without_a_rim_the_apex_is_not_judged() -> None:
    assert decide.plausible(_shot(apex_height_m=1.0)) is None


@pytest.mark.parametrize(("field", "value", "words"), [("speed_mps", 0.5, "implausible release speed"),
                                                       ("elevation_deg", -20.0, "falling"),
                                                       ("fit", {"rmse_px": 9.0}, "not ballistic")],
                         ids=["slow", "downward", "not-ballistic"])
def test_the_other_reasons_still_hold(field: str, value: Any, words: str) -> None:
    reason = decide.plausible(_shot(**{field: value}), rim_height_m=3.05)
    assert reason is not None and words in reason
