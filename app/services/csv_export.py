"""The one CSV writer of the service: formula-safe cells, ``true``/``false`` booleans, empty ``None``.

The job's shots (``/api/jobs/{id}/shots.csv``, ``\\n`` line ends) and a session's shots
(``/ui-api/sessions/{key}.csv``, the csv module's default ``\\r\\n``) both go through it; each keeps
the line ends its clients have always received.
"""

from __future__ import annotations

import csv
import io
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

#: Spreadsheets execute cells starting with these (CSV injection): a clip or player name may.
FORMULA_PREFIXES = ("=", "+", "-", "@", "\t", "\r")


def cell(value: Any) -> Any:
    """One CSV cell: ``""`` for None, ``true``/``false``, text starting like a formula prefixed with ``'``."""
    if value is None:
        return ""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str) and value[:1] in FORMULA_PREFIXES:
        return "'" + value
    return value


def csv_text(columns: Sequence[str], rows: Iterable[Mapping[str, Any]], *, lineterminator: str = "\r\n") -> str:
    """A header of ``columns`` and one line per row (missing keys are empty cells)."""
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator=lineterminator)
    writer.writerow(columns)
    for row in rows:
        writer.writerow([cell(row.get(c)) for c in columns])
    return buf.getvalue()
