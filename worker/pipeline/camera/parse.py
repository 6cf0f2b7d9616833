"""Reading a calibration's JSON: the source (path, text or dict) and its checked fields.

Every failure is a ``CalibrationError`` whose message says what is wrong and how to fix it.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from worker.pipeline.errors import CalibrationError


def fail(msg: str) -> CalibrationError:
    """The error to raise for a calibration the engine refuses (``msg`` says what to fix)."""
    return CalibrationError(msg)


def parse_number(value: Any, what: str) -> float:
    """``value`` as a finite float (a bool or a string is refused); ``what`` names the field."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise fail(f"{what} must be a number, got {type(value).__name__} {value!r}")
    out = float(value)
    if not math.isfinite(out):
        raise fail(f"{what} must be a finite number, got {value!r}")
    return out


def parse_vector(value: Any, n: int, what: str) -> tuple[float, ...]:
    """``value`` as a list of exactly ``n`` finite numbers."""
    if not isinstance(value, (list, tuple)) or len(value) != n:
        raise fail(f"{what} must be a list of {n} numbers, got {value!r}")
    return tuple(parse_number(v, f"{what}[{i}]") for i, v in enumerate(value))


def parse_size(value: Any, what: str) -> tuple[int, int]:
    """``value`` ([w, h] or {w, h}) as two positive whole numbers of pixels."""
    if isinstance(value, Mapping) and "w" in value and "h" in value:
        value = [value["w"], value["h"]]
    w, h = parse_vector(value, 2, what)
    if w != int(w) or h != int(h) or w < 1 or h < 1:
        raise fail(f"{what} must be two positive whole numbers [width, height] in pixels, got {value!r}")
    return int(w), int(h)


def read_source(src: str | Path | Mapping[str, Any]) -> tuple[dict[str, Any], Path | None]:
    """The JSON object and the directory relative paths inside it refer to."""
    if isinstance(src, Mapping):
        return dict(src), None
    if isinstance(src, str) and src.lstrip().startswith("{"):
        text, base = src, None
    else:
        path = Path(src)
        try:
            text = path.read_text(encoding="utf-8")
        except FileNotFoundError:
            raise fail(f"calibration file not found: {path}") from None
        except (OSError, UnicodeDecodeError) as exc:
            raise fail(f"cannot read calibration file {path}: {exc}") from None
        base = path.parent
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as exc:
        raise fail(f"calibration is not valid JSON: {exc.msg} at line {exc.lineno} column {exc.colno}") \
            from None
    if not isinstance(doc, dict):
        raise fail("calibration must be a JSON object with image_size, intrinsics and points")
    return doc, base
