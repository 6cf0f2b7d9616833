"""Job options / CLI flags -> a frozen ``PipelineConfig``: the one place their rules live.

The service validates a submission with ``config_from_options`` before anything is stored (a bad
option is a 422 at submit time, not a failed job later), the worker builds the job's config with
it, and ``monoshot analyze`` its flags. The allowed keys and value types are those of
``PipelineConfig`` and ``PhysicsParams`` (read from the dataclasses, never listed twice); a bad one
raises ``OptionError`` with a one-line message naming it and what is allowed. Every number also has
an allowed range (``RANGES``, keyed by the option's name, one entry per numeric field: a test fails
when a field is added without one). ``null`` means "the default" at both levels: a top-level key or a
``physics`` key whose value is ``null`` is skipped. Pure: no I/O.
"""

from __future__ import annotations

import functools
import math
import types as pytypes
import typing
from collections.abc import Mapping
from dataclasses import dataclass, fields, replace
from typing import Any, Literal

from worker.pipeline.errors import PipelineError
from worker.pipeline.types import PhysicsParams, PipelineConfig


class OptionError(PipelineError):
    """A job option the engine does not know or cannot use (``bad_option``).

    Attributes:
        option: the offending key, dotted for physics (``physics.cd``); None when the whole
            combination is wrong (the onnx detector without a model).
        known: the keys allowed where the bad one was given.
    """

    code = "bad_option"

    def __init__(self, message: str, *, option: str | None = None, known: list[str] | None = None) -> None:
        super().__init__(message)
        self.option = option
        self.known = list(known or [])


@dataclass(frozen=True)
class Range:
    """The values a numeric option may take: ``lo``/``hi`` (None: unbounded), open or closed ends."""

    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    hi_open: bool = False
    unit: str = ""

    def problem(self, value: float) -> str | None:
        """Why ``value`` is outside the range (``must be greater than 0 and at most 1 (m)``); None if inside."""
        below = self.lo is not None and (value <= self.lo if self.lo_open else value < self.lo)
        above = self.hi is not None and (value >= self.hi if self.hi_open else value > self.hi)
        if not (below or above):
            return None
        parts = []
        if self.lo is not None:
            parts.append(f"{'greater than' if self.lo_open else 'at least'} {self.lo:g}")
        if self.hi is not None:
            parts.append(f"{'less than' if self.hi_open else 'at most'} {self.hi:g}")
        unit = f" ({self.unit})" if self.unit else ""
        return "must be " + " and ".join(parts) + unit


#: The allowed range of every numeric option, keyed as the option is named (``physics.`` prefix for
#: PhysicsParams). From what each field means (worker/pipeline/types.py, docs/physics.md); generous enough
#: for any real ball, camera and atmosphere, tight enough that a typo or a sign slip is refused at
#: submit instead of failing late or silently finding no shot.
RANGES: dict[str, Range] = {
    "ball_class": Range(0, None, unit="a class id of the model"),
    "conf_threshold": Range(0, 1, lo_open=True, unit="a detector score"),
    "nms_iou": Range(0, 1, lo_open=True, unit="an overlap ratio"),
    "fixed_depth_m": Range(0, 100, lo_open=True, unit="metres from the camera"),
    "max_bridge_frames": Range(0, 1000, unit="frames"),
    "min_flight_frames": Range(3, 100_000, unit="frames; a fit needs 3"),
    "ball_diameter_m": Range(0, 1, lo_open=True, unit="metres"),
    "rolling_shutter_readout_s": Range(0, 0.1, hi_open=True, unit="seconds"),
    "time_scale": Range(0.01, 100, unit="real seconds per second of the clip; 2: it plays twice as fast as life"),
    "physics.mass_kg": Range(0, 10, lo_open=True, unit="kg"),
    "physics.radius_m": Range(0, 0.5, lo_open=True, unit="metres"),
    "physics.cd": Range(0, 2, unit="drag coefficient"),
    "physics.rho_kgm3": Range(0, 5, unit="kg/m^3; air is about 1.2"),
    "physics.g_mps2": Range(0, 30, lo_open=True, unit="m/s^2"),
    "physics.lift_per_speed": Range(-1, 1, unit="1/m"),
}


def known_options() -> list[str]:
    """Top-level option names (``physics`` included: an object of ``physics_options()``)."""
    return sorted(f.name for f in fields(PipelineConfig))


def physics_options() -> list[str]:
    return sorted(f.name for f in fields(PhysicsParams))


@functools.cache
def _hints(cls: type) -> dict[str, Any]:
    # Resolving the string annotations is slow (~0.2 ms); a batch of 5000 items checks each once.
    return typing.get_type_hints(cls)


def _choices(values: tuple[Any, ...]) -> str:
    shown = [repr(v) for v in values]
    return shown[0] if len(shown) == 1 else ", ".join(shown[:-1]) + " or " + shown[-1]


def _type_problem(value: Any, hint: Any) -> str | None:
    """Why ``value`` (decoded JSON) does not fit the annotation ``hint``; None when it does."""
    origin = typing.get_origin(hint)
    if origin is Literal:
        allowed = typing.get_args(hint)
        return None if value in allowed and not isinstance(value, bool) else f"must be {_choices(allowed)}"
    if origin in (typing.Union, pytypes.UnionType):
        args = typing.get_args(hint)
        if value is None and type(None) in args:
            return None
        inner = [a for a in args if a is not type(None)]
        problems = [_type_problem(value, a) for a in inner]
        if any(p is None for p in problems):
            return None
        first = problems[0] or "has the wrong type"
        return first + (" or null" if type(None) in args else "")
    if hint is bool:
        return None if isinstance(value, bool) else "must be true or false"
    if hint is int:
        return None if isinstance(value, int) and not isinstance(value, bool) else "must be an integer"
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            return "must be a number"
        return None if math.isfinite(value) else "must be a finite number"
    if hint is str:
        return None if isinstance(value, str) else "must be a string"
    return None


def _shown(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 40 else text[:37] + "..."


def _check_type(label: str, value: Any, hint: Any, known: set[str]) -> None:
    problem = _type_problem(value, hint)
    if problem is None and label in RANGES and isinstance(value, (int, float)) and not isinstance(value, bool):
        problem = RANGES[label].problem(value)
    if problem is not None:
        raise OptionError(f"option '{label}' {problem}, not {_shown(value)}", option=label, known=sorted(known))


def config_from_options(options: Mapping[str, Any] | None) -> PipelineConfig:
    """Build a frozen PipelineConfig from job options / CLI flags.

    Unknown keys raise a PipelineError so a typo in a batch submission is not silently ignored;
    keys starting with ``_`` are reserved for the service (fault injection) and skipped here.
    Values are checked against the field types of ``PipelineConfig`` / ``PhysicsParams`` and numbers
    against ``RANGES``. A ``null`` value (top level or in ``physics``) is skipped: the default stays.

    Args:
        options: e.g. ``{"method": "fixed-depth", "ball_model": "m.onnx", "physics": {"cd": 0.5}}``.

    Raises:
        OptionError: an unknown key, a value of the wrong type or outside a fixed set of choices,
            or an inconsistent combination (one line, naming the option).
    """
    if options is not None and not isinstance(options, Mapping):
        raise OptionError("options must be an object such as {\"method\": \"fixed-depth\"}")
    options = dict(options or {})
    names = {f.name for f in fields(PipelineConfig)}
    physics_names = {f.name for f in fields(PhysicsParams)}
    hints = _hints(PipelineConfig)
    physics_hints = _hints(PhysicsParams)
    kwargs: dict[str, Any] = {}
    physics_kwargs: dict[str, Any] = {}
    for key, value in options.items():
        if not isinstance(key, str):
            raise OptionError(f"option names must be strings, not {_shown(key)}")
        if key.startswith("_") or value is None:
            continue
        if key == "physics":
            if not isinstance(value, Mapping):
                raise OptionError("option 'physics' must be an object such as {\"cd\": 0.54}", option="physics",
                                  known=sorted(physics_names))
            for pk, pv in value.items():
                if not isinstance(pk, str):
                    raise OptionError(f"physics option names must be strings, not {_shown(pk)}")
                if pk not in physics_names:
                    raise OptionError(f"unknown physics option '{pk}'; known: {', '.join(sorted(physics_names))}",
                                      option=f"physics.{pk}", known=sorted(physics_names))
                if pv is None:
                    continue  # as at the top level: null keeps the default
                _check_type(f"physics.{pk}", pv, physics_hints[pk], physics_names)
                physics_kwargs[pk] = pv
            continue
        if key not in names:
            raise OptionError(f"unknown option '{key}'; known: {', '.join(sorted(names - {'physics'}))}",
                              option=key, known=sorted(names))
        _check_type(key, value, hints[key], names)
        kwargs[key] = value
    if kwargs.get("method", "reprojection") not in ("reprojection", "fixed-depth"):
        raise OptionError("option 'method' must be 'reprojection' or 'fixed-depth'", option="method")
    if kwargs.get("ball_model") and "detector" not in kwargs:
        kwargs["detector"] = "onnx"
    if kwargs.get("detector", "classic") not in ("classic", "onnx"):
        raise OptionError("option 'detector' must be 'classic' or 'onnx'", option="detector")
    if kwargs.get("detector") == "onnx" and not kwargs.get("ball_model"):
        raise OptionError("the onnx detector needs 'ball_model': the path of a YOLO detection export",
                          option="ball_model")
    config = PipelineConfig(**kwargs)
    if physics_kwargs:
        config = replace(config, physics=replace(config.physics, **physics_kwargs))
        if config.physics.g_eff <= 0:
            raise OptionError(f"options 'physics' give no net gravity (buoyancy outweighs the ball: effective g "
                              f"{config.physics.g_eff:.3g} m/s^2); check mass_kg, radius_m and rho_kgm3",
                              option="physics", known=sorted(physics_names))
    return config
