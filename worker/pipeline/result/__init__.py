"""The result document `monoshot.result/1`: its schema, the builder of each shot and the one reader.

- ``schema``: the document as ``TypedDict`` classes and the one ``SCHEMA`` string;
- ``read``: the one reader (``read_document``, ``read_shot``, ``shot_numbers``, ``require``,
  ``trajectory``) that the shots table, validation and the review page take their figures from;
- ``build``: the builder of each shot (its own module, not imported here).
"""

from worker.pipeline.result.read import (
    HEADLINE,
    ShotNumbers,
    Trajectory,
    read_document,
    read_shot,
    require,
    shot_numbers,
    trajectory,
)
from worker.pipeline.result.schema import SCHEMA, ResultDocument, ShotDocument

__all__ = [
    "HEADLINE",
    "SCHEMA",
    "ResultDocument",
    "ShotDocument",
    "ShotNumbers",
    "Trajectory",
    "read_document",
    "read_shot",
    "require",
    "shot_numbers",
    "trajectory",
]
