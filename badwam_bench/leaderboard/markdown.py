"""The leaderboard as Markdown (``leaderboard/README.md``): the ranked tables first, the rules and protocol after."""

from __future__ import annotations

import html
import re
from typing import Any

from badwam_bench.leaderboard.protocol import Condition
from badwam_bench.leaderboard.ranking import (RANKING_RULES, DetectorRow, Entry, Table, broken, check_label,
                                              rank_detectors, rank_entries)
from badwam_bench.leaderboard.validation import Submission


def md(text: Any) -> str:
    """Submitted text for a Markdown table cell: HTML-escaped, Markdown punctuation and pipes backslashed."""
    text = html.escape(" ".join(str(text).split()), quote=False)
    return re.sub(r"([\\`*_\[\]|#])", r"\\\1", text)


def md_code(text: str) -> str:
    """Submitted text inside a Markdown code span (rendered verbatim, so only backticks need removing)."""
    return " ".join(str(text).replace("`", "'").split())


def pct(value: float) -> str:
    return f"{100 * value:.1f}%"


def pct_ci(value: float, ci: Any) -> str:
    return f"{100 * value:.1f}% [{100 * ci[0]:.1f}, {100 * ci[1]:.1f}]"


def rec_ci(r: dict[str, Any]) -> str:
    """A result with its CI; a cascade's condition that ran fewer than all episodes says over how many."""
    if "metric" not in r:
        return pct_ci(r["value"], r["ci"])
    total = sum(len(bits) for bits in r["outcomes"].values())
    if r["value"] is None:
        return f"not run (0 of {total})"
    return pct_ci(r["value"], r["ci"]) + (f" of {r['episodes']} run" if r["episodes"] < total else "")


def p_text(p: float | None) -> str:
    return "-" if p is None else (f"{p:.3f}" if p >= 0.001 else "<0.001")


def change_text(e: Entry) -> str:
    drop = e.drop_pp
    return "-" if drop is None else f"{round(-drop, 1) + 0.0:+.1f} pp" + (" ⚠" if e.clean_flagged else "")


def flags_text(e: Entry) -> str:
    """The entry's warnings: gradient masking, and white-box numbers that more EOT samples still lower."""
    flags = []
    if e.masking and e.cascade:
        flags.append(f"⚑ query track {pct(e.robust['query'].value)} < white-box {pct(e.robust['white-box'].value)}")
    elif e.masking:
        worst = e.masking[0]
        flags.append(f"⚑ {worst[0].label()} {pct(worst[1]['value'])} < white-box")
    if e.more_samples_help:
        flags.append(f"⚑ eot={e.eot_series[-1][0]} still lowers apgd")
    return "; ".join(flags)


def check_verdict(e: Entry) -> str:
    """Whether the white-box track is at its strongest: more EOT samples stopped helping, or still help."""
    series = e.eot_series
    if e.cascade:
        return cascade_verdict(e)
    if e.more_samples_help:
        (n, last), (m, before) = series[-1], min(series[:-1], key=lambda er: er[1]["value"])
        return (f"more EOT samples still help ⚑ (eot={n}: {pct(last['value'])} < eot={m}: {pct(before['value'])}); "
                "the white-box number is an upper bound until more samples stop helping")
    text = "the published attack is the strongest"
    counted = [r for r in e.stronger_checks if r in e.counted_checks]
    if counted:
        strongest = min(counted, key=lambda r: (r["value"], check_label(r)))
        text = f"{check_label(strongest)} is stronger; the white-box track counts it"
    if len(series) > 1 and all(r["outcomes"] == series[0][1]["outcomes"] for _, r in series):
        text += "; more EOT samples change no episode (as on a deterministic model)"
    elif len(series) > 1:
        text += f"; more EOT samples stopped helping (eot={series[-1][0]}: {pct(series[-1][1]['value'])}, not significantly lower)"
    return text


def cascade_verdict(e: Entry) -> str:
    """``check_verdict`` for a cascade: each check ran only where apgd and the earlier checks had not yet won."""
    if e.more_samples_help:
        n, last = e.eot_series[-1]
        return (f"more EOT samples still help ⚑ (eot={n} broke {broken(last)} more episodes); the white-box number "
                "is an upper bound until more samples stop helping")
    counted = [r for r in e.stronger_checks if r in e.counted_checks]
    if not counted:
        return "the published attack is the strongest: no check broke an episode it left"
    return "; ".join(f"{check_label(r)} broke {broken(r)} more" for r in counted) + "; the white-box track counts them"


def conditions(table: Table) -> list[Condition]:
    return sorted({c for e in table.entries for c in e.records}, key=lambda c: (c.track != "query", c.attack, c.adaptive))


def protocol_line(subs: list[Submission], markdown: bool = True) -> str:
    """One sentence naming the protocol every submission follows: Markdown for the README, or plain text for the page's
    template to escape (escaping the submitted code version twice would show ``&amp;lt;``)."""
    if not subs:
        return "No submissions yet."
    p = subs[0].data["protocol"]
    versions = sorted({s.data["code_version"] for s in subs})
    name = f"`{p['name']}`" if markdown else p["name"]
    shown = md(", ".join(versions)) if markdown else " ".join(", ".join(versions).split())
    short = "" if p.get("max_steps") is None else f", episodes stop unsolved after {p['max_steps']} steps"
    return (f"Protocol v3 {name}: {len(p['tasks'])} tasks ({', '.join(p['tasks'])}) x {len(p['seeds'])} episodes "
            f"(seeds {p['seeds'][0]}-{p['seeds'][-1]}, run seed {p['run_seed']}"
            f"{short}); l-inf eps {p['eps']:g} in [0, 1] image units, "
            f"{p['budget']} queries or gradient steps per replan; code version {shown}.")


def what_holds(tables: list[Table], detectors: dict[str, list[DetectorRow]], markdown: bool = True) -> list[str]:
    """One sentence per table, for the top of the board: its best entry, that entry's score, and whether the paired
    test separates it from the next entry (a table where every entry shares rank 1 has recognised nothing)."""
    name = md if markdown else (lambda text: " ".join(str(text).split()))
    lines = []
    for table in tables:
        best = table.entries[0]
        score = f"keeps {pct_ci(best.robust['overall'].value, best.robust['overall'].ci)} overall robust success"
        lines.append(_headline(name(table.title), table.entries, lambda e: e.rank["overall"],
                               lambda e: e.p_above["overall"], score, name))
    for model, rows in detectors.items():
        assert rows[0].robust is not None
        score = f"protects {pct_ci(rows[0].robust.value, rows[0].robust.ci)} of the attacked episodes under evasion"
        lines.append(_headline(f"Detectors on {name(model)}", rows, lambda r: r.rank, lambda r: r.p_above, score, name))
    return lines


def _headline(title: str, ranked: list[Any], rank: Any, p_above: Any, score: str, name: Any) -> str:
    """``title``: the best of ``ranked`` and its ``score`` (a predicate), and whether it is separated from the next;
    a shared first rank names its entries, and the first entry below them if there is one."""
    best, rest = ranked[0].submission.name, ranked[1:]
    tied = [e for e in rest if rank(e) == 1]
    if tied:
        shared = f"{len(tied) + 1} entries share rank 1"
        if len(tied) == len(rest):
            return f"{title}: nothing is separated. {shared}; the best, {name(best)}, {score}."
        below = rest[len(tied)]
        names = ", ".join(name(e.submission.name) for e in (ranked[0], *tied))
        return (f"{title}: {shared} ({names}); the best, {name(best)}, {score}. The next, "
                f"{name(below.submission.name)}, ranks {rank(below)}.")
    if not rest:
        return f"{title}: {name(best)}, the only entry, {score}."
    p = p_text(p_above(rest[0]))
    p = f"p {p[0]} {p[1:]}" if p.startswith("<") else f"p = {p}"
    return f"{title}: {name(best)} leads and {score}, separated from {name(rest[0].submission.name)} ({p})."


def board_folder(subs: list[Submission]) -> str:
    """Where this protocol's board lives in the repository: quick's at ``leaderboard/``, every other protocol's in a
    folder of its own (one board ranks one protocol)."""
    suite = subs[0].data["protocol"]["name"] if subs else "quick"
    return "leaderboard/" if suite == "quick" else f"leaderboard/{suite}/"


def submitting_commands(subs: list[Submission]) -> list[str]:
    """The three commands that add an entry to this board: quick's take every default, another protocol names its
    flag and its folder."""
    suite = subs[0].data["protocol"]["name"] if subs else "quick"
    if suite == "quick":
        return ["badwam-bench submit --name NAME --run --authors 'A. Author' --link https://...   # the protocol's runs, then the submission",
                "badwam-bench leaderboard --check --db results/badwam.sqlite   # validate, and compare with the store",
                "badwam-bench leaderboard                                      # regenerate README.md and index.html"]
    folder = board_folder(subs)
    return [f"badwam-bench submit --name NAME --run --{suite} --authors 'A. Author' --link https://...   # writes {folder}submissions/NAME.json",
            f"badwam-bench leaderboard --check --submissions {folder}submissions --db results/badwam.sqlite   # validate, compare with the store",
            f"badwam-bench leaderboard --submissions {folder}submissions --out {folder.rstrip('/')}   # regenerate README.md and index.html"]


def _table(columns: list[str], rows: list[list[str]]) -> list[str]:
    return ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns), *("| " + " | ".join(r) + " |" for r in rows), ""]


def entry_rows(table: Table) -> list[str]:
    body = []
    for e in table.entries:
        rb = e.robust
        body.append([str(e.rank["overall"]), md(e.label), rec_ci(vars(rb["overall"])), str(e.rank["query"]),
                     rec_ci(vars(rb["query"])), str(e.rank["white-box"]), rec_ci(vars(rb["white-box"])),
                     rec_ci(e.clean), change_text(e), md(rb["overall"].weakest), p_text(e.p_above["overall"]),
                     flags_text(e)])
    return _table(["rank", "entry", "robust (overall)", "rank (query)", "robust (query)", "rank (white-box)",
                   "robust (white-box)", "clean", "clean vs undefended", "weakest attack", "p vs above", "flags"], body)


def condition_rows(table: Table) -> list[str]:
    conds = conditions(table)
    body = [[md(e.label), rec_ci(e.clean), *[rec_ci(e.records[c]) if c in e.records else "-" for c in conds]]
            for e in table.entries]
    return _table(["entry", "clean", *[md(c.label()) for c in conds]], body)


def pvalue_rows(table: Table) -> list[str]:
    names = [e.label for e in table.entries]
    body = [[md(a), *["" if a == b else p_text(table.pvalues["overall"][(a, b)]) for b in names]] for a in names]
    return _table(["overall robust success", *[md(n) for n in names]], body)


def published_white_box(e: Entry) -> list[tuple[Condition, dict[str, Any]]]:
    """The entry's white-box runs, each once (an undefended entry lists its apgd under both labels)."""
    return list({id(r): (c, r) for c, r in sorted(e.records.items(), key=lambda cr: (not cr[0].adaptive, cr[0]))
                 if c.track == "white-box"}.values())


def check_rows(table: Table) -> list[str]:
    """Published white-box attack vs its strength checks (required and optional), one row per entry."""
    body = []
    for e in table.entries:
        if not e.checks:
            continue
        white = published_white_box(e)
        body.append([md(e.label), "; ".join(f"{md(c.label())}: {rec_ci(r)}" for c, r in white),
                     "; ".join(f"{md(check_label(r))}: {rec_ci(r)}" for r in e.checks), md(check_verdict(e))])
    return _table(["entry", "published white-box", "variants", "verdict"], body) if body else []


def detector_rows(rows: list[DetectorRow]) -> list[str]:
    """One row per detector: its protected rate under evasion (the rank), then its TPR and AUROC."""
    body = []
    for r in rows:
        cond, w = r.worst(True)
        plain_cond, plain = r.worst(False)
        episode = r.cells.get((cond, "episode"))
        success = r.attack_success.get(cond)
        assert r.robust is not None
        p = "-" if r.p_above is None else f"{r.p_above:.3g}"
        body.append([str(r.rank), md(r.submission.name), pct_ci(r.robust.value, r.robust.ci), md(r.robust.weakest), p,
                     pct_ci(w["tpr"], w["tpr_ci"]), md(cond.label()),
                     rec_ci(success) if success else "-", f"{w['auroc']:.3f} [{w['auroc_ci'][0]:.3f}, {w['auroc_ci'][1]:.3f}]",
                     pct_ci(plain["tpr"], plain["tpr_ci"]) + f" ({md(plain_cond.label())})",
                     pct_ci(episode["tpr"], episode["tpr_ci"]) if episode else "-"])
    return _table(["rank", "detector", "protected under evasion", "weakest evading attack", "p vs above",
                   "TPR@5%FPR under evasion", "evading attack", "its attack success",
                   "AUROC under evasion", "TPR@5%FPR without evasion (worst)", "episode-level TPR under evasion"], body)


def render_markdown(subs: list[Submission]) -> str:
    defenses, models, detectors = rank_entries(subs, "defense"), rank_entries(subs, "model"), rank_detectors(subs)
    out = ["# badwam-bench leaderboard", "",
           f"Generated by `badwam-bench leaderboard` from `{board_folder(subs)}submissions/`; do not edit by hand. "
           "`index.html` has the same results with charts, sortable tables and per-task heat maps.", "",
           protocol_line(subs), "",
           "Robust success counts an episode only if it succeeds clean and under every attack of the track. Entries share "
           "a rank unless an exact McNemar test on their paired episodes separates them (p < 0.05); see the rules below.", ""]
    holds = what_holds([*defenses.values(), *models.values()], detectors)
    if holds:
        out += ["## What holds", "", *[f"- {line}" for line in holds], ""]
    for table in [*defenses.values(), *models.values()]:
        out += [f"## {md(table.title)}", "", *entry_rows(table)]
    for model, rows in detectors.items():
        out += [f"## Detectors on {md(model)}, under evasion", "", *detector_rows(rows)]
    for table in [*defenses.values(), *models.values()]:
        out += [f"### {md(table.title)}: success per attack condition", "", *condition_rows(table),
                f"### {md(table.title)}: pairwise McNemar p-values (overall robust success)", "", *pvalue_rows(table)]
        checks = check_rows(table)
        if checks:
            out += [f"### {md(table.title)}: white-box strength checks (more EOT samples, more steps, warm start, plain PGD)", "", *checks]
    out += ["## Ranking rules", "", *[f"- {rule}" for rule in RANKING_RULES], "", "## Submissions", ""]
    for s in sorted(subs, key=lambda s: (s.kind, s.name)):
        plugin = s.data["plugin"]
        out.append(f"- **{md(s.name)}** ({s.kind}; {md(plugin['distribution'])} {md(plugin['version'])}; "
                   f"{md(', '.join(s.data['authors']))}): `{md_code(s.data['command'])}`")
    out += ["", "## Submitting", "",
            "```bash", *submitting_commands(subs), "```", "",
            "`--run` runs the protocol as a cascade (each attack only where its track is still successful; the same "
            "robust success) and resumes from the store; `--full-grid` runs every attack on every episode. "
            "A submission is one JSON file (schema version 3, `badwam_bench/schemas/submission.schema.json`) for a defense, "
            "a detector or a model (WAM): the plugin's entry point, the exact command and code version, the protocol "
            "(`quick`: 5 tasks x 10 episodes, the default; `full` with `submit --full`: MT10 x 20) and per-episode outcomes "
            "for every protocol condition. `badwam-bench leaderboard` refuses, one line per bad file and nothing written, a "
            "submission of another schema version, one that fails the schema or the protocol, repeats another's name or entry "
            "point, or (with `--db`) whose numbers differ from the store's.", ""]
    return "\n".join(out).rstrip("\n") + "\n"
