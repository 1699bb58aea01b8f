"""Cells and text of the report's tables: percentages, best / second marks, log ratios, Markdown and CSV.

Kept apart from what the tables say (``report_tables``) so that every table of ``report.md`` and
every CSV file is formatted by the same few rules: a missing or non-finite figure is ``-`` in
Markdown and an empty cell in CSV, rates are percent with one decimal in Markdown and plain
fractions with six decimals in CSV, and a column's best value is **bold** and its second *italic*.
"""
from __future__ import annotations

import csv
import io
from typing import Any, Optional

import numpy as np

__all__ = ["percent", "rank_marks", "markdown_table", "score_columns", "log_factor", "csv_text"]


def percent(v: Optional[float]) -> str:
    """A rate in [0, 1] as percent with one decimal (``0.5`` -> ``50.0``); ``-`` for None or non-finite."""
    return "-" if v is None or not np.isfinite(v) else f"{100.0 * v:.1f}"


def rank_marks(values: list[Optional[float]]) -> list[str]:
    """'**' for the best and '*' for the second best of a column (ties share the mark)."""
    finite = sorted({round(v, 9) for v in values if v is not None}, reverse=True)
    marks = []
    for v in values:
        if v is None or len(finite) < 2:  # nothing to rank (one tracker, or all equal)
            marks.append("")
        elif round(v, 9) == finite[0]:
            marks.append("**")
        elif len(finite) > 1 and round(v, 9) == finite[1]:
            marks.append("*")
        else:
            marks.append("")
    return marks


def markdown_table(headers: list[str], rows: list[list[str]]) -> str:
    """A Markdown table of ``rows`` (already formatted cells) under ``headers``, ending in a newline."""
    lines = ["| " + " | ".join(headers) + " |", "|" + "|".join("---" for _ in headers) + "|"]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines) + "\n"


def score_columns(columns: list[list[Optional[float]]]) -> list[list[str]]:
    """Percent cells with best/second marks, column by column; returns rows."""
    cells = []
    for col in columns:
        marks = rank_marks(col)
        cells.append([f"{m}{percent(v)}{m}" if v is not None else "-" for v, m in zip(col, marks)])
    return [list(r) for r in zip(*cells)] if cells else []


def log_factor(v: Optional[float]) -> str:
    """A natural-log ratio and its factor, e.g. ``-0.693 (x0.50)``; ``-`` where there is none."""
    if v is None or not np.isfinite(v):
        return "-"
    return f"{v:.3f} (x{np.exp(v):.2f})"


def csv_text(headers: list[str], rows: list[list[Any]]) -> str:
    """CSV text of ``rows`` under ``headers``: floats with six decimals, None as an empty cell."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(headers)
    for r in rows:
        w.writerow(["" if v is None else (f"{v:.6f}" if isinstance(v, float) else v) for v in r])
    return buf.getvalue()
