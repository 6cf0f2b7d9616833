"""Validation against motion-capture truth: truth files, the study's metrics and the report.

Entry points: ``validate`` and ``sync_offset`` (``validate``), ``load_truth`` (``truth_io``),
``write_report`` (``report``). See docs/validation.md.
"""
