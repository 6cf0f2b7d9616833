"""Turn the engine's ``monoshot.result/1`` document into rows for the ``shots`` table.

The worker calls :func:`shot_rows` after the engine's child process returned its document and hands
the rows to :func:`app.queue.complete`, which writes them in the same transaction as the job's
``succeeded`` state. ``app`` never imports ``worker`` (docs/architecture.md, rule 2), so the conversion lives here.

The figures come from the one reader, :mod:`worker.pipeline.result.read` (the release height is the
release position's Y coordinate: the world frame is right-handed, metres, Y up, docs/coordinates.md).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from worker.pipeline.errors import ResultError
from worker.pipeline.result.read import HEADLINE, read_document, require, shot_numbers
from worker.pipeline.result.schema import SCHEMA

RESULT_SCHEMA = SCHEMA


class ResultFormatError(ValueError):
    """The engine returned a document that is not a ``monoshot.result/1`` document."""


def shot_rows(doc: Mapping[str, Any], *, job_id: str, video_id: str, calibration_id: str) -> list[dict[str, Any]]:
    """Rows for the ``shots`` table, one per shot of the document, in the document's order.

    Args:
        doc: the engine's ``monoshot.result/1`` document.
        job_id, video_id, calibration_id: the job the document belongs to.

    Returns:
        A list of dicts keyed by ``shots`` column names (``index`` is the shot's position in the
        document, ``version`` 1: a coach's refit later creates version 2 with ``parent_id``).
        Lengths in metres, speeds in m/s, angles in degrees, ``rmse_px`` in pixels.

    Raises:
        ResultFormatError: the document has the wrong schema or a shot lacks a headline number.
    """
    try:
        shots = read_document(doc)["shots"]
        numbers = [require(shot_numbers(shot, i), *HEADLINE) for i, shot in enumerate(shots)]
    except ResultError as exc:
        raise ResultFormatError(str(exc)) from exc
    rows: list[dict[str, Any]] = []
    for n in numbers:
        assert n.release_position_m is not None  # required above
        x, y, z = n.release_position_m
        rows.append({
            "job_id": job_id,
            "video_id": video_id,
            "calibration_id": calibration_id,
            "index": n.index,
            "version": 1,
            "parent_id": None,
            "release_frame": n.release_frame,
            "release_time_s": n.release_time_s,
            "release_x_m": x,
            "release_y_m": y,
            "release_z_m": z,
            "release_height_m": n.release_height_m,
            "speed_mps": n.speed_mps,
            "elevation_deg": n.elevation_deg,
            "azimuth_deg": n.azimuth_deg,
            "speed_unc_mps": n.speed_sigma_mps,
            "elevation_unc_deg": n.elevation_sigma_deg,
            "azimuth_unc_deg": n.azimuth_sigma_deg,
            "entry_angle_deg": n.entry_angle_deg,
            "apex_height_m": n.apex_height_m,
            "rmse_px": n.rmse_px,
            "method": n.fit_method,
            "excluded": False,
        })
    return rows
