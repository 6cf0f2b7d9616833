"""Validation reports: the study's Table 1 beside ours (Markdown and plain text) and Bland-Altman PNGs.

Plots use matplotlib's object API on an Agg canvas (no pyplot, no global backend switch), so the
report can be written from the CLI, the worker or a test without a display.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from worker.validation.metrics import (
    METRIC_KEYS,
    METRIC_LABELS,
    PARAM_KEYS,
    STUDY_BLAND_ALTMAN,
    STUDY_N_SHOTS,
    STUDY_TABLE_1,
    bland_altman,
)

logger = logging.getLogger(__name__)

_PARAM_LABELS = {"speed_mps": "Speed (m/s)", "elevation_deg": "Elevation angle (deg)",
                 "azimuth_deg": "Azimuth angle (deg)"}
_DIGITS = {"tracked_pct": 2}


def _fmt(value: Any, key: str = "") -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "-"
    return f"{float(value):.{_DIGITS.get(key, 4)}f}"


def table_rows(validation: Mapping[str, Any]) -> list[tuple[str, list[str], list[str]]]:
    """(label, study [mean, sd, median, iqr], ours [...]) per metric, formatted."""
    rows = []
    metrics = validation.get("metrics", {})
    for k in METRIC_KEYS:
        study = STUDY_TABLE_1[k]
        ours = metrics.get(k) or {}
        rows.append((METRIC_LABELS[k], [_fmt(study[s], k) for s in ("mean", "sd", "median", "iqr")],
                     [_fmt(ours.get(s), k) for s in ("mean", "sd", "median", "iqr")]))
    return rows


def _counts_line(v: Mapping[str, Any]) -> str:
    truth_shots = int(v.get("truth_shots", 0))
    matched = int(v.get("matched", 0))
    recall = f"{100.0 * matched / truth_shots:.1f}%" if truth_shots else "-"
    return (f"truth shots {truth_shots}, matched {matched} (recall {recall}), "
            f"false shots {int(v.get('false_shots', 0))}")


def format_table(validation: Mapping[str, Any]) -> str:
    """A plain-text table: the study's Table 1 (N = 67) | ours, with counts and the GT delay."""
    head = f"{'metric':38s} {'study mean':>10s} {'sd':>8s} {'median':>8s} {'iqr':>8s} | " \
           f"{'ours mean':>10s} {'sd':>8s} {'median':>8s} {'iqr':>8s}"
    lines = [_counts_line(validation), head, "-" * len(head)]
    for label, st, ou in table_rows(validation):
        lines.append(f"{label:38s} {st[0]:>10s} {st[1]:>8s} {st[2]:>8s} {st[3]:>8s} | "
                     f"{ou[0]:>10s} {ou[1]:>8s} {ou[2]:>8s} {ou[3]:>8s}")
    ba = bland_altman(validation.get("shots", []))
    for k in PARAM_KEYS:
        b = ba.get(k) or {}
        s = STUDY_BLAND_ALTMAN[k]
        lines.append(f"Bland-Altman {k:25s} study bias {s['bias']:+.2f} [{s['loa_low']:+.2f}, "
                     f"{s['loa_high']:+.2f}] | ours bias {_fmt(b.get('bias'))} "
                     f"[{_fmt(b.get('loa_low'))}, {_fmt(b.get('loa_high'))}]")
    d = validation.get("gt_release_delay_s")
    if d:
        lines.append(f"GT release heuristic delay vs true release: mean {_fmt(d.get('mean'))} s, "
                     f"median {_fmt(d.get('median'))} s")
    return "\n".join(lines)


def plot_bland_altman(validation: Mapping[str, Any], outdir: str | Path) -> dict[str, Path]:
    """One Bland-Altman PNG per parameter (mono - GT against their mean), as the study's Figure 5.

    Returns:
        ``{param: path}`` for the PNGs written (a parameter without data still gets an empty plot).
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    out = Path(outdir)
    out.mkdir(parents=True, exist_ok=True)
    ba = bland_altman(validation.get("shots", []))
    paths: dict[str, Path] = {}
    for k in PARAM_KEYS:
        b = ba.get(k) or {}
        fig = Figure(figsize=(5.5, 4.0), dpi=110)
        FigureCanvasAgg(fig)
        ax = fig.add_subplot(1, 1, 1)
        means, diffs = b.get("mean") or [], b.get("diff") or []
        ax.scatter(means, diffs, s=18, color="#1f5fa8", alpha=0.8, label=f"shots (n={len(diffs)})")
        if b.get("bias") is not None:
            ax.axhline(b["bias"], color="red", linestyle="--", label=f"bias {b['bias']:+.4g}")
            if b.get("loa_low") is not None:
                ax.axhline(b["loa_low"], color="grey", linestyle=":", label=f"95% LoA {b['loa_low']:+.4g}")
                ax.axhline(b["loa_high"], color="grey", linestyle=":", label=f"{b['loa_high']:+.4g}")
        ax.axhline(0.0, color="black", linewidth=0.6)
        label = _PARAM_LABELS[k]
        ax.set_xlabel(f"mean of monocular and GT {label}")
        ax.set_ylabel(f"monocular - GT {label}")
        ax.set_title(f"Bland-Altman: {label}")
        ax.legend(fontsize=7, loc="best")
        fig.tight_layout()
        path = out / f"bland_altman_{k.split('_')[0]}.png"
        fig.savefig(path)
        paths[k] = path
    return paths


def write_report(validation: Mapping[str, Any], outdir: str | Path, title: str = "monoshot validation",
                 settings: Mapping[str, Any] | None = None) -> dict[str, Path]:
    """Write ``report.md`` (the study's Table 1 beside ours, agreement, per-shot details) and the PNGs.

    Args:
        validation: a ``validate``/``combine`` document.
        outdir: folder (created).
        title: the report's heading.
        settings: optional lines for a Settings section (truth file, offset, x_end, ...).

    Returns:
        ``{"report": path, "speed_mps": png, "elevation_deg": png, "azimuth_deg": png}``.
    """
    out = Path(outdir)
    out.mkdir(parents=True, exist_ok=True)
    pngs = plot_bland_altman(validation, out)
    md: list[str] = [f"# {title}", "", _counts_line(validation) + ".", ""]
    delay = validation.get("gt_release_delay_s")
    if delay:
        md += [f"GT release heuristic (Savitzky-Golay 25/2, +/-1 m/s^2 for 0.05 s) against the true release "
               f"of the truth's phase column: mean delay {_fmt(delay.get('mean'))} s, SD "
               f"{_fmt(delay.get('sd'))} s, median {_fmt(delay.get('median'))} s.", ""]
    md += ["| Metric | Study mean | Study SD | Study median | Study IQR | Ours mean | Ours SD | Ours median | Ours IQR |",
           "|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for label, st, ou in table_rows(validation):
        md.append(f"| {label} | " + " | ".join(st) + " | " + " | ".join(ou) + " |")
    md += ["", f"Study: Table 1 of the reference study, N = {STUDY_N_SHOTS} shots. Ours: N = "
           f"{validation.get('matched', 0)} matched shots.", "", "## Agreement (Bland-Altman, monocular - GT)", "",
           "| Parameter | Study bias | Study 95% LoA | Ours bias | Ours 95% LoA | n |", "|---|---:|---:|---:|---:|---:|"]
    ba = bland_altman(validation.get("shots", []))
    for k in PARAM_KEYS:
        s = STUDY_BLAND_ALTMAN[k]
        b = ba.get(k) or {}
        md.append(f"| {_PARAM_LABELS[k]} | {s['bias']:+.2f} | [{s['loa_low']:+.2f}, {s['loa_high']:+.2f}] | "
                  f"{_fmt(b.get('bias'))} | [{_fmt(b.get('loa_low'))}, {_fmt(b.get('loa_high'))}] | "
                  f"{b.get('n', 0)} |")
    md.append("")
    for k in PARAM_KEYS:
        md.append(f"![Bland-Altman {k}]({pngs[k].name})")
    md += ["", "## Shots", "",
           "| status | T_mono (s) | T_GT (s) | temporal (s) | P0 err (m) | offset (m) | RMSE (m) | max dev (m) | "
           "tracked (%) | d speed (m/s) | d elev (deg) | d azim (deg) |",
           "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for r in validation.get("shots", []):
        sg = r.get("signed") or {}
        md.append(f"| {r.get('status', 'matched')} | {_fmt(r.get('t_mono_s'))} | {_fmt(r.get('t_gt_s'))} | "
                  f"{_fmt(r.get('temporal_error_s'))} | {_fmt(r.get('release_position_error_m'))} | "
                  f"{_fmt(r.get('initial_offset_m'))} | {_fmt(r.get('rmse_m'))} | "
                  f"{_fmt(r.get('max_deviation_m'))} | {_fmt(r.get('tracked_pct'), 'tracked_pct')} | "
                  f"{_fmt(sg.get('speed_mps'))} | {_fmt(sg.get('elevation_deg'))} | {_fmt(sg.get('azimuth_deg'))} |")
    if settings:
        md += ["", "## Settings", ""]
        md += [f"- {k}: {v}" for k, v in settings.items()]
    md.append("")
    report = out / "report.md"
    report.write_text("\n".join(md), encoding="utf-8")
    logger.info("validation report written to %s", report)
    return {"report": report, **pngs}
