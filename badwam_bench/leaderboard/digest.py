"""The board's findings as named blocks that the project's README and docs embed between markers.

A number written by hand into a doc drifts from the board the day a submission changes. A doc instead holds
``<!-- board:NAME -->`` ... ``<!-- /board:NAME -->``; ``python benchmarks/refresh_docs.py`` fills each block from the
committed submissions, and the docs test fails while any block differs from what the submissions give.
"""

from __future__ import annotations

import re
from pathlib import Path

from badwam_bench.errors import BadInputError
from badwam_bench.leaderboard.markdown import detector_rows, entry_rows, md, what_holds
from badwam_bench.leaderboard.ranking import rank_detectors, rank_entries
from badwam_bench.leaderboard.validation import Submission, load_submissions

MARKER = re.compile(r"<!-- board:(?P<name>[a-z0-9-]+) -->\n(?P<body>.*?)<!-- /board:(?P=name) -->", re.DOTALL)


def slug(title: str) -> str:
    """A table's block name: its title in lower case, words joined by hyphens ("WAMs, undefended" -> wams-undefended)."""
    return "-".join(re.findall(r"[a-z0-9.]+", title.lower())).replace(".", "")


def blocks(subs: list[Submission], prefix: str = "") -> dict[str, str]:
    """Every block a doc may embed: ``what-holds`` (one line per table), ``entries`` (who is on the board), each
    ranked table by its title's slug, and ``detectors-on-MODEL``; each name starts with ``prefix`` (``full-`` for the
    full board's)."""
    defenses, models, detectors = rank_entries(subs, "defense"), rank_entries(subs, "model"), rank_detectors(subs)
    tables = [*defenses.values(), *models.values()]
    out = {"what-holds": "\n".join(f"- {line}" for line in what_holds(tables, detectors)),
           "entries": "\n".join(f"- {kind}s: " + ", ".join(f"`{md(s.name)}`" for s in sorted(subs, key=lambda s: s.name)
                                                           if s.kind == kind)
                                for kind in ("model", "defense", "detector") if any(s.kind == kind for s in subs))}
    for table in tables:
        out[slug(table.title)] = "\n".join(entry_rows(table)).rstrip("\n")
    for model, rows in detectors.items():
        out[f"detectors-on-{slug(model)}"] = "\n".join(detector_rows(rows)).rstrip("\n")
    return {prefix + name: body for name, body in out.items()}


def board_blocks(root: Path) -> dict[str, str]:
    """The blocks of the boards committed under ``root`` (``leaderboard/``): the quick board's by their names, the
    full board's (``root/full``, once it has submissions) with the prefix ``full-``. Invalid submissions stop it."""
    generated: dict[str, str] = {}
    for folder, prefix in ((root / "submissions", ""), (root / "full" / "submissions", "full-")):
        if prefix and not folder.is_dir():
            continue
        subs, errors = load_submissions(folder)
        if errors:
            raise BadInputError("; ".join(errors))
        generated.update(blocks(subs, prefix))
    return generated


def refresh(text: str, generated: dict[str, str], where: str) -> str:
    """``text`` with every marked block's body replaced by its generated content; a block the board cannot fill is a
    one-line error naming it and the blocks there are."""
    def fill(m: re.Match) -> str:
        name = m["name"]
        if name not in generated:
            raise BadInputError(f"{where}: no board block {name!r}; valid: {', '.join(sorted(generated))}")
        return f"<!-- board:{name} -->\n{generated[name]}\n<!-- /board:{name} -->"

    return MARKER.sub(fill, text)


def stale(text: str, generated: dict[str, str], where: str) -> list[str]:
    """The names of the marked blocks in ``text`` whose body differs from what the submissions give."""
    return [m["name"] for m in MARKER.finditer(text)
            if refresh(m.group(0), generated, where) != m.group(0)]
