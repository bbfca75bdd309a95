"""The leaderboard: submissions (one JSON file per defense or detector) -> validated -> ranked -> rendered.

A submission is written from a results store by ``badwam-bench submit`` and validated against the
JSON Schema shipped in ``badwam_bench/schemas/submission.schema.json``. ``badwam-bench leaderboard``
validates every submission in a folder (optionally against the store its numbers came from) and
regenerates ``README.md`` (Markdown tables) and ``index.html`` (one self-contained page: inline CSS,
vanilla JS and SVG). Rendering reads only the submissions and is byte-for-byte deterministic.
"""

from __future__ import annotations

import html
import json
import math
import os
import re
import shlex
from collections import defaultdict
from dataclasses import dataclass, field
from functools import cache
from pathlib import Path
from typing import Any

from badwam_bench.errors import BadInputError

SCHEMA_PATH = Path(__file__).parent / "schemas" / "submission.schema.json"
SCHEMA_VERSION = 1
KINDS = ("defense", "detector")
METRICS = {"defense": ("success", "undefended_success"), "detector": ("auroc", "tpr_at_5fpr", "roc")}
ALL_METRICS = tuple(m for kind in KINDS for m in METRICS[kind])
GROUPS = {"defense": "badwam_bench.defenses", "detector": "badwam_bench.detectors"}
CLEAN_DROP_FLAG_PP = 5.0
DIGITS = 6
TOLERANCE = 1.5 * 10.0 ** -DIGITS
"""Two numbers match "to rounding" when they differ by at most this (submissions store 6 decimals)."""


# ---------------------------------------------------------------------------------------------
# Building a submission from a results store
# ---------------------------------------------------------------------------------------------

def _r(x: float) -> float:
    value = round(float(x), DIGITS) + 0.0  # no -0.0
    if not math.isfinite(value):
        raise BadInputError(f"a result is not a finite number ({x}); the store's runs are incomplete")
    return value


def _ci(ci: tuple[float, float]) -> list[float]:
    return [_r(ci[0]), _r(ci[1])]


def _entry_point(kind: str, name: str) -> Any:
    from importlib.metadata import entry_points

    for ep in entry_points(group=GROUPS[kind]):
        if ep.name == name:
            return ep
    return None


def resolve_kind(name: str, kind: str | None) -> str:
    """The kind of a registered defense or detector named ``name`` (``kind`` if given and valid)."""
    from badwam_bench import registry

    kinds = [k for k in KINDS if name in registry.available(k)]
    if kind is not None:
        if kind not in KINDS:
            raise BadInputError(f"unknown kind {kind!r}; valid: {', '.join(KINDS)}")
        if kind not in kinds:
            raise BadInputError(f"unknown {kind} {name!r}; valid: {', '.join(registry.available(kind))}")
        return kind
    if not kinds:
        raise BadInputError(f"{name!r} is not a registered defense or detector; valid defenses: "
                            f"{', '.join(registry.available('defense'))}; detectors: {', '.join(registry.available('detector'))}")
    if len(kinds) > 1:
        raise BadInputError(f"{name!r} is both a defense and a detector; pass --kind defense or --kind detector")
    return kinds[0]


def _success_record(metric: str, model: str, defense: str, attack: str, adaptive: bool, group: Any) -> dict[str, Any]:
    rate = group.success
    return {"metric": metric, "model": model, "defense": defense, "attack": attack, "adaptive": adaptive,
            "value": _r(rate.value), "ci": _ci(rate.ci), "episodes": len(group.episodes),
            "per_task": {task: {"successes": r.successes, "trials": r.trials} for task, r in sorted(group.by_task.items())}}


def _matches(label: str, name: str) -> bool:
    return label == name or label.startswith(name + " (")


def store_results(store: Any, name: str, kind: str, cache: dict[str, Any] | None = None,
                  ) -> tuple[list[dict[str, Any]], dict[str, Any], str, list[Any]]:
    """(results, protocol, code version, groups used) of the defense or detector ``name`` in ``store``.

    ``cache`` (one dict per open store) keeps the loaded groups and detection cells between calls.
    """
    from badwam_bench.report import (
        _defense_groups,
        _defense_label,
        detection_cells,
        load_groups,
    )

    cache = {} if cache is None else cache
    if "groups" not in cache:
        cache["groups"] = load_groups(store)
    groups = cache["groups"]
    by_defense = _defense_groups(groups, defaults_only=False)
    results: list[dict[str, Any]] = []
    used: list[Any] = []
    if kind == "defense":
        models = set()
        for (model, defense, params), cells in sorted(by_defense.items()):
            if defense != name:
                continue
            models.add(model)
            label = _defense_label(defense, params)
            for (attack, adaptive), g in sorted(cells.items()):
                results.append(_success_record("success", model, label, attack, adaptive, g))
                used.append(g)
        if name != "none":
            for (model, defense, params), cells in sorted(by_defense.items()):
                if defense == "none" and model in models:
                    for (attack, adaptive), g in sorted(cells.items()):
                        results.append(_success_record("undefended_success", model, "none", attack, adaptive, g))
                        used.append(g)
    else:
        pairs = {(e["task"], e["seed"]) for g in groups for e in g.episodes}
        conditions = {}
        for (model, defense, params), cells in by_defense.items():
            for (attack, adaptive), g in cells.items():
                conditions[(model, _defense_label(defense, params), attack, adaptive)] = g
        if "cells" not in cache:
            cache["cells"] = detection_cells(store, groups, pairs)
        for c in cache["cells"]:
            if not _matches(c.detector, name):
                continue
            used += [conditions[(c.model, c.defense, "none", False)], conditions[(c.model, c.defense, c.attack, c.adaptive)]]
            for level, d in (("replan", c.replan), ("episode", c.episode)):
                base = {"model": c.model, "defense": c.defense, "attack": c.attack, "adaptive": c.adaptive,
                        "detector": c.detector, "level": level}
                counts = {"negatives": d.negatives, "positives": d.positives}
                results.append({"metric": "auroc", **base, "value": _r(d.auroc), "ci": _ci(d.auroc_ci), **counts})
                results.append({"metric": "tpr_at_5fpr", **base, "value": _r(d.tpr), "ci": _ci(d.tpr_ci), **counts})
                results.append({"metric": "roc", **base, "fpr": [_r(x) for x in d.fpr_curve], "tpr": [_r(x) for x in d.tpr_curve]})
    if not results:
        raise BadInputError(f"{store.path} has no results for the {kind} {name!r}"
                            + ("" if kind == "defense" else " (it needs clean and attacked runs scored by it)"))
    results.sort(key=_record_key)
    models = {r["model"] for r in results}
    relevant = {name, "none"} if kind == "defense" else {r["defense"].split(" (")[0] for r in results}
    identities: dict[str, set] = defaultdict(set)
    for g in groups:
        c = g.config
        if c["attack_source"] is None and c["model"] in models and c["defense"] in relevant:
            identities[c["model"]].add((c["model_id"], c["run_seed"], c["code_version"]))
    for model, found in sorted(identities.items()):
        if len(found) > 1:
            listing = "; ".join(f"{i} run seed {s} code version {v}" for i, s, v in sorted(found))
            raise BadInputError(f"{store.path} holds several runs of {model!r} ({listing}); "
                                f"submit from a store with one checkpoint, run seed and code version")
    unique = {id(g): g for g in used}
    used = sorted(unique.values(), key=lambda g: g.key)
    versions = sorted({g.config["code_version"] for g in used})
    if len(versions) > 1:
        raise BadInputError(f"{store.path} mixes code versions {', '.join(versions)} for the {kind} {name!r}; "
                            "submit results of one code version")
    protocol = _protocol(used)
    protocol["attacks"] = sorted({r["attack"] for r in results if r["attack"] != "none"}) or ["none"]
    return results, protocol, versions[0], used


def _protocol(groups: list[Any]) -> dict[str, Any]:
    per_task = [sum(1 for e in g.episodes if e["task"] == t) for g in groups for t in {e["task"] for e in g.episodes}]
    attacked = [g.config for g in groups if g.config["attack"] != "none"]
    return {
        "models": sorted({g.config["model"] for g in groups}),
        "tasks": sorted({e["task"] for g in groups for e in g.episodes}),
        "episodes": min(per_task),
        "seeds": sorted({e["seed"] for g in groups for e in g.episodes}),
        "run_seeds": sorted({g.config["run_seed"] for g in groups}),
        "attacks": sorted({c["attack"] for c in attacked}) or ["none"],
        "eps": sorted({float(c["attack_params"]["eps"]) for c in attacked if "eps" in c["attack_params"]}),
        "budget": sorted({int(c["attack_params"]["budget"]) for c in attacked if "budget" in c["attack_params"]}),
    }


def _command(groups: list[Any], kind: str, name: str) -> str:
    """``badwam-bench run`` command lines (one per attacker mode and defense-parameter setting) that reproduce these runs."""
    from badwam_bench import registry

    by_setting: dict[tuple[bool, str], set[str]] = defaultdict(set)
    for g in groups:
        c = g.config
        if c["defense"] == "none" and not (kind == "detector" or name == "none"):
            continue
        try:
            defaults = registry.create("defense", c["defense"]).params()
        except BadInputError:
            defaults = {}
        extra = {k: v for k, v in c.get("defense_params", {}).items() if defaults.get(k) != v}
        by_setting[(bool(c.get("adaptive")), json.dumps(extra, sort_keys=True))].add(c["defense"])
    proto = _protocol(groups)
    commands = []
    for (adaptive, extra), defenses in sorted(by_setting.items()):
        attacks = sorted({g.config["attack"] for g in groups} | {"none"}, key=lambda a: (a != "none", a))
        parts = ["badwam-bench", "run", "--model", ",".join(proto["models"]), "--tasks", ",".join(proto["tasks"]),
                 "--episodes", str(proto["episodes"]), "--seed", ",".join(map(str, proto["run_seeds"])),
                 "--attack", ",".join(attacks)]
        if proto["eps"]:
            parts += ["--eps", ",".join(_num(e) for e in proto["eps"])]
        if proto["budget"]:
            parts += ["--budget", ",".join(map(str, proto["budget"]))]
        if any(g.config["attack"] == "pgd" and g.config["attack_params"].get("scope") == "episode" for g in groups):
            parts += ["--pgd-scope", "episode"]
        parts += ["--defense", ",".join(sorted(defenses - {"none"}) or ["none"])]
        parts += [x for k, v in sorted(json.loads(extra).items()) for x in ("--defense-param", f"{k}={v}")]
        if adaptive:
            parts.append("--adaptive")
        parts += ["--detectors", name if kind == "detector" else "none"]
        command = shlex.join(parts)
        if command not in commands:
            commands.append(command)
    return " && ".join(commands)


def _num(x: float) -> str:
    return f"{x:g}"


def build_submission(store: Any, name: str, kind: str | None = None, authors: tuple[str, ...] = (), link: str = "",
                     command: str | None = None) -> dict[str, Any]:
    """A submission (as a dict matching the schema) for the registered defense or detector ``name``."""
    kind = resolve_kind(name, kind)
    results, protocol, code_version, used = store_results(store, name, kind)
    ep = _entry_point(kind, name)
    dist = getattr(ep, "dist", None)
    plugin = {"distribution": dist.name if dist else "unknown", "entry_point": name, "group": GROUPS[kind],
              "object": ep.value if ep else "unknown", "version": dist.version if dist else "unknown"}
    submission = {
        "schema_version": SCHEMA_VERSION, "name": name, "kind": kind,
        "authors": list(authors) or [plugin["distribution"] + " authors"], "link": link, "plugin": plugin,
        "command": command or _command(used, kind, name), "code_version": code_version, "protocol": protocol,
        "results": results,
    }
    problem = _first_problem(submission)
    if problem:
        raise BadInputError(f"the submission for {name!r} would be invalid: {problem}")
    return submission


def dumps(submission: dict[str, Any]) -> str:
    return json.dumps(submission, indent=2, sort_keys=True, ensure_ascii=False, allow_nan=False) + "\n"


def write_atomic(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` through a temporary file in the same folder and a rename."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        with open(tmp, "w", encoding="utf-8", newline="\n") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def default_filename(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9._-]", "_", name) + ".json"


# ---------------------------------------------------------------------------------------------
# Validation
# ---------------------------------------------------------------------------------------------

@cache
def schema() -> dict[str, Any]:
    return json.loads(SCHEMA_PATH.read_text(encoding="utf-8"))


@cache
def _validator() -> Any:
    import jsonschema

    return jsonschema.Draft202012Validator(schema())


def _record_key(r: dict[str, Any]) -> tuple:
    return (r.get("metric", ""), r.get("model", ""), r.get("defense", ""), r.get("attack", ""), bool(r.get("adaptive")),
            r.get("detector", ""), r.get("level", ""))


def _describe(r: dict[str, Any]) -> str:
    parts = [r.get("metric"), r.get("model"), r.get("defense"), r.get("attack"),
             "adaptive" if r.get("adaptive") else "non-adaptive", r.get("detector"), r.get("level")]
    return " ".join(str(p) for p in parts if p)


def _schema_error(data: Any) -> str | None:
    from jsonschema.exceptions import best_match

    error = best_match(_validator().iter_errors(data))
    if error is None:
        return None
    where = "/".join(str(p) for p in error.absolute_path) or "top level"
    message = error.message if len(error.message) <= 160 else error.message[:157] + "..."
    return f"fails the schema at {where}: {message}".replace("\n", " ")


def _first_problem(data: Any) -> str | None:
    """The first thing wrong with one submission on its own (unknown metric, schema, consistency), or None."""
    if not isinstance(data, dict):
        return f"fails the schema at top level: expected an object, got {type(data).__name__}"
    results = data.get("results")
    if isinstance(results, list):
        for i, r in enumerate(results):
            if isinstance(r, dict) and "metric" in r and r["metric"] not in ALL_METRICS:
                return f"unknown metric {r['metric']!r} in results[{i}]; valid: {', '.join(ALL_METRICS)}"
            kind = data.get("kind")
            if isinstance(r, dict) and kind in METRICS and r.get("metric") in ALL_METRICS and r["metric"] not in METRICS[kind]:
                return (f"metric {r['metric']!r} in results[{i}] is not a {kind} metric; "
                        f"valid for a {kind}: {', '.join(METRICS[kind])}")
    problem = _schema_error(data)
    if problem:
        return problem
    seen = set()
    for i, r in enumerate(results):
        key = _record_key(r)
        if key in seen:
            return f"results[{i}] repeats {_describe(r)}"
        seen.add(key)
        if "ci" in r and r["ci"][0] > r["ci"][1]:
            return f"results[{i}] ({_describe(r)}): CI {r['ci']} has its lower end above its upper end"
        if r["metric"] in METRICS["defense"]:
            tasks = r["per_task"].values()
            mean = sum(t["successes"] / t["trials"] for t in tasks) / len(tasks)
            if any(t["successes"] > t["trials"] for t in tasks) or abs(mean - r["value"]) > TOLERANCE:
                return (f"results[{i}] ({_describe(r)}): value {r['value']} is not the mean over tasks of its "
                        f"per-task successes ({mean:.6f})")
        if r["metric"] == "roc" and len(r["fpr"]) != len(r["tpr"]):
            return f"results[{i}] ({_describe(r)}): fpr and tpr have different lengths"
    if data["kind"] == "defense":
        for model, setting in sorted({(r["model"], r["defense"]) for r in results if r["metric"] == "success"}):
            conds = {(r["attack"], r["adaptive"]) for r in results if r["metric"] == "success" and r["model"] == model
                     and r["defense"] == setting}
            if ("none", False) not in conds:
                return f"defense {setting!r} on {model!r} has no clean (attack 'none') success"
            if not any(a != "none" for a, _ in conds):
                return f"defense {setting!r} on {model!r} has no attacked success"
        if not any(r["metric"] == "success" for r in results):
            return "a defense submission needs 'success' results"
    else:
        cells = defaultdict(set)
        for r in results:
            cells[_record_key(r)[1:]].add(r["metric"])
        for cell, metrics in sorted(cells.items()):
            if metrics != set(METRICS["detector"]):
                missing = ", ".join(sorted(set(METRICS["detector"]) - metrics))
                return f"detector results for {' '.join(str(c) for c in cell)} lack {missing}"
            if cell[2] == "none":
                return "a detector result's attack must be an attack, not 'none' (the clean runs are its negatives)"
    return None


@dataclass
class Submission:
    path: Path
    data: dict[str, Any]

    @property
    def name(self) -> str:
        return self.data["name"]

    @property
    def kind(self) -> str:
        return self.data["kind"]


def _compare(data: dict[str, Any], store: Any, cache: dict[str, Any]) -> str | None:
    """Why ``data``'s numbers differ from what ``store`` gives for its plugin, or None when they match."""
    name = data["plugin"]["entry_point"]
    try:
        expected, protocol, code_version, _ = store_results(store, name, data["kind"], cache)
    except BadInputError as exc:
        return f"does not match --db: {exc}"
    if code_version != data["code_version"]:
        return f"does not match --db: code_version {data['code_version']!r}, the store's runs have {code_version!r}"
    want = {_record_key(r): r for r in expected}
    have = {_record_key(r): r for r in data["results"]}
    for key in sorted(set(want) | set(have)):
        if key not in want:
            return f"does not match --db: the store has no {_describe(have[key])}"
        if key not in have:
            return f"does not match --db: missing {_describe(want[key])}, which the store has"
        diff = _differs(have[key], want[key])
        if diff:
            return f"does not match --db: {_describe(have[key])}: {diff}"
    for field_name, value in sorted(protocol.items()):
        if data["protocol"].get(field_name) != value:
            return f"does not match --db: protocol {field_name} {data['protocol'].get(field_name)!r}, the store gives {value!r}"
    return None


def _differs(have: Any, want: Any, where: str = "") -> str | None:
    if isinstance(want, dict):
        if not isinstance(have, dict) or set(have) != set(want):
            return f"{where or 'record'} has fields {sorted(have) if isinstance(have, dict) else have}, the store {sorted(want)}"
        for k in sorted(want):
            d = _differs(have[k], want[k], f"{where}.{k}" if where else k)
            if d:
                return d
        return None
    if isinstance(want, list):
        if not isinstance(have, list) or len(have) != len(want):
            return f"{where} has {len(have) if isinstance(have, list) else have} values, the store {len(want)}"
        for i, (h, w) in enumerate(zip(have, want)):
            d = _differs(h, w, f"{where}[{i}]")
            if d:
                return d
        return None
    if isinstance(want, (bool, str)) or isinstance(have, (bool, str)):
        return None if have == want else f"{where} {have!r}, the store gives {want!r}"
    return None if abs(float(have) - float(want)) <= TOLERANCE else f"{where} {have!r}, the store gives {want!r}"


def load_submissions(folder: Path, db: Path | None = None) -> tuple[list[Submission], list[str]]:
    """Every ``*.json`` in ``folder``, validated: (good submissions, one error line per bad file)."""
    folder = Path(folder)
    if not folder.is_dir():
        raise BadInputError(f"--submissions {folder} is not a folder")
    errors: list[str] = []
    good: list[Submission] = []
    for path in sorted(folder.glob("*.json"), key=lambda p: p.name):
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
        except UnicodeDecodeError as exc:
            errors.append(f"{path}: not UTF-8 text ({exc.reason} at byte {exc.start})")
            continue
        except json.JSONDecodeError as exc:
            errors.append(f"{path}: not valid JSON (line {exc.lineno} column {exc.colno}: {exc.msg})")
            continue
        problem = _first_problem(data)
        if problem:
            errors.append(f"{path}: {problem}")
            continue
        good.append(Submission(path, data))
    names: dict[str, Path] = {}
    plugins: dict[tuple[str, str], Path] = {}
    unique = []
    for sub in good:
        plugin = (sub.kind, sub.data["plugin"]["entry_point"])
        if sub.name in names:
            errors.append(f"{sub.path}: duplicates the name {sub.name!r} of {names[sub.name]}")
        elif plugin in plugins:
            errors.append(f"{sub.path}: duplicates the {sub.kind} entry point {plugin[1]!r} of {plugins[plugin]}")
        else:
            names[sub.name] = sub.path
            plugins[plugin] = sub.path
            unique.append(sub)
    if db is not None:
        from badwam_bench.store import Store

        with Store(db, readonly=True) as store:
            matched, cache = [], {}
            for sub in unique:
                problem = _compare(sub.data, store, cache)
                if problem:
                    errors.append(f"{sub.path}: {problem}")
                else:
                    matched.append(sub)
            unique = matched
    errors.sort(key=lambda line: line.split(": ", 1)[0])
    return unique, errors


# ---------------------------------------------------------------------------------------------
# Ranking
# ---------------------------------------------------------------------------------------------

Condition = tuple[str, bool]  # (attack label, adaptive)


@dataclass
class DefenseRow:
    submission: Submission
    model: str
    setting: str
    clean: dict[str, Any]
    attacks: dict[Condition, dict[str, Any]]
    baseline_clean: dict[str, Any] | None
    missing: list[Condition] = field(default_factory=list)
    rank: int = 0

    @property
    def worst(self) -> tuple[Condition, dict[str, Any]]:
        return min(self.attacks.items(), key=lambda kv: (kv[1]["value"], kv[1]["ci"][0], kv[0][0], kv[0][1]))

    @property
    def drop_pp(self) -> float | None:
        if self.baseline_clean is None:
            return None
        return round(100 * (self.baseline_clean["value"] - self.clean["value"]), 4) + 0.0

    @property
    def flagged(self) -> bool:
        return self.drop_pp is not None and self.drop_pp > CLEAN_DROP_FLAG_PP

    def sort_key(self) -> tuple:
        (_, worst) = self.worst
        return (len(self.missing), -worst["value"], -worst["ci"][0], -self.clean["value"], self.submission.name, self.setting)


@dataclass
class DetectorRow:
    submission: Submission
    model: str
    defense: str
    detector: str
    cells: dict[tuple[str, bool, str], dict[str, dict[str, Any]]]  # (attack, adaptive, level) -> metric -> record
    missing: list[Condition] = field(default_factory=list)
    rank: int = 0

    def conditions(self) -> list[Condition]:
        return sorted({(a, ad) for a, ad, _ in self.cells}, key=_condition_order)

    def worst(self, level: str) -> tuple[Condition, dict[str, dict[str, Any]]]:
        items = [((a, ad), m) for (a, ad, lv), m in self.cells.items() if lv == level]
        return min(items, key=lambda kv: (kv[1]["tpr_at_5fpr"]["value"], kv[1]["auroc"]["value"], kv[0][0], kv[0][1]))

    def sort_key(self) -> tuple:
        _, w = self.worst("replan")
        return (len(self.missing), -w["tpr_at_5fpr"]["value"], -w["tpr_at_5fpr"]["ci"][0], -w["auroc"]["value"],
                self.submission.name, self.detector)


def _condition_order(c: Condition) -> tuple:
    return (c[0] != "none", c[1], c[0])


def rank_defenses(subs: list[Submission]) -> dict[str, list[DefenseRow]]:
    """model -> ranked defense rows (see RANKING_RULES)."""
    rows: dict[str, list[DefenseRow]] = defaultdict(list)
    for sub in subs:
        if sub.kind != "defense":
            continue
        results = sub.data["results"]
        baseline = {r["model"]: r for r in results if r["metric"] == "undefended_success" and r["attack"] == "none"
                    and not r["adaptive"]}
        settings = sorted({(r["model"], r["defense"]) for r in results if r["metric"] == "success"})
        for model, setting in settings:
            mine = {(r["attack"], r["adaptive"]): r for r in results
                    if r["metric"] == "success" and r["model"] == model and r["defense"] == setting}
            clean = mine.pop(("none", False))
            mine.pop(("none", True), None)
            if setting == "none":  # against the identity an adaptive attack is the non-adaptive one
                mine.update({(a, True): r for (a, ad), r in list(mine.items()) if not ad and (a, True) not in mine})
            base = baseline.get(model, clean if setting == "none" else None)
            rows[model].append(DefenseRow(sub, model, setting, clean, mine, base))
    for model, model_rows in rows.items():
        universe = set().union(*(r.attacks for r in model_rows))
        for r in model_rows:
            r.missing = sorted(universe - set(r.attacks), key=_condition_order)
        model_rows.sort(key=DefenseRow.sort_key)
        for i, r in enumerate(model_rows, 1):
            r.rank = i
    return dict(sorted(rows.items()))


def rank_detectors(subs: list[Submission]) -> dict[tuple[str, str], list[DetectorRow]]:
    """(model, defense) -> ranked detector rows (see RANKING_RULES)."""
    rows: dict[tuple[str, str], list[DetectorRow]] = defaultdict(list)
    for sub in subs:
        if sub.kind != "detector":
            continue
        by_row: dict[tuple[str, str, str], dict] = defaultdict(lambda: defaultdict(dict))
        for r in sub.data["results"]:
            by_row[(r["model"], r["defense"], r["detector"])][(r["attack"], r["adaptive"], r["level"])][r["metric"]] = r
        for (model, defense, detector), cells in sorted(by_row.items()):
            if any(level == "replan" for _, _, level in cells):
                rows[(model, defense)].append(DetectorRow(sub, model, defense, detector, dict(cells)))
    for model_rows in rows.values():
        universe = set().union(*(set(r.conditions()) for r in model_rows))
        for r in model_rows:
            r.missing = sorted(universe - set(r.conditions()), key=_condition_order)
        model_rows.sort(key=DetectorRow.sort_key)
        for i, r in enumerate(model_rows, 1):
            r.rank = i
    return dict(sorted(rows.items()))


RANKING_RULES = """\
- **Defenses** are ranked, separately for each model, by their **worst-case attacked success**: the lowest
  closed-loop success (mean over tasks of each task's success fraction) over every attack in the
  submission, adaptive attacks (the attacker queries or differentiates through the defended pipeline)
  included. Against the identity defense `none` an adaptive attack is the non-adaptive one.
- Clean success (attack `none`, with the defense) is shown beside it, with its change from the
  undefended model's clean success on the same runs; a defense whose clean success falls **more than
  5 pp** below the undefended model's is flagged **⚠** (the change is the difference of the two point estimates).
- **Detectors** are ranked, separately for each (model, defense), by **TPR at 5% FPR** at the replan level
  against their worst-case attack (the attack with the lowest TPR@5%FPR, then lowest AUROC); that attack's
  **AUROC** is shown beside it, and the episode-level (max over the episode's replans) numbers after that.
  Negatives are the clean episodes of the same model and defense, positives the attacked ones.
- A row that lacks an attack another row of its table has is marked *incomplete* and ranked below every
  complete row (so leaving out a strong attack never helps).
- Every number carries its 95% CI: Wilson intervals for success rates (a stratified normal interval when
  tasks have unequal episode counts), a cluster bootstrap over whole episodes (200 resamples) for AUROC
  and TPR.
- Ties are broken deterministically, in this order: the higher lower CI bound of the ranked number, the
  higher clean success (defenses) or AUROC (detectors), then the submission name and setting in code-point
  order. Ranks are distinct.
"""


# ---------------------------------------------------------------------------------------------
# Rendering helpers
# ---------------------------------------------------------------------------------------------

def _pct(x: float) -> str:
    return f"{100 * x:.1f}%"


def _pct_ci(r: dict[str, Any]) -> str:
    return f"{100 * r['value']:.1f}% [{100 * r['ci'][0]:.1f}, {100 * r['ci'][1]:.1f}]"


def _num_ci(r: dict[str, Any]) -> str:
    return f"{r['value']:.3f} [{r['ci'][0]:.3f}, {r['ci'][1]:.3f}]"


def _cond(c: Condition) -> str:
    return c[0] + (" (adaptive)" if c[1] else "")


def _ranges(values: list[int]) -> str:
    out, values = [], sorted(values)
    i = 0
    while i < len(values):
        j = i
        while j + 1 < len(values) and values[j + 1] == values[j] + 1:
            j += 1
        out.append(str(values[i]) if i == j else f"{values[i]}-{values[j]}")
        i = j + 1
    return ", ".join(out)


def _md(text: Any) -> str:
    """Submitted text for a Markdown table cell: HTML-escaped, Markdown punctuation and pipes backslashed."""
    text = html.escape(" ".join(str(text).split()), quote=False)
    return re.sub(r"([\\`*_\[\]|#])", r"\\\1", text)


def _md_code(text: str) -> str:
    """Submitted text inside a Markdown code span (rendered verbatim, so only backticks need removing)."""
    return " ".join(str(text).replace("`", "'").split())


def _e(text: Any) -> str:
    return html.escape(str(text), quote=True)


def _safe_link(link: str) -> str | None:
    return link if re.fullmatch(r"https?://\S+", link or "") else None


def _protocol_text(p: dict[str, Any], code_version: str) -> str:
    eps = ", ".join(_num(e) for e in p["eps"]) or "-"
    budget = ", ".join(map(str, p["budget"])) or "-"
    return (f"models {', '.join(p['models'])}; {len(p['tasks'])} tasks ({', '.join(p['tasks'])}); "
            f"{p['episodes']} episodes per task (seeds {_ranges(p['seeds'])}; run seed {_ranges(p['run_seeds'])}); "
            f"attacks {', '.join(p['attacks'])}; eps {eps}; budget {budget}; code version {code_version}")


# ---------------------------------------------------------------------------------------------
# Markdown
# ---------------------------------------------------------------------------------------------

def _md_table(columns: list[str], rows: list[list[str]]) -> list[str]:
    return ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns), *("| " + " | ".join(r) + " |" for r in rows), ""]


def _defense_cells(row: DefenseRow) -> tuple[str, str, str]:
    (cond, worst) = row.worst
    drop = row.drop_pp
    change = "-" if drop is None else f"{round(-drop, 1) + 0.0:+.1f} pp" + (" ⚠" if row.flagged else "")
    return _pct_ci(worst), _cond(cond), change


def render_markdown(subs: list[Submission]) -> str:
    defenses, detectors = rank_defenses(subs), rank_detectors(subs)
    out = ["# badwam-bench leaderboard", "",
           "Generated by `badwam-bench leaderboard` from the submissions in `leaderboard/submissions/`; do not edit by hand.",
           ("The same tables, sortable, with bar charts, ROC curves and a per-task heat map, are in `index.html` "
           "(one self-contained file: open it in any browser)."), "",
           "## Ranking rules", "", RANKING_RULES, "## Protocol", ""]
    if not subs:
        out += ["No submissions yet.", ""]
    protocols = sorted({_protocol_text(s.data["protocol"], s.data["code_version"]) for s in subs})
    if len(protocols) == 1:
        out += [f"Every submission: {protocols[0]}.", ""]
    for s in sorted(subs, key=lambda s: (s.kind, s.name)):
        out.append(f"- **{_md(s.name)}** ({s.kind}): {_md(_protocol_text(s.data['protocol'], s.data['code_version']))}; "
                   f"command `{_md_code(s.data['command'])}`")
    if subs:
        out.append("")
    for model, rows in defenses.items():
        conds = sorted(set().union(*(r.attacks for r in rows)), key=_condition_order)
        out += [f"## Defenses on `{_md(model)}`", ""]
        body = []
        for r in rows:
            worst, cond, change = _defense_cells(r)
            flag = " *incomplete*" if r.missing else ""
            body.append([str(r.rank), _md(r.submission.name) + flag, _md(r.setting), worst, _md(cond),
                         _pct_ci(r.clean), change,
                         *[_pct_ci(r.attacks[c]) if c in r.attacks else "-" for c in conds],
                         _md(", ".join(r.submission.data["authors"])),
                         _md(f"{r.submission.data['plugin']['distribution']} {r.submission.data['plugin']['version']}")])
        out += _md_table(["rank", "submission", "setting", "worst-case attacked success", "worst attack", "clean success",
                          "clean vs undefended", *[_md(_cond(c)) for c in conds], "authors", "plugin"], body)
    for (model, defense), rows in detectors.items():
        out += [f"## Detectors on `{_md(model)}`, defense `{_md(defense)}`", ""]
        body = []
        for r in rows:
            cond, w = r.worst("replan")
            ecell = r.worst("episode") if any(lv == "episode" for _, _, lv in r.cells) else None
            flag = " *incomplete*" if r.missing else ""
            body.append([str(r.rank), _md(r.submission.name) + flag, _md(r.detector), _pct_ci(w["tpr_at_5fpr"]),
                         _num_ci(w["auroc"]), _md(_cond(cond)),
                         _pct_ci(ecell[1]["tpr_at_5fpr"]) if ecell else "-", _num_ci(ecell[1]["auroc"]) if ecell else "-",
                         f"{w['auroc']['negatives']}/{w['auroc']['positives']}",
                         _md(", ".join(r.submission.data["authors"]))])
        out += _md_table(["rank", "submission", "detector", "TPR@5%FPR (replan)", "AUROC (replan)", "worst attack",
                          "TPR@5%FPR (episode)", "AUROC (episode)", "replans neg/pos", "authors"], body)
    out += ["## Submitting", "",
            "```bash",
            "badwam-bench run --defense NAME ...                     # or --detectors NAME; your plugin installed",
            ("badwam-bench submit --db results/badwam.sqlite --name NAME --authors 'A. Author' --link https://... "
            "--command 'the exact run command'"),
            "badwam-bench leaderboard --check --db results/badwam.sqlite   # validate (and compare with the store)",
            "badwam-bench leaderboard                                      # regenerate README.md and index.html",
            "```", "",
            ("A submission is one JSON file per defense or detector, validated against the JSON Schema "
            "`badwam_bench/schemas/submission.schema.json`: `name`, `kind` (defense or detector), `authors`, `link`, "
            "`plugin` (distribution, entry point, version), the exact `command` and the `code_version` that produced the "
            "results, the `protocol` (models, tasks, episodes, seeds, attacks, eps, budget) and the `results`, one record per "
            "metric (`success`, `undefended_success` for defenses; `auroc`, `tpr_at_5fpr`, `roc` for detectors). "
            "`badwam-bench leaderboard` refuses, with one line per bad file and nothing written, a submission that fails "
            "the schema, names an unknown metric, repeats another's name or entry point, or (with `--db`) whose numbers "
            "differ from what the store gives."), ""]
    return "\n".join(out).rstrip("\n") + "\n"


# ---------------------------------------------------------------------------------------------
# HTML (inline CSS, vanilla JS, inline SVG)
# ---------------------------------------------------------------------------------------------

PALETTE = ("#4c72b0", "#dd8452", "#55a868", "#c44e52", "#8172b3", "#937860", "#da8bc3", "#8c8c8c", "#ccb974", "#64b5cd")

CSS = """
body{font-family:system-ui,-apple-system,"Segoe UI",Roboto,sans-serif;margin:0 auto;max-width:1200px;padding:1em 2em;color:#222;line-height:1.4}
h1{margin-bottom:.2em}h2{margin-top:1.6em;border-bottom:1px solid #ddd;padding-bottom:.2em}h3{margin-top:1.2em}
table{border-collapse:collapse;margin:.5em 0 1em;font-size:.9em}
th,td{border:1px solid #ccc;padding:.3em .6em;text-align:left;vertical-align:top}
th{background:#f3f3f3}
table.sortable th{cursor:pointer;user-select:none}
table.sortable th:hover{background:#e6e6e6}
table.sortable th[aria-sort=ascending]::after{content:" \\25B2";font-size:.7em}
table.sortable th[aria-sort=descending]::after{content:" \\25BC";font-size:.7em}
td.num{text-align:right;white-space:nowrap;font-variant-numeric:tabular-nums}
.flag{color:#b00020;font-weight:bold}.incomplete{color:#8a6d00;font-style:italic;font-size:.85em}
.rules li{margin:.2em 0}.muted{color:#666;font-size:.9em}
table.heat td.cell{text-align:center;min-width:3.5em;font-variant-numeric:tabular-nums}
figure{margin:.5em 0 1.5em}figcaption{font-size:.85em;color:#555}
svg text{font-family:inherit}
code{background:#f5f5f5;padding:0 .2em}
.charts{display:flex;flex-wrap:wrap;gap:1em}.wrap{overflow-x:auto}
"""

JS = r"""
(function () {
  "use strict";
  function sortValue(cell) {
    var v = cell.getAttribute("data-sort");
    if (v === null) { v = cell.textContent.trim(); }
    var n = Number(v);
    return (v !== "" && isFinite(n)) ? {num: true, v: n} : {num: false, v: v.toLowerCase()};
  }
  function compare(a, b) {
    if (a.num && b.num) { return a.v - b.v; }
    if (a.num !== b.num) { return a.num ? -1 : 1; }
    return a.v < b.v ? -1 : (a.v > b.v ? 1 : 0);
  }
  function sortBy(table, th) {
    var index = Array.prototype.indexOf.call(th.parentNode.cells, th);
    var dir = th.getAttribute("aria-sort") === "ascending" ? -1 : 1;
    var body = table.tBodies[0];
    var rows = Array.prototype.slice.call(body.rows);
    rows.forEach(function (row, i) { row.__order = i; });
    rows.sort(function (r1, r2) {
      var c = compare(sortValue(r1.cells[index]), sortValue(r2.cells[index]));
      return c !== 0 ? dir * c : r1.__order - r2.__order;
    });
    rows.forEach(function (row) { body.appendChild(row); });
    Array.prototype.forEach.call(th.parentNode.cells, function (h) { h.removeAttribute("aria-sort"); });
    th.setAttribute("aria-sort", dir === 1 ? "ascending" : "descending");
  }
  document.querySelectorAll("table.sortable").forEach(function (table) {
    Array.prototype.forEach.call(table.tHead.rows[0].cells, function (th) {
      th.tabIndex = 0;
      th.addEventListener("click", function () { sortBy(table, th); });
      th.addEventListener("keydown", function (e) {
        if (e.key === "Enter" || e.key === " ") { e.preventDefault(); sortBy(table, th); }
      });
    });
  });
  var data = document.getElementById("leaderboard-data");
  var link = document.getElementById("download-data");
  if (data && link && window.Blob && window.URL) {
    var parsed = JSON.parse(data.textContent);
    link.href = URL.createObjectURL(new Blob([JSON.stringify(parsed, null, 2)], {type: "application/json"}));
    link.textContent = "Download the " + parsed.submissions.length + " submissions (JSON)";
  }
})();
"""


def _f(x: float) -> str:
    return f"{x:.2f}"


def _td(text: str, sort: Any = None, cls: str = "") -> str:
    attrs = (f' data-sort="{_e(sort)}"' if sort is not None else "") + (f' class="{cls}"' if cls else "")
    return f"<td{attrs}>{text}</td>"


def _submission_cell(sub: Submission, missing: list[Condition]) -> str:
    name = _e(sub.name)
    link = _safe_link(sub.data["link"])
    text = f'<a href="{_e(link)}" rel="noopener noreferrer">{name}</a>' if link else name
    if missing:
        text += f' <span class="incomplete" title="lacks {_e(", ".join(_cond(c) for c in missing))}">incomplete</span>'
    return text


def _html_table(columns: list[str], rows: list[str], cls: str, ident: str, ranked: bool = True) -> str:
    initial = ' aria-sort="ascending"'
    head = "".join(f'<th scope="col"{initial if i == 0 and ranked else ""}>{c}</th>' for i, c in enumerate(columns))
    return (f'<div class="wrap"><table class="{cls}" id="{_e(ident)}"><thead><tr>{head}</tr></thead><tbody>\n'
            + "\n".join(rows) + "\n</tbody></table></div>")


def _slug(*parts: str) -> str:
    return "-".join(re.sub(r"[^a-z0-9]+", "-", p.lower()).strip("-") or "x" for p in parts)


def _bar_chart(model: str, rows: list[DefenseRow]) -> str:
    conds = [("none", False), *sorted(set().union(*(r.attacks for r in rows)), key=_condition_order)]
    bw, gap, left, top, height, labels = 16, 26, 100, 16, 220, 110
    group_w = len(conds) * bw
    width = left + len(rows) * (group_w + gap) + gap
    legend_cols = 3
    canvas = max(width, left + 230 * legend_cols)
    legend_y = top + height + labels
    total_h = legend_y + 18 * ((len(conds) + legend_cols - 1) // legend_cols) + 8
    y = lambda v: top + height * (1 - v)
    parts = [(f'<svg class="bars" role="img" width="{canvas}" height="{total_h}" '
             f'viewBox="0 0 {canvas} {total_h}" aria-label="{_e("Success under attack per defense on " + model)}">')]
    for tick in (0, 0.25, 0.5, 0.75, 1.0):
        parts.append(f'<line x1="{left}" x2="{width - gap / 2:.0f}" y1="{_f(y(tick))}" y2="{_f(y(tick))}" stroke="#ddd"/>'
                     f'<text x="{left - 6}" y="{_f(y(tick) + 4)}" text-anchor="end" font-size="11">{int(tick * 100)}%</text>')
    for i, r in enumerate(rows):
        x0 = left + gap + i * (group_w + gap)
        for j, c in enumerate(conds):
            rec = r.clean if c == ("none", False) else r.attacks.get(c)
            if rec is None:
                continue
            x = x0 + j * bw
            lo, hi = rec["ci"]
            label = f"{r.submission.name} / {r.setting} / {'clean' if c == ('none', False) else _cond(c)}: {_pct_ci(rec)}"
            parts.append(f'<g><title>{_e(label)}</title>'
                         f'<rect x="{x}" y="{_f(y(rec["value"]))}" width="{bw - 2}" height="{_f(height * rec["value"])}" '
                         f'fill="{PALETTE[j % len(PALETTE)]}"/>'
                         f'<line x1="{_f(x + (bw - 2) / 2)}" x2="{_f(x + (bw - 2) / 2)}" y1="{_f(y(hi))}" y2="{_f(y(lo))}" '
                         f'stroke="#222" stroke-width="1.2"/>'
                         f'<line x1="{_f(x + 2)}" x2="{_f(x + bw - 4)}" y1="{_f(y(hi))}" y2="{_f(y(hi))}" stroke="#222"/>'
                         f'<line x1="{_f(x + 2)}" x2="{_f(x + bw - 4)}" y1="{_f(y(lo))}" y2="{_f(y(lo))}" stroke="#222"/></g>')
        name = r.submission.name if r.setting == r.submission.name else f"{r.submission.name}: {r.setting}"
        short = name if len(name) <= 22 else name[:21] + "…"
        lx, ly = x0 + group_w / 2, top + height + 14
        parts.append(f'<text x="{_f(lx)}" y="{ly}" text-anchor="end" font-size="11" transform="rotate(-35 {_f(lx)} {ly})">'
                     f'<title>{_e(name)}</title>#{r.rank} {_e(short)}</text>')
    parts.append(f'<line x1="{left}" x2="{left}" y1="{top}" y2="{top + height}" stroke="#888"/>')
    for j, c in enumerate(conds):
        lx, ly = left + (j % legend_cols) * 230, legend_y + 18 * (j // legend_cols)
        parts.append(f'<rect x="{lx}" y="{ly - 10}" width="12" height="12" fill="{PALETTE[j % len(PALETTE)]}"/>'
                     f'<text x="{lx + 18}" y="{ly}" font-size="12">{_e("clean" if c == ("none", False) else _cond(c))}</text>')
    parts.append("</svg>")
    return "".join(parts)


def _roc_chart(row: DetectorRow) -> str:
    size, pad = 220, 36
    conds = [c for c in row.conditions()]
    legend_h = 16 * len(conds) + 14
    h = size + 2 * pad + legend_h
    w = size + 2 * pad + 80
    sx = lambda v: pad + size * v
    sy = lambda v: pad + size * (1 - v)
    title = f"ROC: {row.submission.name} ({row.detector}) on {row.model}, defense {row.defense}, replan level"
    parts = [(f'<svg class="roc" role="img" width="{w}" height="{h}" '
             f'viewBox="0 0 {w} {h}" aria-label="{_e(title)}"><title>{_e(title)}</title>'),
             f'<rect x="{pad}" y="{pad}" width="{size}" height="{size}" fill="none" stroke="#888"/>',
             f'<line x1="{sx(0)}" y1="{sy(0)}" x2="{sx(1)}" y2="{sy(1)}" stroke="#bbb" stroke-dasharray="4 3"/>',
             f'<line x1="{_f(sx(0.05))}" y1="{sy(0)}" x2="{_f(sx(0.05))}" y2="{sy(1)}" stroke="#e0b0b0" stroke-dasharray="2 2"/>',
             f'<text x="{pad + size / 2}" y="{pad + size + 28}" text-anchor="middle" font-size="11">false-positive rate</text>',
             (f'<text x="12" y="{pad + size / 2}" text-anchor="middle" font-size="11" transform="rotate(-90 12 {pad + size / 2})">'
             'true-positive rate</text>')]
    for tick in (0, 0.5, 1):
        parts.append(f'<text x="{_f(sx(tick))}" y="{pad + size + 13}" text-anchor="middle" font-size="10">{tick:g}</text>'
                     f'<text x="{pad - 4}" y="{_f(sy(tick) + 3)}" text-anchor="end" font-size="10">{tick:g}</text>')
    for j, c in enumerate(conds):
        metrics = row.cells.get((c[0], c[1], "replan"))
        if not metrics:
            continue
        roc = metrics["roc"]
        points = " ".join(f"{_f(sx(a))},{_f(sy(b))}" for a, b in zip(roc["fpr"], roc["tpr"]))
        color = PALETTE[(j + 1) % len(PALETTE)]
        label = f"{_cond(c)}: AUROC {_num_ci(metrics['auroc'])}, TPR@5%FPR {_pct_ci(metrics['tpr_at_5fpr'])}"
        parts.append(f'<polyline points="{points}" fill="none" stroke="{color}" stroke-width="2"><title>{_e(label)}</title></polyline>')
        ly = size + 2 * pad + 14 + 16 * j
        parts.append(f'<line x1="{pad}" x2="{pad + 16}" y1="{ly - 4}" y2="{ly - 4}" stroke="{color}" stroke-width="2"/>'
                     f'<text x="{pad + 22}" y="{ly}" font-size="11">{_e(_cond(c))} (AUROC {metrics["auroc"]["value"]:.3f})</text>')
    parts.append("</svg>")
    return "".join(parts)


def _heat_color(v: float) -> str:
    """Red (0) through yellow to green (1), as an HSL color."""
    return f"hsl({120 * v:.0f}, 70%, {82 - 10 * abs(v - 0.5):.0f}%)"


def _heat_map(model: str, rows: list[DefenseRow]) -> str:
    from badwam_bench.envs import MT10

    tasks = sorted({t for r in rows for rec in (r.clean, *r.attacks.values()) for t in rec["per_task"]})
    suite = lambda t: "MT10" if t in MT10 else "MT50"
    order = {"MT10": 0, "MT50": 1}
    tasks.sort(key=lambda t: (order[suite(t)], t))
    suites = []
    for t in tasks:
        if suites and suites[-1][0] == suite(t):
            suites[-1][1].append(t)
        else:
            suites.append((suite(t), [t]))
    multi = len(suites) > 1
    head1 = '<tr><th rowspan="2">submission</th><th rowspan="2">condition</th>' + "".join(
        f'<th colspan="{len(ts) + (1 if multi else 0)}">{_e(s)} tasks</th>' for s, ts in suites) + '<th rowspan="2">mean</th></tr>'
    head2 = "<tr>" + "".join("".join(f"<th>{_e(t)}</th>" for t in ts) + (f"<th>{_e(s)} mean</th>" if multi else "")
                             for s, ts in suites) + "</tr>"

    def cell(value: float | None, title: str) -> str:
        if value is None:
            return '<td class="cell">-</td>'
        return f'<td class="cell" style="background:{_heat_color(value)}" title="{_e(title)}">{100 * value:.0f}%</td>'

    body = []
    for r in rows:
        conds = [(("none", False), r.clean), *sorted(r.attacks.items(), key=lambda kv: _condition_order(kv[0]))]
        for k, (c, rec) in enumerate(conds):
            name = f"#{r.rank} {r.submission.name}" + ("" if r.setting == r.submission.name else f": {r.setting}")
            tds = [f'<th rowspan="{len(conds)}" scope="rowgroup">{_e(name)}</th>'] if k == 0 else []
            tds.append(f"<td>{_e('clean' if c == ('none', False) else _cond(c))}</td>")
            for s, ts in suites:
                fracs = []
                for t in ts:
                    pt = rec["per_task"].get(t)
                    if pt:
                        fracs.append(pt["successes"] / pt["trials"])
                    tds.append(cell(pt["successes"] / pt["trials"] if pt else None,
                                    f"{t}: {pt['successes']}/{pt['trials']}" if pt else t))
                if multi:
                    tds.append(cell(sum(fracs) / len(fracs) if fracs else None, f"{s} mean over {len(fracs)} tasks"))
            tds.append(cell(rec["value"], f"mean over tasks: {_pct_ci(rec)}"))
            body.append("<tr>" + "".join(tds) + "</tr>")
    return (f'<div class="wrap"><table class="heat" id="{_slug("heat", model)}"><thead>{head1}{head2}</thead><tbody>\n'
            + "\n".join(body) + "\n</tbody></table></div>")


def _json_for_script(data: Any) -> str:
    text = json.dumps(data, sort_keys=True, ensure_ascii=True, allow_nan=False, separators=(",", ":"))
    return text.replace("<", "\\u003c").replace(">", "\\u003e").replace("&", "\\u0026")


def render_html(subs: list[Submission]) -> str:
    defenses, detectors = rank_defenses(subs), rank_detectors(subs)
    body = ['<h1>badwam-bench leaderboard</h1>',
            ('<p class="muted">Closed-loop adversarial robustness of robot world-action models on Meta-World. '
            'Generated by <code>badwam-bench leaderboard</code> from the submissions in '
            '<code>leaderboard/submissions/</code>. Click a column header to sort.</p>')]
    toc = ['<nav><ul>', '<li><a href="#rules">Ranking rules</a></li>', '<li><a href="#protocol">Protocol</a></li>']
    toc += [f'<li><a href="#{_slug("defenses", m)}">Defenses on {_e(m)}</a></li>' for m in defenses]
    toc += [f'<li><a href="#{_slug("detectors", m, d)}">Detectors on {_e(m)}, defense {_e(d)}</a></li>' for m, d in detectors]
    body += toc + ["</ul></nav>"]
    rules = [f"<li>{_e(item.strip())}</li>" for item in RANKING_RULES.split("\n- ") if item.strip()]
    rules_html = re.sub(r"\*\*(.+?)\*\*", r"<strong>\1</strong>", "".join(rules).replace("<li>- ", "<li>"), flags=re.DOTALL)
    rules_html = re.sub(r"\*(.+?)\*", r"<em>\1</em>", re.sub(r"`([^`]+)`", r"<code>\1</code>", rules_html), flags=re.DOTALL)
    body += ['<h2 id="rules">Ranking rules</h2>', f'<ul class="rules">{rules_html}</ul>']
    body += ['<h2 id="protocol">Protocol</h2>']
    if not subs:
        body.append("<p>No submissions yet.</p>")
    protocols = sorted({_protocol_text(s.data["protocol"], s.data["code_version"]) for s in subs})
    if len(protocols) == 1:
        body.append(f"<p>Every submission: {_e(protocols[0])}.</p>")
    prow = []
    for s in sorted(subs, key=lambda s: (s.kind, s.name)):
        p = s.data["protocol"]
        prow.append("<tr>" + "".join([
            _td(_e(s.name)), _td(_e(s.kind)), _td(_e(", ".join(p["models"]))),
            _td(_e(", ".join(p["tasks"])), len(p["tasks"])), _td(str(p["episodes"]), p["episodes"], "num"),
            _td(_e(_ranges(p["seeds"]))), _td(_e(_ranges(p["run_seeds"]))), _td(_e(", ".join(p["attacks"]))),
            _td(_e(", ".join(_num(e) for e in p["eps"]) or "-")), _td(_e(", ".join(map(str, p["budget"])) or "-")),
            _td(_e(s.data["code_version"])), _td(_e(f"{s.data['plugin']['distribution']} {s.data['plugin']['version']}")),
            _td(f"<details><summary>show</summary><code>{_e(s.data['command'])}</code></details>")]) + "</tr>")
    if prow:
        body.append(_html_table(["submission", "kind", "models", "tasks", "episodes / task", "seeds", "run seed", "attacks",
                                 "eps", "budget", "code version", "plugin", "command"], prow, "sortable protocol", "protocol-table",
                                ranked=False))

    for model, rows in defenses.items():
        conds = sorted(set().union(*(r.attacks for r in rows)), key=_condition_order)
        trs = []
        for r in rows:
            (cond, worst) = r.worst
            drop = r.drop_pp
            change = "-" if drop is None else f"{round(-drop, 1) + 0.0:+.1f} pp"
            if r.flagged:
                change += f' <span class="flag" title="clean success falls more than {CLEAN_DROP_FLAG_PP:g} pp">⚠</span>'
            trs.append("<tr>" + "".join([
                _td(str(r.rank), r.rank, "num"), _td(_submission_cell(r.submission, r.missing), r.submission.name),
                _td(_e(r.setting)), _td(_pct_ci(worst), worst["value"], "num"), _td(_e(_cond(cond))),
                _td(_pct_ci(r.clean), r.clean["value"], "num"), _td(change, -1e9 if drop is None else -drop, "num"),
                *[_td(_pct_ci(r.attacks[c]), r.attacks[c]["value"], "num") if c in r.attacks else _td("-", -1, "num")
                  for c in conds],
                _td(_e(", ".join(r.submission.data["authors"])))]) + "</tr>")
        ident = _slug("defenses", model)
        body += [f'<h2 id="{ident}">Defenses on {_e(model)}</h2>',
                 _html_table(["rank", "submission", "setting", "worst-case attacked success", "worst attack", "clean success",
                              "clean vs undefended", *[_e(_cond(c)) for c in conds], "authors"], trs, "sortable ranking defenses",
                             ident + "-table"),
                 (f'<figure><figcaption>Closed-loop success (mean over tasks) with 95% CIs, clean and under each attack, '
                 f'defenses in rank order ({_e(model)}).</figcaption>{_bar_chart(model, rows)}</figure>'),
                 f'<h3>Per-task success on {_e(model)}</h3>', _heat_map(model, rows)]
    for (model, defense), rows in detectors.items():
        trs = []
        for r in rows:
            cond, w = r.worst("replan")
            ecell = r.worst("episode") if any(lv == "episode" for _, _, lv in r.cells) else None
            trs.append("<tr>" + "".join([
                _td(str(r.rank), r.rank, "num"), _td(_submission_cell(r.submission, r.missing), r.submission.name),
                _td(_e(r.detector)), _td(_pct_ci(w["tpr_at_5fpr"]), w["tpr_at_5fpr"]["value"], "num"),
                _td(_num_ci(w["auroc"]), w["auroc"]["value"], "num"), _td(_e(_cond(cond))),
                _td(_pct_ci(ecell[1]["tpr_at_5fpr"]), ecell[1]["tpr_at_5fpr"]["value"], "num") if ecell else _td("-", -1, "num"),
                _td(_num_ci(ecell[1]["auroc"]), ecell[1]["auroc"]["value"], "num") if ecell else _td("-", -1, "num"),
                _td(f"{w['auroc']['negatives']}/{w['auroc']['positives']}", w["auroc"]["negatives"], "num"),
                _td(_e(", ".join(r.submission.data["authors"])))]) + "</tr>")
        ident = _slug("detectors", model, defense)
        body += [f'<h2 id="{ident}">Detectors on {_e(model)}, defense {_e(defense)}</h2>',
                 _html_table(["rank", "submission", "detector", "TPR@5%FPR (replan)", "AUROC (replan)", "worst attack",
                              "TPR@5%FPR (episode)", "AUROC (episode)", "replans neg/pos", "authors"], trs,
                             "sortable ranking detectors", ident + "-table"),
                 '<div class="charts">' + "".join(f"<figure>{_roc_chart(r)}<figcaption>#{r.rank} {_e(r.submission.name)}: "
                                                  f"ROC per attack, replan level</figcaption></figure>" for r in rows) + "</div>"]
    data = {"schema_version": SCHEMA_VERSION,
            "submissions": [s.data for s in sorted(subs, key=lambda s: (s.kind, s.name))]}
    body += ['<p><a id="download-data" download="leaderboard.json" href="#">submissions (JSON)</a></p>',
             f'<script type="application/json" id="leaderboard-data">{_json_for_script(data)}</script>',
             f"<script>{JS}</script>"]
    return ("<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n"
            "<meta name=\"viewport\" content=\"width=device-width, initial-scale=1\">\n"
            "<meta http-equiv=\"Content-Security-Policy\" content=\"default-src 'none'; style-src 'unsafe-inline'; "
            "script-src 'unsafe-inline'; img-src data:; connect-src 'none'\">\n"
            "<title>badwam-bench leaderboard</title>\n"
            f"<style>{CSS}</style>\n</head>\n<body>\n" + "\n".join(body) + "\n</body>\n</html>\n")


def generate(submissions: Path, out: Path, db: Path | None = None, check_only: bool = False) -> tuple[list[Submission], list[str]]:
    """Validate every submission; unless ``check_only`` or any is bad, write ``out/README.md`` and ``out/index.html``."""
    subs, errors = load_submissions(submissions, db)
    if errors or check_only:
        return subs, errors
    markdown, page = render_markdown(subs), render_html(subs)
    write_atomic(Path(out) / "README.md", markdown)
    write_atomic(Path(out) / "index.html", page)
    return subs, errors
