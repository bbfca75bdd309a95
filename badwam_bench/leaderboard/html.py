"""The leaderboard page (``leaderboard/index.html``): one self-contained file from a Jinja2 template, autoescaped.

The answer comes first (per model, one chart of every entry's robust success with CIs, then the
ranked table); the per-condition results, p-values, heat maps, ROC curves, rules and protocol fold
into ``<details>``. CSS and JS are package files inlined at render time; nothing loads from the
network, and the same submissions always give the same bytes.
"""

from __future__ import annotations

import json
import re
from functools import cache
from pathlib import Path
from typing import Any

from badwam_bench.leaderboard import markdown as mdr
from badwam_bench.leaderboard.protocol import SCHEMA_VERSION
from badwam_bench.leaderboard.ranking import RANKING_RULES, DetectorRow, Table, rank_detectors, rank_entries
from badwam_bench.leaderboard.validation import Submission

HERE = Path(__file__).resolve().parent
SERIES = (("query", "query track", "#0072b2"), ("white-box", "white-box track", "#d55e00"),
          ("overall", "overall", "#009e73"), ("clean", "clean", "#999999"))
"""Okabe-Ito colours (colour-blind safe), one per bar of an entry."""


@cache
def _environment() -> Any:
    import jinja2

    env = jinja2.Environment(loader=jinja2.FileSystemLoader(HERE / "templates"), autoescape=True,
                             undefined=jinja2.StrictUndefined, trim_blocks=True, lstrip_blocks=True, keep_trailing_newline=True)
    env.filters["pct"] = mdr.pct
    env.filters["p"] = mdr.p_text
    return env


def _slug(*parts: str) -> str:
    return "-".join(re.sub(r"[^a-z0-9]+", "-", p.lower()).strip("-") or "x" for p in parts)


def _f(x: float) -> str:
    return f"{x:.1f}"


def robust_chart(table: Table) -> dict[str, Any]:
    """Horizontal bars: for each entry (overall order) its robust success per track, the overall worst case and clean."""
    left, width, bar, gap = 190, 420, 9, 12
    group = bar * len(SERIES) + gap
    height = 30 + group * len(table.entries)
    x = lambda v: left + width * v  # noqa: E731
    groups = []
    for i, e in enumerate(table.entries):
        y0 = 24 + i * group
        bars = []
        for j, (key, name, color) in enumerate(SERIES):
            rec = {"value": e.clean["value"], "ci": e.clean["ci"]} if key == "clean" else vars(e.robust[key])
            y = y0 + j * bar
            bars.append({"x": left, "y": y, "w": _f(width * rec["value"]), "h": bar - 1, "color": color,
                         "lo": _f(x(rec["ci"][0])), "hi": _f(x(rec["ci"][1])), "mid": _f(y + (bar - 1) / 2),
                         "title": f"{e.label}, {name}: {mdr.pct_ci(rec['value'], rec['ci'])}"})
        rank = e.rank["overall"]
        groups.append({"label": f"#{rank} {e.label}", "y": _f(y0 + 2 * bar), "bars": bars, "masking": bool(e.masking)})
    ticks = [{"x": _f(x(t)), "text": f"{int(t * 100)}%"} for t in (0, 0.25, 0.5, 0.75, 1.0)]
    legend = [{"x": left + k * 110, "color": c, "text": n} for k, (_, n, c) in enumerate(SERIES)]
    return {"width": left + width + 20, "height": height + 24, "groups": groups, "ticks": ticks, "legend": legend,
            "axis_y": height, "legend_y": height + 18, "left": left, "title": f"Robust success per entry: {table.title}"}


def frontier_chart(tables: dict[str, Table]) -> dict[str, Any] | None:
    """Every defense as a point: clean success (x) against overall robust success (y), one colour per defended model,
    with both CIs as whiskers. A defense that holds sits up and to the right; the undefended model (``none``) is the
    reference point of its colour."""
    if not tables:
        return None
    size, pad, key_w = 300, 40, 170
    palette = ("#0072b2", "#d55e00", "#009e73", "#cc79a7", "#e69f00", "#56b4e9")
    x = lambda v: pad + size * v  # noqa: E731
    y = lambda v: pad + size * (1 - v)  # noqa: E731
    points, legend = [], []
    for k, (model, table) in enumerate(sorted(tables.items())):
        color = palette[k % len(palette)]
        legend.append({"x": 2 * pad + size, "y": pad + 14 * k + 10, "color": color, "text": f"defenses on {model}"})
        for e in table.entries:
            clean, robust = e.clean, e.robust["overall"]
            points.append({"cx": _f(x(clean["value"])), "cy": _f(y(robust.value)), "color": color,
                           "x_lo": _f(x(clean["ci"][0])), "x_hi": _f(x(clean["ci"][1])),
                           "y_lo": _f(y(robust.ci[0])), "y_hi": _f(y(robust.ci[1])), "hollow": e.label == "none",
                           "title": f"{e.label} on {model}: clean {mdr.pct_ci(clean['value'], clean['ci'])}, overall "
                                    f"robust {mdr.pct_ci(robust.value, robust.ci)}"})
    ticks = [{"at": _f(x(t)), "y_at": _f(y(t)), "text": f"{int(t * 100)}%"} for t in (0, 0.25, 0.5, 0.75, 1.0)]
    return {"size": size, "pad": pad, "w": 2 * pad + size + key_w, "h": 2 * pad + size + 10, "points": points,
            "legend": legend, "ticks": ticks, "bottom": pad + size,
            "title": "Every defense: overall robust success against clean success (95% CIs; hollow: undefended)"}


def heat_rows(table: Table) -> tuple[list[str], list[dict[str, Any]]]:
    """Per task: each entry's clean and overall robust success (share of the task's seeds)."""
    tasks = sorted({t for e in table.entries for t in e.clean["outcomes"]})
    rows = []
    for e in table.entries:
        robust = e.robust["overall"].outcomes
        cells = []
        for t in tasks:
            seeds = [ok for (task, _), ok in robust.items() if task == t]
            v = sum(seeds) / len(seeds) if seeds else 0.0
            cells.append({"value": v, "text": f"{100 * v:.0f}%", "color": f"hsl({120 * v:.0f}, 70%, {82 - 10 * abs(v - 0.5):.0f}%)",
                          "title": f"{e.label} on {t}: {sum(seeds)}/{len(seeds)} episodes robust"})
        rows.append({"label": e.label, "cells": cells})
    return tasks, rows


def roc_chart(row: DetectorRow) -> dict[str, Any]:
    size, pad = 200, 34
    curves = []
    palette = ("#0072b2", "#d55e00", "#009e73", "#cc79a7", "#e69f00", "#56b4e9", "#f0e442", "#000000")
    conds = sorted({c for c, lv in row.cells if lv == "replan"}, key=lambda c: (not c.evade, c))
    for k, c in enumerate(conds):
        r = row.cells[(c, "replan")]
        points = " ".join(f"{_f(pad + size * a)},{_f(pad + size * (1 - b))}" for a, b in zip(r["roc"]["fpr"], r["roc"]["tpr"]))
        curves.append({"points": points, "color": palette[k % len(palette)], "dash": "" if c.evade else "4 2",
                       "label": f"{c.label()}: AUROC {r['auroc']:.3f}", "y": size + 2 * pad + 12 + 14 * k})
    return {"size": size, "pad": pad, "w": size + 2 * pad + 150, "h": size + 2 * pad + 16 + 14 * len(conds),
            "fpr5": _f(pad + size * 0.05), "curves": curves,
            "title": f"ROC of {row.submission.name} on {row.model} (replan level); solid lines evade it"}


def _json_for_script(data: Any) -> str:
    text = json.dumps(data, sort_keys=True, ensure_ascii=True, allow_nan=False, separators=(",", ":"))
    return text.replace("<", "\\u003c").replace(">", "\\u003e").replace("&", "\\u0026")


def _rule_html(rule: str) -> Any:
    from markupsafe import Markup, escape

    text = str(escape(rule))
    text = re.sub(r"\*\*(.+?)\*\*", r"<strong>\1</strong>", text)
    text = re.sub(r"`([^`]+)`", r"<code>\1</code>", text)
    return Markup(re.sub(r"\*(.+?)\*", r"<em>\1</em>", text))


def render_html(subs: list[Submission]) -> str:
    from markupsafe import Markup

    defenses, models, detectors = rank_entries(subs, "defense"), rank_entries(subs, "model"), rank_detectors(subs)
    tables = []
    for key, table in [*defenses.items(), *models.items()]:
        tasks, heat = heat_rows(table)
        tables.append({"id": _slug("entries", key), "table": table, "chart": robust_chart(table),
                       "conditions": mdr.conditions(table), "tasks": tasks, "heat": heat,
                       "names": [e.label for e in table.entries],
                       "checked": [(e, mdr.published_white_box(e)) for e in table.entries if e.checks]})
    detector_tables = [{"id": _slug("detectors", model), "model": model, "rows": rows,
                        "rocs": [roc_chart(r) for r in rows]} for model, rows in detectors.items()]
    data = {"schema_version": SCHEMA_VERSION, "submissions": [s.data for s in sorted(subs, key=lambda s: (s.kind, s.name))]}
    page = _environment().get_template("page.html.j2").render(
        tables=tables, detectors=detector_tables, protocol=mdr.protocol_line(subs, markdown=False),
        holds=mdr.what_holds([*defenses.values(), *models.values()], detectors, markdown=False),
        frontier=frontier_chart(defenses),
        rules=[_rule_html(r) for r in RANKING_RULES], submissions=sorted(subs, key=lambda s: (s.kind, s.name)),
        series=SERIES, change=mdr.change_text, check_label=mdr.check_label, verdict=mdr.check_verdict,
        flags=mdr.flags_text, rec_ci=mdr.rec_ci, pct_ci=mdr.pct_ci,
        css=Markup((HERE / "static" / "leaderboard.css").read_text(encoding="utf-8")),
        js=Markup((HERE / "static" / "leaderboard.js").read_text(encoding="utf-8")),
        data=Markup(_json_for_script(data)))
    return page
