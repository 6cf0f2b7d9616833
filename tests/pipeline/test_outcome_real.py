"""Make or miss on real rim clips (``../shared/real/rim-make-miss``, never committed), against their
author's labels (docs/outcome.md).

Which clips, by a rule fixed before looking at them: the first three makes and the first three
misses (by file name) of the held-out ``test`` split (IMG number a multiple of 3) whose camera is
fixed (``cam_drift_max_px`` <= 6). The decider gets 4 of these 6 right (both misses it gets wrong
are balls that drop just outside the ring, in front of the net and behind it, and are seen below the
ring inside its width: docs/outcome.md, "Where it fails"), so the test asserts that aggregate less a
margin of one clip, not each clip. The whole set is ``bench/rim_outcome.py``.

Slow (each clip is decoded: the engine's reader spends 0.1 s per frame on these Display-P3 phone
clips); skipped, with the reason, where the clips are not there.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
FOLDER = Path(os.environ["MONOSHOT_REAL_DIR"]) / "rim-make-miss" if os.environ.get("MONOSHOT_REAL_DIR") \
    else ROOT.parent / "shared" / "real" / "rim-make-miss"
LABELS = FOLDER / "labels.tsv"
#: measured on the six clips below (docs/outcome.md), and the margin the assertion allows
MEASURED_RIGHT, MARGIN = 4, 1

pytestmark = [
    pytest.mark.skipif(not LABELS.is_file(), reason=f"real rim clips not available: {LABELS} does not exist "
                       "(they are never committed; see docs/outcome.md)"),
    pytest.mark.slow, pytest.mark.timeout(300)]


def _chosen() -> list[tuple[str, str]]:
    """(file, label) of the first 3 makes and 3 misses of the fixed-camera test split."""
    lines = LABELS.read_text().splitlines()
    col = {n: i for i, n in enumerate(lines[0].split("\t"))}
    rows = [line.split("\t") for line in lines[1:] if line.strip()]
    out: list[tuple[str, str]] = []
    for label in ("make", "miss"):
        picked = []
        for f in sorted(rows, key=lambda r: r[col["file"]]):
            m = re.search(r"IMG_(\d+)", f[col["file"]])
            if (f[col["label"]] == label and m is not None and int(m.group(1)) % 3 == 0
                    and int(f[col["cam_drift_max_px"]].rstrip("px")) <= 6):
                picked.append((f[col["file"]], label))
        out += picked[:3]
    return out


def test_the_six_chosen_clips_are_decided_as_measured() -> None:
    from worker.pipeline.outcome import decide_clip

    chosen = _chosen()
    assert len(chosen) == 6
    results = []
    for file, label in chosen:
        res = decide_clip(FOLDER / file)
        assert res.rim is not None, f"{file}: no ring found"
        results.append((file, label, res.outcome.result, res.outcome.reason))
    right = sum(label == result for _, label, result, _ in results)
    decided = sum(result != "unknown" for _, _, result, _ in results)
    assert right >= MEASURED_RIGHT - MARGIN, results
    assert decided >= 5, results
    # the makes of this set are balls seen going down through the ring: all three found
    assert all(result == "make" for _, label, result, _ in results if label == "make"), results
