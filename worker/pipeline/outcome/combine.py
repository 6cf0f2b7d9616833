"""One outcome from the 3D flight's and the image's (docs/outcome.md, "Both").

The flight is sure where nothing is touched (a swish, an airball) and silent after a contact; the
image sees what happens after a contact but can be fooled by a ball that drops in front of the net.
So: where only one decides, it stands (the other's contact, when it names one, sets the kind); where
both decide and agree, the confidence adds up; where they disagree, the clearly surer one stands at
a lower confidence and otherwise the outcome is unknown.
"""

from __future__ import annotations

from worker.pipeline.outcome.model import Outcome, OutcomeKind, unknown

#: a disagreement is settled only when one side is surer by this much
_SURER_BY = 0.3


def _kind_with_contact(result: str, kind: OutcomeKind | None, contact: float) -> OutcomeKind | None:
    """The kind once the flight says which contact came first (1 ring, 2 board)."""
    if result == "make" and contact == 1.0 and kind in (None, "swish"):
        return "rim-in"
    if result == "make" and contact == 2.0 and kind in (None, "swish", "rim-in"):
        return "board-in"
    if result == "miss" and contact == 1.0 and kind in (None, "airball"):
        return "rim-out"
    if result == "miss" and contact == 2.0 and kind in (None, "airball", "rim-out"):
        return "board-out"
    return kind


def combine(image: Outcome | None, flight: Outcome | None) -> Outcome:
    """The shot's outcome from the image decider's and the flight decider's (either may be None)."""
    if image is None and flight is None:
        return unknown("neither the flight nor the video was available", "none")
    if image is None:
        assert flight is not None
        return flight
    if flight is None:
        return image
    frames = tuple(sorted(set(image.frames) | set(flight.frames)))
    ev = {**{f"flight_{k}": v for k, v in (flight.evidence or {}).items()},
          **{f"image_{k}": v for k, v in (image.evidence or {}).items()}}
    contact = float((flight.evidence or {}).get("contact", 0.0))
    if image.result == "unknown" and flight.result == "unknown":
        return unknown(f"{flight.reason}; and {image.reason}", "flight+image", frames, ev)
    if image.result == "unknown":
        return Outcome(flight.result, flight.kind, flight.confidence, flight.frames, "flight+image",
                       f"{flight.reason} (the video cannot tell: {image.reason})", ev)
    if flight.result == "unknown":
        return Outcome(image.result, _kind_with_contact(image.result, image.kind, contact), image.confidence,
                       frames, "flight+image", f"{image.reason} ({flight.reason})", ev)
    if image.result == flight.result:
        conf = 1.0 - (1.0 - image.confidence) * (1.0 - flight.confidence)
        kind = image.kind if image.kind not in (None, "swish", "airball") else flight.kind
        return Outcome(image.result, kind, min(0.99, conf), frames, "flight+image",
                       f"the flight and the video agree: {image.reason}", ev)
    surer, other = (image, flight) if image.confidence >= flight.confidence else (flight, image)
    if surer.confidence - other.confidence >= _SURER_BY:
        return Outcome(surer.result, surer.kind, surer.confidence - other.confidence, frames, "flight+image",
                       f"{surer.reason} (against: {other.reason})", ev)
    return unknown(f"the flight and the video disagree: {flight.reason}; but {image.reason}", "flight+image",
                   frames, ev)
