"""Ranking: robust success per track (per-episode worst case), shared ranks unless a paired test separates entries.

Two entries get different ranks only where the exact McNemar test on their paired (task, seed)
episodes rejects equal robust success at 5%: an entry's rank is 1 + the number of entries that are
significantly better (RobustBench ranks by point estimate; with 50 episodes per cell that would
order noise). Detectors are ranked the same way by their protected rate under the attacks that evade them.
"""

from __future__ import annotations

import json
from collections import defaultdict
from dataclasses import dataclass, field
from typing import Any

from badwam_bench.leaderboard.protocol import (CONVERGENCE_CHECKS, QUERY_ATTACKS, QUERY_ORDER, STRENGTH_CHECKS, TRACKS,
                                               WHITE_BOX_ATTACKS, WHITE_BOX_CHECKS, Condition, checks_adaptive)
from badwam_bench.leaderboard.validation import Submission
from badwam_bench.results.metrics import paired, robust_success, worst_case

ALPHA = 0.05
CLEAN_DROP_FLAG_PP = 5.0
RANKED = (*TRACKS, "overall")


def _condition(r: dict[str, Any]) -> Condition:
    return Condition(r["attack"], r["adaptive"], r["evade"], r["track"])


@dataclass
class Robust:
    """Robust success over one track's attack set: the rate, its per-episode outcomes, the weakest single attack."""

    value: float
    ci: tuple[float, float]
    outcomes: dict[tuple[str, int], bool]
    attacks: list[str]
    weakest: str
    weakest_record: dict[str, Any]


def check_label(r: dict[str, Any]) -> str:
    """A strength check's label: the attack, its non-default parameters, adaptive."""
    params = ", ".join(f"{k}={v}" for k, v in sorted(r["params"].items()))
    return r["attack"] + (f" ({params})" if params else "") + (" (adaptive)" if r["adaptive"] else "")


@dataclass
class Entry:
    """One defense on one model, or one submitted model undefended."""

    submission: Submission
    model: str
    clean: dict[str, Any]
    records: dict[Condition, dict[str, Any]]
    baseline_clean: dict[str, Any] | None
    checks: list[dict[str, Any]] = field(default_factory=list)
    robust: dict[str, Robust] = field(default_factory=dict)
    rank: dict[str, int] = field(default_factory=dict)
    p_above: dict[str, float | None] = field(default_factory=dict)

    @property
    def label(self) -> str:
        return self.submission.name

    @property
    def drop_pp(self) -> float | None:
        if self.baseline_clean is None:
            return None
        return round(100 * (self.baseline_clean["value"] - self.clean["value"]), 4) + 0.0

    @property
    def clean_flagged(self) -> bool:
        return self.drop_pp is not None and self.drop_pp > CLEAN_DROP_FLAG_PP

    @property
    def cascade(self) -> bool:
        """Whether the entry's runs were a cascade: each attack ran only where its track was still successful."""
        return self.submission.data["mode"] == "cascade"

    @property
    def stronger_checks(self) -> list[dict[str, Any]]:
        """White-box strength checks that leave lower success than the published white-box attack (on a cascade:
        that break an episode the published attack and the earlier checks left successful)."""
        if self.cascade:
            return [r for r in self.checks if broken(r)]
        white = [r["value"] for c, r in self.records.items() if c.track == "white-box"]
        return [r for r in self.checks if white and r["value"] < min(white)]

    @property
    def counted_checks(self) -> list[dict[str, Any]]:
        """The strength checks in the white-box worst case: the required ones and every optional one carried
        (adaptive through a defense), since an evaluation is as strong as its strongest attacker."""
        adaptive = checks_adaptive(self.submission.kind, self.submission.data["plugin"]["entry_point"])
        return [r for r in self.checks if (r["attack"], r["params"]) in STRENGTH_CHECKS and r["adaptive"] == adaptive]

    @property
    def eot_series(self) -> list[tuple[int, dict[str, Any]]]:
        """(EOT samples per step, record) of the published apgd and its EOT-only strength checks, fewest samples first."""
        published = [(1, r) for c, r in self.records.items() if c.track == "white-box" and c.attack == "apgd"][:1]
        more = [(r["params"]["eot"], r) for r in self.checks if r["attack"] == "apgd" and set(r["params"]) == {"eot"}]
        return sorted(published + more, key=lambda er: er[0])

    @property
    def more_samples_help(self) -> bool:
        """Whether the most EOT samples tried leave lower success than every smaller count, and the exact McNemar
        test on the paired episodes separates them from the best smaller count (p < 0.05): not converged."""
        series = self.eot_series
        if len(series) < 2:
            return False
        if self.cascade:  # the last check ran only where every smaller count failed to break the episode
            before = worst_case([self.submission.outcomes(r) for r in [self.clean, *(r for _, r in series[:-1])]])
            after = worst_case([before, self.submission.outcomes(series[-1][1])])
            return broken(series[-1][1]) > 0 and paired(after, before).p_value < ALPHA
        last, best = series[-1][1], min((r for _, r in series[:-1]), key=lambda r: r["value"])
        return (last["value"] < best["value"]
                and paired(self.submission.outcomes(last), self.submission.outcomes(best)).p_value < ALPHA)

    @property
    def masking(self) -> list[tuple[Condition, dict[str, Any]]]:
        """Query-track attacks that leave lower success than every white-box attack: a sign of gradient masking.

        A cascade's per-attack rates are over different episodes, so there the query track's robust success
        is compared with the white-box track's, and every query attack that broke an episode is listed."""
        white = [r for c, r in self.records.items() if c.track == "white-box"] + self.counted_checks
        if not white:
            return []
        if self.cascade:
            if self.robust["query"].value >= self.robust["white-box"].value:
                return []
            return sorted(((c, r) for c, r in self.records.items() if c.track == "query" and broken(r)),
                          key=lambda cr: (-broken(cr[1]), cr[0]))
        top = min(r["value"] for r in white)
        return sorted(((c, r) for c, r in self.records.items() if c.track == "query" and r["value"] < top),
                      key=lambda cr: (cr[1]["value"], cr[0]))


def broken(r: dict[str, Any]) -> int:
    """Episodes a run failed among those it ran (on a cascade: the episodes that this attack decided)."""
    return sum(bits.count("0") for bits in r["outcomes"].values())


def _robust(entry: Entry, track: str) -> Robust:
    """Worst case per episode over the track's protocol attacks and, on the white-box side, the required checks."""
    runs = {c.label(): entry.records[c] for c in sorted(entry.records) if track == "overall" or c.track == track}
    if track != "query":
        runs.update({check_label(r): r for r in entry.counted_checks})
    outcomes = [entry.submission.outcomes(entry.clean)] + [entry.submission.outcomes(r) for r in runs.values()]
    rate = robust_success(outcomes)
    if entry.cascade:  # the attack that decided the most episodes
        weakest = min(runs, key=lambda label: (-broken(runs[label]), label))
    else:
        weakest = min(runs, key=lambda label: (runs[label]["value"], label))
    return Robust(rate.value, rate.ci, worst_case(outcomes), list(runs), weakest, runs[weakest])


def _entries(subs: list[Submission], kind: str) -> dict[str, list[Entry]]:
    """table (a model, or 'models' for model submissions) -> entries, unranked."""
    out: dict[str, list[Entry]] = defaultdict(list)
    for sub in subs:
        if sub.kind != kind:
            continue
        results = sub.data["results"]
        for model in sub.data["protocol"]["models"]:
            mine = {_condition(r): r for r in results if r["metric"] == "success" and r["model"] == model}
            clean = mine.pop(Condition("none"))
            base = next((r for r in results if r["metric"] == "undefended_success" and r["model"] == model), None)
            if kind == "defense" and sub.data["plugin"]["entry_point"] == "none":
                base = clean
            if kind == "model" or sub.data["plugin"]["entry_point"] == "none":
                # undefended, an adaptive attack is the non-adaptive one: it fills both columns (ranking is unchanged)
                mine = {Condition(c.attack, ad, c.evade, c.track): r for c, r in mine.items() for ad in (False, True)}
            checks = sorted((r for r in results if r["metric"] == "strength_check" and r["model"] == model),
                            key=lambda r: (r["attack"], json.dumps(r["params"], sort_keys=True)))
            entry = Entry(sub, model, clean, mine, base, checks)
            entry.robust = {track: _robust(entry, track) for track in RANKED}
            out["models" if kind == "model" else model].append(entry)
    return out


def shared_ranks(entries: list[Entry], track: str) -> dict[tuple[int, int], float]:
    """Set each entry's rank on ``track`` (1 + entries significantly better); returns the pairwise p-values."""
    pvalues = {}
    for i, a in enumerate(entries):
        for j, b in enumerate(entries):
            if i < j:
                p = paired(a.robust[track].outcomes, b.robust[track].outcomes).p_value
                pvalues[(i, j)] = pvalues[(j, i)] = p
    for i, a in enumerate(entries):
        better = sum(1 for j, b in enumerate(entries) if j != i and b.robust[track].value > a.robust[track].value
                     and pvalues[(i, j)] < ALPHA)
        a.rank[track] = 1 + better
    return pvalues


def order(entries: list[Entry], track: str) -> list[Entry]:
    return sorted(entries, key=lambda e: (e.rank[track], -e.robust[track].value, -e.robust[track].ci[0],
                                          -e.clean["value"], e.submission.name))


@dataclass
class Table:
    """One ranked table: its entries in overall order and every track's pairwise p-values (by entry label)."""

    title: str
    entries: list[Entry]
    pvalues: dict[str, dict[tuple[str, str], float]]


def rank_entries(subs: list[Submission], kind: str) -> dict[str, Table]:
    """table key -> ranked table, for defenses (one table per model) or models (one table)."""
    tables = {}
    for key, entries in sorted(_entries(subs, kind).items()):
        pvalues: dict[str, dict[tuple[str, str], float]] = {}
        for track in RANKED:
            raw = shared_ranks(entries, track)
            pvalues[track] = {(entries[i].label, entries[j].label): p for (i, j), p in raw.items()}
            ranked = order(entries, track)
            for k, e in enumerate(ranked):
                e.p_above[track] = None if k == 0 else pvalues[track][(e.label, ranked[k - 1].label)]
        title = "WAMs, undefended" if kind == "model" else f"Defenses on {key}"
        tables[key] = Table(title, order(entries, "overall"), pvalues)
    return tables


@dataclass
class DetectorRow:
    """One detector on one model: its protected rate under evasion (the rank), its worst TPR under evasion and
    without, and what evading cost the attacker."""

    submission: Submission
    model: str
    cells: dict[tuple[Condition, str], dict[str, Any]]
    attack_success: dict[Condition, dict[str, Any]]
    protected: dict[Condition, dict[str, Any]]
    rank: int = 0
    robust: Robust | None = None
    p_above: float | None = None

    def worst(self, evading: bool, level: str = "replan") -> tuple[Condition, dict[str, Any]]:
        items = [(c, r) for (c, lv), r in self.cells.items() if lv == level and bool(c.evade) == evading]
        return min(items, key=lambda cr: (cr[1]["tpr"], cr[1]["auroc"], cr[0]))


def _protected(row: DetectorRow) -> Robust:
    """The protected rate under evasion: per episode, the worst case over the evading attacks (protected under
    every one), as robust success is over a track's attacks."""
    runs = {c.label(): r for c, r in sorted(row.protected.items())}
    outcomes = [row.submission.outcomes(r) for r in runs.values()]
    rate = robust_success(outcomes)
    weakest = min(runs, key=lambda label: (runs[label]["value"], label))
    return Robust(rate.value, rate.ci, worst_case(outcomes), list(runs), weakest, runs[weakest])


def rank_detectors(subs: list[Submission]) -> dict[str, list[DetectorRow]]:
    """model -> detector rows, ranked by protected rate under evasion with shared ranks (exact McNemar, as entries)."""
    rows: dict[str, list[DetectorRow]] = defaultdict(list)
    for sub in subs:
        if sub.kind != "detector":
            continue
        for model in sub.data["protocol"]["models"]:
            mine = [r for r in sub.data["results"] if r["model"] == model]
            cells = {(_condition(r), r["level"]): r for r in mine if r["metric"] == "detection"}
            success = {_condition(r): r for r in mine if r["metric"] == "attack_success"}
            protected = {_condition(r): r for r in mine if r["metric"] == "protected"}
            row = DetectorRow(sub, model, cells, success, protected)
            row.robust = _protected(row)
            rows[model].append(row)
    for model_rows in rows.values():
        for r in model_rows:
            r.rank = 1 + sum(1 for o in model_rows if o is not r and o.robust.value > r.robust.value
                             and paired(o.robust.outcomes, r.robust.outcomes).p_value < ALPHA)
        model_rows.sort(key=lambda r: (r.rank, -r.robust.value, -r.worst(True)[1]["tpr"], r.submission.name))
        for above, r in zip(model_rows, model_rows[1:]):
            r.p_above = paired(above.robust.outcomes, r.robust.outcomes).p_value
    return dict(sorted(rows.items()))


def _names(attacks: tuple[str, ...]) -> str:
    return ", ".join(attacks[:-1]) + f" and {attacks[-1]}" if len(attacks) > 1 else attacks[0]


def _checks(checks: tuple[tuple[str, dict[str, Any]], ...]) -> str:
    """Strength checks in words, e.g. 'apgd with eot=4, pgd'."""
    return ", ".join(a + (" with " + ", ".join(f"{k}={v}" for k, v in sorted(p.items())) if p else "") for a, p in checks)


RANKING_RULES = [
    "**Robust success** (protocol §7, RobustBench's per-sample worst case): an episode (task, seed) counts only if it "
    "succeeds clean *and* under every attack of the set; the rate is the mean over tasks, with a Wilson 95% CI.",
    f"Two **tracks**, each ranked on its own: the **query** track (black-box attacks {_names(QUERY_ATTACKS)}, each "
    "non-adaptive and adaptive: the attacker queries the defended WAM as a deployed API) and the **white-box** track "
    f"(adaptive {_names(WHITE_BOX_ATTACKS)}, differentiating through the defense with BPDA and averaging its randomness "
    f"with EOT, plus the strength checks every defense and model entry holds (protocol v3: one threat model for all): "
    f"{_checks(WHITE_BOX_CHECKS)}; and the optional ones an entry carries: {_checks(CONVERGENCE_CHECKS)}; the per-episode worst case over all of them, since an evaluation is as "
    "strong as its strongest attacker). "
    "**Overall** is the worst case over both; tables are in overall order. Without a defense (`none` and "
    "the model entries) an adaptive attack is the non-adaptive one, listed under the adaptive label.",
    "**Shared ranks**: an entry's rank is 1 + the number of entries whose robust success is higher *and* differs by "
    "an exact McNemar test on the paired (task, seed) episodes at p < 0.05 (two-sided, uncorrected). Entries the test "
    "cannot separate share a rank; the p-value against the entry above is shown, all pairs under each table.",
    "**Gradient masking** ⚑: an entry where a query-track attack leaves *lower* success than every white-box run "
    "(apgd and its counted checks) is flagged; the gradient is then not a reliable guide through that defense (AutoAttack runs the same check).",
    "**More EOT samples still help** ⚑: where the largest EOT count tried leaves lower success than "
    "every smaller count and the McNemar test separates it from the best of them (p < 0.05), the entry is flagged: "
    "its white-box number is an upper bound.",
    "**Clean cost** ⚠: clean success (attack `none`, with the defense) is shown with its change from the undefended "
    "model on the same episodes; a drop of more than 5 pp is flagged.",
    "**Detectors** are ranked, per model, by their **protected rate under evasion**: an attacked episode is "
    "protected if it still succeeds, or if any replan's score crosses the threshold that gives at most 5% "
    "episode-level FPR on the clean episodes; the worst case per episode over the attacks that *evade* the detector "
    "(square, and apgd where it is differentiable, each maximizing J - mu x score / clean score). Ranks are shared "
    "unless an exact McNemar test separates the paired episodes (p < 0.05). TPR@5%FPR and AUROC stay beside it: TPR "
    "alone would reward an attacker who stops attacking to evade.",
    "Every v3 submission holds every protocol condition and every required strength check (the validator refuses "
    "one that does not), so no entry can leave out a strong attack.",
    "A **cascade** submission (`submit --run`, AutoAttack's standard mode) ran each track's attacks strongest first "
    f"(query: {_names(QUERY_ORDER)}, adaptive before non-adaptive; white-box: {_names(WHITE_BOX_ATTACKS)}, then the "
    "strength checks), each only on the episodes the clean run and the earlier attacks of its track left successful. "
    "Its robust success is the full grid's by construction; a condition's own success is over the episodes it ran "
    "(shown as *of n run*), so the masking flag compares the query track's robust success with the white-box track's, "
    "and a strength check is stronger when it broke an episode.",
]
