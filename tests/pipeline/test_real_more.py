"""The engine on the other real phone clips (``../shared/real``, never committed), against what we
judged by eye (bench/real_judgements, docs/real-judgements): the traps that made it find nothing.

Slow (each clip is decoded and tracked); skipped, with the reason, where the clips are not there.
The full per-clip table is ``bench/real.py``.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from .real_helpers import REAL, ROOT, SKIP_WITHOUT_CLIPS, result

pytestmark = [SKIP_WITHOUT_CLIPS, pytest.mark.slow, pytest.mark.timeout(300)]

EDIT_LIST = "icarusoars__bball-shot-tracker__shooting7.mp4"
SPED_UP = "chonyy__AI-basketball-analysis__ncku_new.mp4"
BOUNCES = "chonyy__basketball-shot-detection__ball.mp4"
SKY = "chonyy__AI-basketball-analysis__three_score_two_miss.mp4"


def _judged(name: str) -> dict[str, Any]:
    return json.loads((ROOT / "bench" / "real_judgements" / (Path(name).stem + ".json")).read_text())


def _in_a_judged_flight(frame: int, judged: dict[str, Any], early: int = 15) -> bool:
    return any((s.get("release_frame") or s["first_flight_frame"]) - early <= frame <= s["last_flight_frame"]
               for s in judged["shots"])


def test_a_clip_with_an_edit_list_is_read_whole_and_its_make_found() -> None:
    """81 leading samples hidden by the edit list: 157 frames shown, not 238 (was refused as truncated)."""
    from worker.pipeline.video import decode as video

    clip = REAL / EDIT_LIST
    if not clip.is_file():
        pytest.skip(f"real clip {clip} is missing")
    assert video.probe(clip).frame_count == 157
    assert sum(1 for _ in video.iter_frames(clip)) == 157
    doc = result(EDIT_LIST)
    judged = _judged(EDIT_LIST)["shots"][0]
    assert len(doc["shots"]) == 1, doc["warnings"]
    # found within 2 frames of the judged release (the held ball is not tracked: kinematic:track-start)
    assert abs(doc["shots"][0]["release"]["frame"] - judged["release_frame"]) <= 2


def test_a_clip_played_twice_as_fast_as_life_is_measured_in_real_time() -> None:
    doc = result(SPED_UP)
    assert doc["video"]["time_scale"] == 2.0
    assert any("2x faster than real time" in w for w in doc["warnings"])
    judged = _judged(SPED_UP)
    assert doc["shots"], doc["warnings"]
    for shot in doc["shots"]:
        assert _in_a_judged_flight(shot["release"]["frame"], judged), shot["release"]
        # real-time figures: a mid-range shot, not the 12-15 m/s the clip's own time would say
        assert 4.0 < shot["speed_mps"] < 9.0


def _found(doc: dict[str, Any], judged: dict[str, Any]) -> dict[int, int]:
    """judged shot id -> engine release frame error, for the judged shots the engine found."""
    out: dict[int, int] = {}
    for shot in doc["shots"]:
        f = shot["release"]["frame"]
        for j in judged["shots"]:
            if (j.get("release_frame") or j["first_flight_frame"]) - 15 <= f <= j["last_flight_frame"]:
                out.setdefault(j["id"], f - (j.get("release_frame") or j["first_flight_frame"]))
    return out


def test_most_shots_of_a_practice_session_are_found_and_timed() -> None:
    """16 judged shots of 7-9 px balls, dull against the sky: the tracker scans the whole frame while
    it follows nothing in play and searches back from each new track (9 found, all within a frame,
    measured; 2 before)."""
    doc = result(SPED_UP)
    found = _found(doc, _judged(SPED_UP))
    assert len(found) >= 8, (found, doc["warnings"])
    assert sum(abs(e) <= 1 for e in found.values()) >= 7, found


def test_a_colourless_ball_against_the_sky_is_followed_back_to_its_release() -> None:
    """The first shot's ball is a dull disc on the sky, found by a full scan only near its apex; the
    search back from that track measures it down to the hand (judged release 14). Its release is
    put 4 frames late (the splitter's ballistic part starts at 18: the motion-blurred samples before
    it scatter by more than its tolerance); measured, not yet fixed."""
    doc = result(SKY)
    found = _found(doc, _judged(SKY))
    assert 1 in found and abs(found[1]) <= 4, (found, doc["warnings"])
    shot = next(s for s in doc["shots"] if abs(s["release"]["frame"] - 14) <= 4)
    assert min(o["frame"] for o in shot["observations"]) <= 14, "the track does not reach back to the release"


def test_balls_off_the_ring_are_not_shots() -> None:
    """Rebounds off the ring (fitted 0.1-0.75 m from the rim centre, above it) are not shots."""
    for name in (SPED_UP, BOUNCES):
        doc = result(name)
        judged = _judged(name)
        assert all(_in_a_judged_flight(s["release"]["frame"], judged) for s in doc["shots"]), doc["warnings"]
    assert any("from the rim centre" in w for w in result(SPED_UP)["warnings"])


@pytest.mark.parametrize("name", [EDIT_LIST, BOUNCES], ids=["toss-in-set-up", "floor-bounces"])
def test_no_false_shot(name: str) -> None:
    """A toss in the set-up and balls bounced high off the floor peak far below the rim: not shots."""
    doc = result(name)
    judged = _judged(name)
    false = [s["release"]["frame"] for s in doc["shots"] if not _in_a_judged_flight(s["release"]["frame"], judged)]
    assert not false, (false, doc["warnings"])
    if name == EDIT_LIST:
        # the toss is split as a flight and dropped by the apex rule (the floor bounces of BOUNCES
        # are no flights at all since the tracker follows the ball through them)
        assert any("below the rim" in w for w in doc["warnings"])
