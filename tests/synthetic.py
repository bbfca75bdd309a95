"""Synthetic protocol-v3 submissions (valid by construction) for ranking and rendering tests.

Outcomes are chosen per entry and condition, so a test can set exactly which episodes survive and
check the robust-success and paired-test rules without running thousands of episodes.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from badwam_bench.leaderboard.protocol import (
    DEFENSE_MODELS,
    GROUPS,
    SCHEMA_VERSION,
    SUITES,
    Condition,
    describe,
    detector_conditions,
    success_conditions,
)
from badwam_bench.leaderboard.records import record_key
from badwam_bench.publishing.submit import success_record
from badwam_bench.leaderboard.validation import Submission, first_problem

SUITE = SUITES["quick"]
PAIRS = [(t, s) for t in SUITE.tasks for s in SUITE.seeds]


def survivors(n: int) -> dict[tuple[str, int], bool]:
    """Outcomes where the first ``n`` of the protocol's 50 episodes (task-major order) succeed."""
    return {pair: i < n for i, pair in enumerate(PAIRS)}


def _common(name: str, kind: str, entry_point: str, models: list[str], conditions: list[dict]) -> dict:
    return {"schema_version": SCHEMA_VERSION, "name": name, "kind": kind, "authors": ["Test Author"],
            "link": "https://example.org/x",
            "plugin": {"distribution": "test-plugins", "entry_point": entry_point, "group": GROUPS[kind],
                       "object": "test:Object", "version": "1.0"},
            "command": "badwam-bench run --tasks quick --episodes 10", "code_version": "0.3.0", "mode": "full-grid",
            "protocol": {**describe(SUITE), "models": models, "conditions": conditions},
            "provenance": {"models": {m: f"test-{m}" for m in models}, "plugins": {f"{kind}/{entry_point}": "test-plugins==1.0@r0"}}}


def defense(name: str, outcome: Callable[[str, Condition], dict], entry_point: str | None = None,
            kind: str = "defense", checks: dict[str, int] | None = None) -> Submission:
    """A defense (or, with ``kind`` 'model', a model) whose outcome on (model, condition) is ``outcome(model, c)``.

    ``checks`` maps a white-box strength check ('apgd-eotN', 'apgd-steps64', 'apgd-warm', 'pgd') to its number of
    surviving episodes; the required ones not named there leave the published apgd's outcomes.
    """
    entry_point = entry_point or name
    models = [entry_point] if kind == "model" else list(DEFENSE_MODELS)
    setting = "none" if kind == "model" else entry_point
    results, conditions = [], []
    for model in models:
        for c in success_conditions(setting, True):
            conditions.append({"model": model, **c.as_dict()})
            results.append(success_record("success", model, setting, c, outcome(model, c), SUITE))
        if kind == "defense" and entry_point != "none":
            results.append(success_record("undefended_success", model, "none", Condition("none"), survivors(50), SUITE))
        published = outcome(model, Condition("apgd", setting != "none", "", "white-box"))
        required = {"apgd-eot4": None, "pgd": None, "apgd-steps64": None, "apgd-warm": None}
        for check, n in {**required, **(checks or {})}.items():
            named = {"pgd": ("pgd", {}), "apgd-warm": ("apgd", {"warm": True}), "apgd-steps64": ("apgd", {"steps": 64})}
            attack, params = named[check] if check in named else ("apgd", {"eot": int(check.removeprefix("apgd-eot"))})
            c = Condition(attack, setting != "none", "", "white-box")
            outcomes = published if n is None else survivors(n)
            results.append({**success_record("strength_check", model, setting, c, outcomes, SUITE), "params": params})
    data = _common(name, kind, entry_point, models, conditions)
    data["results"] = sorted(results, key=record_key)
    problem = first_problem(data)
    assert problem is None, problem
    return Submission(Path(f"{entry_point}.json"), data)


def detector(name: str, tpr: Callable[[str, Condition], float], entry_point: str | None = None,
             protected: Callable[[str, Condition], int] | None = None) -> Submission:
    """A detector whose replan-level TPR@5%FPR against (model, condition) is ``tpr(model, c)``; under an evading attack
    (which leaves 25 of the 50 episodes successful) the first ``protected(model, c)`` episodes are protected
    (default: those 25 plus 25 x the TPR)."""
    protected = protected or (lambda model, c: 25 + round(25 * tpr(model, c)))
    entry_point = entry_point or name
    results, conditions = [], []
    for model in DEFENSE_MODELS:
        for c in detector_conditions(entry_point, True):
            conditions.append({"model": model, **c.as_dict()})
            if c.attack == "none":
                continue
            for level in ("replan", "episode"):
                t = tpr(model, c)
                results.append({"metric": "detection", "model": model, "defense": "none", **c.as_dict(), "detector": entry_point,
                                "level": level, "auroc": round(0.475 + t / 2, 6), "auroc_ci": [round(0.425 + t / 2, 6), round(min(1, 0.525 + t / 2), 6)],
                                "tpr": t, "tpr_ci": [round(max(0, t - 0.05), 6), round(min(1, t + 0.05), 6)],
                                "negatives": 500, "positives": 500,
                                "roc": {"fpr": [0.0, 0.05, 1.0], "tpr": [0.0, t, 1.0]}})
            if c.evade:
                results.append(success_record("attack_success", model, "none", c, survivors(25), SUITE))
                record = success_record("protected", model, "none", c, survivors(protected(model, c)), SUITE)
                results.append({**record, "detector": entry_point, "threshold": 1.0})
    data = _common(name, "detector", entry_point, list(DEFENSE_MODELS), conditions)
    data["results"] = sorted(results, key=record_key)
    problem = first_problem(data)
    assert problem is None, problem
    return Submission(Path(f"{entry_point}.json"), data)


def as_cascade(sub: Submission) -> Submission:
    """The same entry as a cascade would have stored it: each run keeps only the episodes ``protocol.Cascade`` gives
    it (those the clean run and the earlier attacks of its track left successful; the rest '-')."""
    import copy

    from badwam_bench.leaderboard.protocol import Cascade, required_records, required_runs
    from badwam_bench.leaderboard.records import decode

    data = copy.deepcopy(sub.data)
    data["mode"] = "cascade"
    seeds = data["protocol"]["seeds"]
    by_key = {record_key(r): r for r in data["results"]}
    cascade = Cascade(PAIRS)
    runs = required_runs(sub.kind, data["plugin"]["entry_point"], SUITE, optional=True,
                         exposes_future=lambda model: True, differentiable=lambda detector: True)
    for run in runs:
        r = by_key.get(record_key(required_records(run)[0])) if required_records(run) else None
        if r is None or "outcomes" not in r:
            continue
        full = decode(r["outcomes"], seeds)
        kept = {k: full[k] for k in cascade.wanted(run)}
        cascade.record(run, full)
        fresh = success_record(r["metric"], r["model"], r["defense"], Condition(r["attack"], r["adaptive"],
                                                                              r["evade"], r["track"]), kept, SUITE)
        r.update({k: fresh[k] for k in ("value", "ci", "episodes", "outcomes")})
    problem = first_problem(data)
    assert problem is None, problem
    return Submission(sub.path, data)
