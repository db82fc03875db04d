"""Markdown reports and CSV tables of the demo and the experiments."""
from __future__ import annotations

import csv
import os
from pathlib import Path

__all__ = ["markdown_table", "write_csv", "Report", "RESULT_COLUMNS"]

#: The columns of a method-comparison table: (key, header, format).
RESULT_COLUMNS = [
    ("method", "method", "{}"),
    ("median_t_m", "median t (m)", "{:.3f}"),
    ("median_r_deg", "median r (°)", "{:.2f}"),
    ("mean_t_m", "mean t (m)", "{:.3f}"),
    ("mean_r_deg", "mean r (°)", "{:.2f}"),
    ("within_0.02m_2deg", "≤2cm,2°", "{:.1%}"),
    ("within_0.05m_5deg", "≤5cm,5°", "{:.1%}"),
    ("within_0.25m_2deg", "≤25cm,2°", "{:.1%}"),
    ("within_0.5m_5deg", "≤50cm,5°", "{:.1%}"),
    ("within_5m_10deg", "≤5m,10°", "{:.1%}"),
    ("storage_bytes", "storage (B)", "{:,.0f}"),
    ("query_us", "query (µs)", "{:.1f}"),
    ("train_s", "train (s)", "{:.2f}"),
]


def _cell(v, fmt):
    if v is None or (isinstance(v, float) and v != v):
        return "–"
    try:
        return fmt.format(v)
    except (ValueError, TypeError):
        return str(v)


def markdown_table(rows, columns=None) -> str:
    """A GitHub-flavoured markdown table of ``rows`` (dicts).  ``columns`` is a list of
    ``(key, header, format)``; default :data:`RESULT_COLUMNS` restricted to the keys the
    rows have.  A missing value prints as an en dash."""
    rows = list(rows)
    if columns is None:
        keys = set().union(*(r.keys() for r in rows)) if rows else set()
        columns = [c for c in RESULT_COLUMNS if c[0] in keys]
    head = "| " + " | ".join(h for _, h, _ in columns) + " |"
    rule = "|" + "|".join("---" if i == 0 else "---:" for i in range(len(columns))) + "|"
    body = ["| " + " | ".join(_cell(r.get(k), f) for k, _, f in columns) + " |" for r in rows]
    return "\n".join([head, rule, *body])


def write_csv(rows, path, columns=None) -> Path:
    """Rows (dicts) to CSV; ``columns`` fixes the order (default: keys in first-seen order)."""
    rows = list(rows)
    if columns is None:
        columns = []
        for r in rows:
            columns += [k for k in r if k not in columns]
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=columns, extrasaction="ignore")
        w.writeheader()
        w.writerows(rows)
    return path


class Report:
    """Sections of markdown, written once to ``report.md`` (images linked relative to it)."""

    def __init__(self, title: str):
        self.parts = [f"# {title}\n"]

    def heading(self, text: str, level: int = 2):
        self.parts.append(f"{'#' * level} {text}\n")

    def text(self, text: str):
        self.parts.append(text.rstrip() + "\n")

    def table(self, rows, columns=None):
        self.parts.append(markdown_table(rows, columns) + "\n")

    def image(self, path, caption: str, relative_to):
        rel = os.path.relpath(Path(path), Path(relative_to))
        self.parts.append(f"![{caption}]({Path(rel).as_posix()})\n")

    def markdown(self) -> str:
        return "\n".join(self.parts)

    def write(self, path) -> Path:
        """Write atomically (a temporary file renamed over ``path``)."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(path.name + ".tmp")
        tmp.write_text(self.markdown(), encoding="utf-8")
        os.replace(tmp, path)
        return path
