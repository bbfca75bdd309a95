"""Building a v3 submission from a results store (the run side: the board reads only the JSON it writes): the protocol's episodes, per-episode outcomes, detector ROC."""

from __future__ import annotations

import json
import math
import shlex
from collections.abc import Sequence
from typing import Any

from badwam_bench.errors import BadInputError
from badwam_bench.leaderboard.protocol import (
    GROUPS,
    KINDS,
    MODES,
    SCHEMA_VERSION,
    SUITES,
    Cascade,
    Condition,
    RequiredRun,
    Suite,
    describe,
    protocol_command,
    run_command,
)
from badwam_bench.leaderboard.records import encode, record_key
from badwam_bench.publishing.protocol_runs import installed_runs, run_config

DIGITS = 6


def _r(x: float) -> float:
    value = round(float(x), DIGITS) + 0.0  # no -0.0
    if not math.isfinite(value):
        raise BadInputError(f"a result is not a finite number ({x}); the store's runs are incomplete")
    return value


def _ci(ci: tuple[float, float]) -> list[float]:
    return [_r(ci[0]), _r(ci[1])]


def entry_point(kind: str, name: str) -> Any:
    from importlib.metadata import entry_points

    return next((ep for ep in entry_points(group=GROUPS[kind]) if ep.name == name), None)


def resolve_kind(name: str, kind: str | None) -> str:
    """The kind of the registered defense, detector or model ``name`` (``kind`` if given and valid)."""
    from badwam_bench import registry

    return registry.kind_of(name, kind, KINDS)


class StoreView:
    """The protocol's slice of one results store: a run is found by its store key only (the key carries every
    parameter, plugin identity and code version, so an edited plugin's or an older code's episodes never match)."""

    def __init__(self, store: Any, suite: Suite):
        self.store, self.suite = store, suite
        self.pairs = {(t, s) for t in suite.tasks for s in suite.seeds}
        self._keys: dict[RequiredRun, str] = {}

    def key(self, run: RequiredRun) -> str:
        if run not in self._keys:
            self._keys[run] = run_config(run).key()
        return self._keys[run]

    def outcomes(self, key: str) -> dict[tuple[str, int], bool]:
        return {(e["task"], e["seed"]): bool(e["success"]) for e in self.store.episodes(key)
                if (e["task"], e["seed"]) in self.pairs}

    def require(self, run: RequiredRun, command: str, wanted: set[tuple[str, int]]) -> dict[tuple[str, int], bool]:
        """``run``'s outcomes on every ``wanted`` episode, or a one-line error naming the command that fills them."""
        outcomes = self.outcomes(self.key(run))
        missing = len(wanted - set(outcomes))
        if missing:
            c = run.condition
            what = c.label() + "".join(f" {k}={v}" for k, v in run.params)
            raise BadInputError(f"{self.store.path} lacks {missing} of the {len(wanted)} protocol episodes of {run.model} / "
                                f"{run.defense} / {what}; run: {command}")
        return outcomes


def success_record(metric: str, model: str, defense: str, c: Condition, outcomes: dict, suite: Suite) -> dict[str, Any]:
    """One condition's result; its value and CI are over the episodes it ran (all of them on a full grid)."""
    from badwam_bench.results.metrics import Rate, mean_success

    by_task = {t: Rate(sum(outcomes[(t, s)] for s in suite.seeds if (t, s) in outcomes),
                       sum((t, s) in outcomes for s in suite.seeds)) for t in suite.tasks}
    rate = mean_success(by_task)
    value, ci = (_r(rate.value), _ci(rate.ci)) if outcomes else (None, None)
    return {"metric": metric, "model": model, "defense": defense, **c.as_dict(), "value": value,
            "ci": ci, "episodes": len(outcomes), "outcomes": encode(outcomes, suite)}


def submit_command(name: str, kind: str, suite: Suite, mode: str, checks: Sequence[dict[str, Any]] = ()) -> str:
    """The one command that runs an entry's protocol (with the optional strength checks ``checks``) and writes
    its submission."""
    parts = ["badwam-bench", "submit", "--name", name, "--kind", kind, "--run"]
    parts += [] if mode == "cascade" else ["--full-grid"]
    parts += [] if suite.name == "quick" else [f"--{suite.name}"]
    for check in checks:
        parts += ["--check", ",".join(f"{k}={str(v).lower()}" for k, v in sorted(check.items()))]
    return shlex.join(parts)


def store_results(store: Any, name: str, kind: str, suite: Suite, mode: str = "full-grid",
                  ) -> tuple[list[dict[str, Any]], dict[str, Any], str]:
    """(results, protocol, code version) of the entry ``name`` from ``store``, restricted to the protocol.

    On a ``cascade`` each track's attack counts only on the episodes still successful before it in
    that track (``protocol.Cascade``); the optional strength checks join when the store holds their episodes.
    """
    from badwam_bench.running.configs import CODE_VERSION

    view = StoreView(store, suite)
    runs = installed_runs(kind, name, suite, optional=True)
    cascade = Cascade(view.pairs, mode)
    results: list[dict[str, Any]] = []
    conditions: list[dict[str, Any]] = []
    for i, run in enumerate(runs):
        c = run.condition
        wanted = cascade.wanted(run)
        if run.optional:
            found = view.outcomes(view.key(run))
            if not found or not wanted <= set(found):
                continue
        elif wanted:
            command = run_command(run, suite) if mode == "full-grid" else submit_command(name, kind, suite, mode)
            found = view.require(run, command, wanted)
        else:
            found = {}  # a cascade with nothing left to attack in this track
        outcomes = {k: v for k, v in found.items() if k in wanted}
        cascade.record(run, outcomes)
        if run.metric not in ("strength_check", "undefended_success"):  # the undefended clean run is a record only
            conditions.append({"model": run.model, **c.as_dict()})
        if run.metric == "strength_check":
            record = success_record("strength_check", run.model, run.defense, c, outcomes, suite)
            results.append({**record, "params": dict(run.params)})
        elif run.metric != "detection":
            results.append(success_record(run.metric, run.model, run.defense, c, outcomes, suite))
        if kind == "detector" and (i + 1 == len(runs) or runs[i + 1].model != run.model):
            results += detection_records(view, [r for r in runs if r.model == run.model], name)
    protocol = {**describe(suite), "models": [name] if kind == "model" else list(suite.models), "conditions": conditions}
    results.sort(key=record_key)
    return results, protocol, CODE_VERSION


def detection_records(view: StoreView, runs: list[RequiredRun], detector: str) -> list[dict[str, Any]]:
    """AUROC and TPR@5%FPR of ``detector`` on one model's detector ``runs`` (clean first), replan and episode level."""
    from badwam_bench import registry
    from badwam_bench.results.metrics import alarm_threshold, detection, protected
    from badwam_bench.running.provenance import scores_key

    ident = scores_key(registry.create("detector", detector))
    clean, attacked = runs[0], runs[1:]
    negatives = view.store.scores(view.key(clean)).get(ident, {})
    out = []
    for run in attacked:
        c = run.condition
        positives = view.store.scores(view.key(run)).get(ident, {})
        neg = [v for ts, v in sorted(negatives.items()) if ts in view.pairs]
        pos = [v for ts, v in sorted(positives.items()) if ts in view.pairs]
        if len(neg) < len(view.pairs) or len(pos) < len(view.pairs):
            raise BadInputError(f"{view.store.path}: {run.model} / {c.label()} has no {detector} scores for every protocol "
                                f"episode; run: {run_command(run, view.suite)}")
        import numpy as np

        neg_arrays, pos_arrays = [np.asarray(v) for v in neg], [np.asarray(v) for v in pos]
        if c.evade:  # the detector's rank: attacked episodes that succeeded anyway or raised an alarm
            threshold = alarm_threshold([float(x.max()) for x in neg_arrays])
            peaks = {ts: float(np.max(v)) for ts, v in positives.items() if ts in view.pairs}
            record = success_record("protected", run.model, "none", c,
                                    protected(view.outcomes(view.key(run)), peaks, threshold), view.suite)
            out.append({**record, "detector": detector, "threshold": _r(threshold)})
        for level, d in (("replan", detection(neg_arrays, pos_arrays)),
                         ("episode", detection([x.max(keepdims=True) for x in neg_arrays],
                                               [x.max(keepdims=True) for x in pos_arrays]))):
            out.append({"metric": "detection", "model": run.model, "defense": "none", **c.as_dict(), "detector": detector,
                        "level": level, "auroc": _r(d.auroc), "auroc_ci": _ci(d.auroc_ci), "tpr": _r(d.tpr),
                        "tpr_ci": _ci(d.tpr_ci), "negatives": d.negatives, "positives": d.positives,
                        "roc": {"fpr": [_r(x) for x in d.fpr_curve], "tpr": [_r(x) for x in d.tpr_curve]}})
    return out


def provenance(runs: Sequence[RequiredRun]) -> dict[str, dict[str, str]]:
    """What computes ``runs``, as installed now: each model's id (checkpoint hash or plugin version) and each attack's,
    defense's and detector's plugin identity, exactly as the store keys carry them (``provenance.plugin_id``)."""
    from badwam_bench.running.provenance import scores_key

    models: dict[str, str] = {}
    plugins: dict[str, str] = {}
    for run in runs:
        config = run_config(run)
        d = config.describe()
        models[d["model"]] = d["model_id"]
        plugins[f"attack/{d['attack']}"] = d["attack_plugin"]
        if "defense_plugin" in d:
            plugins[f"defense/{d['defense']}"] = d["defense_plugin"]
        evaded = dict(d["attack_params"]).get("evade", "")
        for detector, ident in zip(evaded.split(",") if evaded else [], d.get("evaded_plugins", [])):
            plugins[f"detector/{detector}"] = ident
        for detector in config.plugins.detectors:
            name, own = scores_key(detector)
            plugins[f"detector/{name}"] = json.loads(own)["plugin"]
    return {"models": dict(sorted(models.items())), "plugins": dict(sorted(plugins.items()))}


def build_submission(store: Any, name: str, kind: str | None = None, authors: tuple[str, ...] = (), link: str = "",
                     command: str | None = None, suite: str = "quick", mode: str = "full-grid") -> dict[str, Any]:
    """A v3 submission (a dict matching the schema) for the registered defense, detector or model ``name``."""
    from badwam_bench.leaderboard.validation import first_problem

    kind = resolve_kind(name, kind)
    if mode not in MODES:
        raise BadInputError(f"unknown mode {mode!r}; valid: {', '.join(MODES)}")
    chosen = SUITES[suite]
    results, protocol, code_version = store_results(store, name, kind, chosen, mode)
    ep = entry_point(kind, name)
    dist = getattr(ep, "dist", None)
    plugin = {"distribution": dist.name if dist else "unknown", "entry_point": name, "group": GROUPS[kind],
              "object": ep.value if ep else "unknown", "version": dist.version if dist else "unknown"}
    submission = {
        "schema_version": SCHEMA_VERSION, "name": name, "kind": kind,
        "authors": list(authors) or [plugin["distribution"] + " authors"], "link": link, "plugin": plugin,
        "command": command or default_command(kind, name, chosen, mode, results), "code_version": code_version,
        "mode": mode, "protocol": protocol, "results": results,
        "provenance": provenance(installed_runs(kind, name, chosen, optional=True)),
    }
    problem = first_problem(submission)
    if problem:
        raise BadInputError(f"the submission for {name!r} would be invalid: {problem}")
    return submission


def read_submission(store: Any, name: str, kind: str, authors: tuple[str, ...], link: str, command: str | None,
                    suite: str, full_grid: bool) -> dict[str, Any]:
    """The submission ``store`` holds as it is: its full grid when it has every episode (only that with
    ``full_grid``), else a cascade; when neither is complete, one line naming both commands that would fill it."""
    try:
        return build_submission(store, name, kind, authors, link, command, suite, "full-grid")
    except BadInputError as grid_error:
        if full_grid:
            raise
        try:
            return build_submission(store, name, kind, authors, link, command, suite, "cascade")
        except BadInputError:
            raise BadInputError(f"{grid_error} (or the whole protocol, as a cascade: "
                                f"{submit_command(name, kind, SUITES[suite], 'cascade')})") from None


def default_command(kind: str, name: str, suite: Suite, mode: str = "full-grid",
                    results: Sequence[dict[str, Any]] = ()) -> str:
    """The command(s) that produce a submission's runs: ``badwam-bench run`` lines for a full grid (every
    required run from ``protocol.required_runs``, and the optional checks ``results`` hold), the one
    ``submit --run`` for a cascade (with a ``--check`` for each optional check it carries)."""
    carried = {(r["model"], r["attack"], tuple(sorted(r["params"].items()))) for r in results if r["metric"] == "strength_check"}
    runs = [r for r in installed_runs(kind, name, suite, optional=True)
            if not r.optional or (r.model, r.condition.attack, r.params) in carried]
    if mode == "cascade":
        checks = list({json.dumps(dict(r.params), sort_keys=True): dict(r.params) for r in runs if r.optional}.values())
        return submit_command(name, kind, suite, mode, checks)
    return protocol_command(runs, suite)
