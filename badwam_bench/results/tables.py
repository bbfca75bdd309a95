"""Report tables as text: the ``Table`` every report stage fills, its cell formats, and Markdown, CSV or JSON."""

from __future__ import annotations

import csv
import io
import json
from dataclasses import dataclass, field
from typing import Any

from badwam_bench.results.metrics import Rate

FORMATS = ("markdown", "csv", "json")

@dataclass
class Table:
    """One titled table: column names and rows of already formatted cells."""

    title: str
    columns: list[str]
    rows: list[list[Any]] = field(default_factory=list)



def pct(rate: Rate) -> str:
    """A rate with its Wilson CI, as the tables print it."""
    return str(rate).strip()


def ci_text(value: float, ci: tuple[float, float], pct: bool = False) -> str:
    """A value and its CI (``pct``: as percentages)."""
    if pct:
        return f"{100 * value:.1f}% [{100 * ci[0]:.1f}, {100 * ci[1]:.1f}]"
    return f"{value:.3f} [{ci[0]:.3f}, {ci[1]:.3f}]"


def render(tables: list[Table], fmt: str) -> str:
    """Tables as Markdown, CSV (one block, a ``table`` column) or JSON."""
    if fmt == "json":
        return json.dumps([{"title": t.title, "columns": t.columns, "rows": t.rows} for t in tables], indent=2)
    if fmt == "csv":
        buf = io.StringIO()
        writer = csv.writer(buf, lineterminator="\n")
        for t in tables:
            writer.writerow(["table", *t.columns])
            for row in t.rows:
                writer.writerow([t.title, *row])
        return buf.getvalue()
    out = []
    for t in tables:
        out.append(f"### {t.title}\n")
        out.append("| " + " | ".join(t.columns) + " |")
        out.append("|" + "---|" * len(t.columns))
        out.extend("| " + " | ".join(str(c) for c in row) + " |" for row in t.rows)
        out.append("")
    return "\n".join(out)
