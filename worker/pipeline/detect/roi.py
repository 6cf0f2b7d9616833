"""The search window of a detector call: ``roi=(x0, y0, x1, y1)`` pixels, x1/y1 exclusive."""

from __future__ import annotations

Roi = tuple[int, int, int, int]


def clip_roi(roi: Roi | None, width: int, height: int) -> Roi:
    """``roi`` rounded to whole pixels and clipped to the frame; the whole frame when None."""
    if roi is None:
        return 0, 0, width, height
    x0, y0, x1, y1 = (int(round(c)) for c in roi)
    return max(0, x0), max(0, y0), min(width, x1), min(height, y1)
