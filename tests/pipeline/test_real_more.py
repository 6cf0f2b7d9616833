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


@pytest.mark.parametrize("name", [EDIT_LIST, BOUNCES], ids=["toss-in-set-up", "floor-bounces"])
def test_no_false_shot(name: str) -> None:
    """A toss in the set-up and balls bounced high off the floor peak far below the rim: not shots."""
    doc = result(name)
    judged = _judged(name)
    false = [s["release"]["frame"] for s in doc["shots"] if not _in_a_judged_flight(s["release"]["frame"], judged)]
    assert not false, (false, doc["warnings"])
    assert any("below the rim" in w for w in doc["warnings"])
