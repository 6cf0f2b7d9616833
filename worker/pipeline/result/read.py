"""The one reader of the result document ``monoshot.result/1`` (pure: standard library and numpy).

Three places read the engine's document, and all of them take its figures from here:
``worker.results.shot_rows`` (rows of the ``shots`` table), ``worker.validation.validate.parse_result``
(the detected shots compared with the truth) and ``web.pages._shot_view`` (the review page).

- :func:`read_document`: the document as a whole (an object, its ``schema``, a ``shots`` list).
- :func:`read_shot`: one shot's shape, checked strictly (every number it has is a finite number).
- :func:`shot_numbers`: one shot's headline figures as a :class:`ShotNumbers` record, each a finite
  float or ``None``; :func:`require` says which of them a reader cannot do without.
- :func:`trajectory`: one shot's fitted flight as arrays.

Every problem is a :class:`~worker.pipeline.errors.ResultError` whose message names the key, e.g.
``shots[2].release.time_s is missing``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, cast

import numpy as np

from worker.pipeline.errors import ResultError
from worker.pipeline.result.schema import SCHEMA, SCHEMA_FAMILY, ResultDocument, ShotDocument

Vec3 = tuple[float, float, float]


# --------------------------------------------------------------------------------------------------
# values


def finite(value: Any) -> float | None:
    """A finite float, else None (missing, null, a bool, NaN, inf or not a number all give None)."""
    if value is None or isinstance(value, bool):
        return None
    try:
        f = float(value)
    except (TypeError, ValueError):
        return None
    return f if math.isfinite(f) else None


def _vec3(value: Any) -> Vec3 | None:
    """Three finite numbers ``[x, y, z]`` as a tuple, else None."""
    if not isinstance(value, list | tuple | np.ndarray) or len(value) != 3:
        return None
    xyz = [finite(c) for c in value]
    if any(c is None for c in xyz):
        return None
    return cast(Vec3, tuple(xyz))


def _sigmas3(value: Any) -> tuple[float | None, float | None, float | None] | None:
    """Three 1-sigmas ``[sx, sy, sz]`` (each a finite float or None), else None."""
    if not isinstance(value, list | tuple | np.ndarray) or len(value) != 3:
        return None
    return finite(value[0]), finite(value[1]), finite(value[2])


def _mapping(value: Any) -> Mapping[str, Any]:
    return value if isinstance(value, Mapping) else {}


def _strict_number(value: Any, where: str, required: bool = False) -> float | None:
    if value is None:
        if required:
            raise ResultError(f"{where} is missing")
        return None
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(float(value)):
        raise ResultError(f"{where} must be a finite number, got {value!r}")
    return float(value)


def _strict_vec3(value: Any, where: str, required: bool = False) -> None:
    if value is None:
        if required:
            raise ResultError(f"{where} is missing")
        return
    if _vec3(value) is None:
        raise ResultError(f"{where} must be 3 finite numbers, got {value!r}")


# --------------------------------------------------------------------------------------------------
# the document and its shots


def read_document(doc: Any, *, any_version: bool = False) -> ResultDocument:
    """The document, checked at its own level: an object with the schema and a ``shots`` list.

    Args:
        doc: the parsed JSON.
        any_version: accept any ``monoshot.result/*`` schema and a document without one (files a
            person hands to validation); the default accepts exactly ``monoshot.result/1``.

    Raises:
        ResultError: not an object, another schema, or no ``shots`` list. The shots themselves are
            checked by :func:`read_shot` or :func:`shot_numbers`.
    """
    if not isinstance(doc, Mapping):
        raise ResultError("not a JSON object")
    schema = doc.get("schema")
    if any_version:
        if schema is not None and not str(schema).startswith(SCHEMA_FAMILY):
            raise ResultError(f"schema {schema!r} is not a monoshot result ({SCHEMA})")
    elif schema != SCHEMA:
        raise ResultError(f"schema {schema!r} is not {SCHEMA}")
    if not isinstance(doc.get("shots"), list):
        raise ResultError("no 'shots' list (is this a monoshot analyze result?)")
    return cast(ResultDocument, doc)


def read_shot(shot: Any, index: int = 0) -> ShotDocument:
    """One shot, checked strictly: a ``release`` with its ``time_s``, and every figure it has finite.

    Checked: ``release.time_s`` (required), ``release.position_m`` / ``velocity_mps`` (3 finite
    numbers when present), each ``trajectory`` sample (an object with ``time_s`` and ``position_m``),
    ``speed_mps``, ``elevation_deg``, ``azimuth_deg`` (finite when present).

    Raises:
        ResultError: the first problem, named by its key (``shots[3].release.time_s is missing``).
    """
    where = f"shots[{index}]"
    if not isinstance(shot, Mapping) or not isinstance(shot.get("release"), Mapping):
        raise ResultError(f"{where} has no 'release' object")
    rel = shot["release"]
    _strict_number(rel.get("time_s"), f"{where}.release.time_s", required=True)
    _strict_vec3(rel.get("position_m"), f"{where}.release.position_m")
    _strict_vec3(rel.get("velocity_mps"), f"{where}.release.velocity_mps")
    traj = shot.get("trajectory") or []
    if not isinstance(traj, list):
        raise ResultError(f"{where}.trajectory must be a list")
    for q, sample in enumerate(traj):
        if not isinstance(sample, Mapping):
            raise ResultError(f"{where}.trajectory[{q}] is not an object")
        _strict_number(sample.get("time_s"), f"{where}.trajectory[{q}].time_s", required=True)
        _strict_vec3(sample.get("position_m"), f"{where}.trajectory[{q}].position_m", required=True)
    for key in ("speed_mps", "elevation_deg", "azimuth_deg"):
        _strict_number(shot.get(key), f"{where}.{key}")
    return cast(ShotDocument, shot)


# --------------------------------------------------------------------------------------------------
# the headline figures


@dataclass(frozen=True)
class ShotNumbers:
    """A shot's headline figures: each a finite number, or None where the document has none.

    Lengths in metres (world frame, Y up), speeds m/s, angles degrees, times seconds on the video's
    time base, ``rmse_px`` pixels; ``*_sigma_*`` are the 1-sigmas of ``uncertainty``.
    """

    index: int
    release_frame: int | None
    release_time_s: float | None
    release_position_m: Vec3 | None
    release_velocity_mps: Vec3 | None
    #: the release position's Y (the world frame is Y up)
    release_height_m: float | None
    release_confidence: float | None
    release_method: str | None
    speed_mps: float | None
    elevation_deg: float | None
    azimuth_deg: float | None
    speed_sigma_mps: float | None
    elevation_sigma_deg: float | None
    azimuth_sigma_deg: float | None
    position_sigma_m: tuple[float | None, float | None, float | None] | None
    #: at the rim-plane crossing (``rim.entry_angle_deg``), else the shot's own key, else None
    entry_angle_deg: float | None
    #: the shot's ``apex_height_m``, else ``apex.position_m`` Y, else the trajectory's highest Y
    apex_height_m: float | None
    rmse_px: float | None
    #: ``fit.method`` ("" when the document has none)
    fit_method: str


#: The document key of each figure of :class:`ShotNumbers` (for messages).
FIELD_KEYS: dict[str, str] = {
    "release_frame": "release.frame", "release_time_s": "release.time_s",
    "release_position_m": "release.position_m", "release_velocity_mps": "release.velocity_mps",
    "release_height_m": "release.position_m", "release_confidence": "release.confidence",
    "release_method": "release.method", "speed_mps": "speed_mps", "elevation_deg": "elevation_deg",
    "azimuth_deg": "azimuth_deg", "speed_sigma_mps": "uncertainty.speed_mps",
    "elevation_sigma_deg": "uncertainty.elevation_deg", "azimuth_sigma_deg": "uncertainty.azimuth_deg",
    "position_sigma_m": "uncertainty.position_m", "entry_angle_deg": "rim.entry_angle_deg",
    "apex_height_m": "apex_height_m", "rmse_px": "fit.rmse_px", "fit_method": "fit.method",
}

#: What a row of the shots table cannot do without.
HEADLINE: tuple[str, ...] = ("release_position_m", "release_time_s", "speed_mps", "elevation_deg", "azimuth_deg")


def _entry_angle_deg(shot: Mapping[str, Any]) -> float | None:
    rim = shot.get("rim")
    if isinstance(rim, Mapping) and rim.get("entry_angle_deg") is not None:
        return finite(rim.get("entry_angle_deg"))
    return finite(shot.get("entry_angle_deg"))


def _apex_height_m(shot: Mapping[str, Any]) -> float | None:
    own = finite(shot.get("apex_height_m"))
    if own is not None:
        return own
    apex = shot.get("apex")
    if isinstance(apex, Mapping):
        pos = apex.get("position_m")
        if isinstance(pos, list | tuple) and len(pos) == 3:
            return finite(pos[1])
    ys = [finite(p["position_m"][1]) for p in shot.get("trajectory") or []
          if isinstance(p, Mapping) and isinstance(p.get("position_m"), list | tuple) and len(p["position_m"]) == 3]
    known = [y for y in ys if y is not None]
    return max(known) if known else None


def shot_numbers(shot: Any, index: int = 0) -> ShotNumbers:
    """The headline figures of one shot; a figure the document lacks (or has as NaN) is None.

    Args:
        shot: one entry of the document's ``shots``.
        index: its position in ``shots`` (for :attr:`ShotNumbers.index` and messages).

    Raises:
        ResultError: the shot is not an object (use :func:`require` for the figures a reader needs).
    """
    if not isinstance(shot, Mapping):
        raise ResultError(f"shots[{index}] is not an object")
    rel = _mapping(shot.get("release"))
    unc = _mapping(shot.get("uncertainty"))
    fit = _mapping(shot.get("fit"))
    frame = rel.get("frame")
    pos = _vec3(rel.get("position_m"))
    method = rel.get("method")
    return ShotNumbers(
        index=index,
        release_frame=int(frame) if isinstance(frame, int | float) and not isinstance(frame, bool) else None,
        release_time_s=finite(rel.get("time_s")),
        release_position_m=pos,
        release_velocity_mps=_vec3(rel.get("velocity_mps")),
        release_height_m=pos[1] if pos is not None else None,
        release_confidence=finite(rel.get("confidence")),
        release_method=method if isinstance(method, str) else None,
        speed_mps=finite(shot.get("speed_mps")),
        elevation_deg=finite(shot.get("elevation_deg")),
        azimuth_deg=finite(shot.get("azimuth_deg")),
        speed_sigma_mps=finite(unc.get("speed_mps")),
        elevation_sigma_deg=finite(unc.get("elevation_deg")),
        azimuth_sigma_deg=finite(unc.get("azimuth_deg")),
        position_sigma_m=_sigmas3(unc.get("position_m")),
        entry_angle_deg=_entry_angle_deg(shot),
        apex_height_m=_apex_height_m(shot),
        rmse_px=finite(fit.get("rmse_px")),
        fit_method=str(fit.get("method") or ""),
    )


def require(numbers: ShotNumbers, *fields: str) -> ShotNumbers:
    """``numbers`` when none of ``fields`` (names of :class:`ShotNumbers`) is None.

    Raises:
        ResultError: for the first that is, e.g. ``shots[1].speed_mps is missing or not a finite number``.
    """
    for name in fields:
        if getattr(numbers, name) is None:
            where = f"shots[{numbers.index}].{FIELD_KEYS.get(name, name)}"
            if name in ("release_position_m", "release_velocity_mps"):
                raise ResultError(f"{where} must be [x, y, z]: 3 finite numbers")
            raise ResultError(f"{where} is missing or not a finite number")
    return numbers


# --------------------------------------------------------------------------------------------------
# the fitted flight


@dataclass(frozen=True)
class Trajectory:
    """A shot's ``trajectory`` as arrays, in the document's order.

    Attributes:
        frames: each sample's video frame (None where a sample has none).
        time_s: (n,) seconds (NaN where a sample has no finite time).
        position_m: (n, 3) metres.
    """

    frames: tuple[int | None, ...]
    time_s: np.ndarray
    position_m: np.ndarray


def trajectory(shot: Any, index: int = 0) -> Trajectory:
    """The fitted flight of one shot (an empty one when the shot has no ``trajectory``).

    Raises:
        ResultError: ``trajectory`` is not a list, or a sample is not an object with a 3-vector ``position_m``.
    """
    where = f"shots[{index}].trajectory"
    traj = shot.get("trajectory") if isinstance(shot, Mapping) else None
    traj = traj or []
    if not isinstance(traj, list):
        raise ResultError(f"{where} must be a list")
    frames: list[int | None] = []
    times: list[float] = []
    points: list[Vec3] = []
    for q, sample in enumerate(traj):
        if not isinstance(sample, Mapping):
            raise ResultError(f"{where}[{q}] is not an object")
        p = _vec3(sample.get("position_m"))
        if p is None:
            raise ResultError(f"{where}[{q}].position_m must be 3 finite numbers, got {sample.get('position_m')!r}")
        f = sample.get("frame")
        frames.append(int(f) if isinstance(f, int) and not isinstance(f, bool) else None)
        t = finite(sample.get("time_s"))
        times.append(math.nan if t is None else t)
        points.append(p)
    return Trajectory(frames=tuple(frames), time_s=np.asarray(times, dtype=np.float64),
                      position_m=np.asarray(points, dtype=np.float64).reshape(-1, 3))
