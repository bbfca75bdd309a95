"""Validating submissions: the JSON Schema, the protocol, internal consistency, and (with ``--db``) the store's numbers."""

from __future__ import annotations

import json
import re
from dataclasses import astuple, dataclass
from functools import cache
from pathlib import Path
from typing import Any

from badwam_bench.errors import BadInputError
from badwam_bench.leaderboard.protocol import (FUTURE_ATTACKS, SCHEMA_VERSION, SUITES, WHITE_BOX_ATTACKS, Cascade,
                                               Condition, RequiredRun, describe, required_records, required_runs)
from badwam_bench.leaderboard.loading import load_json
from badwam_bench.leaderboard.records import decode, describe_record, record_key

SCHEMA_PATH = Path(__file__).resolve().parent.parent / "schemas" / "submission.schema.json"
TOLERANCE = 1.5e-6
"""Two numbers match "to rounding" when they differ by at most this (submissions store 6 decimals)."""
NAME = re.compile(r"[a-z0-9]+(\.[0-9]+)?(-[a-z0-9]+(\.[0-9]+)?)*")
"""An entry name: lower-case words joined by '-' (a word may end in a decimal, as in joint-at-eps0.01). Checked with
``fullmatch``: the schema's ``$`` would also let a trailing newline through."""


@cache
def schema() -> dict[str, Any]:
    return json.loads(SCHEMA_PATH.read_text(encoding="utf-8"))


@cache
def _validator() -> Any:
    import jsonschema

    return jsonschema.Draft202012Validator(schema())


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

    @property
    def seeds(self) -> list[int]:
        return self.data["protocol"]["seeds"]

    def outcomes(self, record: dict[str, Any]) -> dict[tuple[str, int], bool]:
        return decode(record["outcomes"], self.seeds)


SHORT = 60
"""Longest a value or a rule is quoted in an error line."""
QUOTED_BY_MESSAGE = {"required", "additionalProperties", "dependentRequired", "unevaluatedProperties", "propertyNames"}
"""Rules whose jsonschema message already names the field (the instance is the whole object around it)."""
CHOICES = {"type", "const", "enum"}


def _short(value: Any, limit: int = SHORT) -> str:
    """``value`` as JSON on one line, cut to about ``limit`` characters (a long string says how long it was)."""
    text = json.dumps(value, ensure_ascii=True, sort_keys=True, default=str)
    if len(text) <= limit:
        return text
    size = f" ({len(value)} characters)" if isinstance(value, str) else ""
    return text[:limit - 3] + "..." + size


def _path(error: Any) -> str:
    return "/".join(str(p) for p in error.absolute_path) or "top level"


def _allowed(errors: list[Any]) -> tuple[str, list[Any]] | None:
    """The merged rule when each branch of a oneOf/anyOf refuses the same field alike: by type, or by const/enum."""
    kinds = {"type" if e.validator == "type" else "enum" for e in errors}
    if len(kinds) > 1:
        return None
    merged: list[Any] = []
    for e in errors:
        values = e.validator_value if e.validator != "const" else [e.validator_value]
        for v in values if isinstance(values, list) else [values]:
            if v not in merged:
                merged.append(v)
    return kinds.pop(), merged


def _innermost(error: Any) -> tuple[Any, tuple[str, Any] | None]:
    """Down through oneOf/anyOf to the error in the branch the instance nearly fits (the one with fewest errors),
    with the merged rule when every branch refuses that field by type/const/enum (a record's ``metric``, a null ``ci``).

    ``best_match`` stops at the oneOf when two branches fail alike (a strength check and a success record both refuse
    a string ``value``), which is how an error used to quote the whole record instead of its field."""
    from jsonschema.exceptions import relevance

    merged = None
    while error.context:
        branches: dict[Any, list[Any]] = {}
        for e in error.context:
            branches.setdefault(e.relative_schema_path[0], []).append(e)
        chosen = max(min(branches.values(), key=len), key=relevance)
        same = [next((e for e in errs if e.absolute_path == chosen.absolute_path and e.validator in CHOICES), None)
                for errs in branches.values()]
        merged = _allowed(same) if len(branches) > 1 and all(e is not None for e in same) else None
        error = chosen
    return error, merged


def _schema_error(data: Any) -> str | None:
    """One line: where the schema refuses (the record, for a result), the bad field's path, its value and the rule."""
    from jsonschema.exceptions import relevance

    # best_match's own first pick (the shallowest, strongest error); _innermost does its descent branch by branch
    top = max(_validator().iter_errors(data), key=relevance, default=None)
    if top is None:
        return None
    where = _path(top)
    error, merged = _innermost(top)
    if error.validator in QUOTED_BY_MESSAGE:
        message = error.message if len(error.message) <= 2 * SHORT else error.message[:2 * SHORT - 3] + "..."
        field = _path(error)
        what = message if field == where else f"{field}: {message}"
    else:
        rule, expected = merged or (error.validator, error.validator_value)
        field = _path(error)
        what = (f"{_short(error.instance)} breaks" if field == where else f"{field} is {_short(error.instance)}, which breaks")
        what += f" the rule {rule} {_short(expected, 2 * SHORT)}"
    return f"fails the schema at {where}: {what}".replace("\n", " ")


def _protocol_problem(data: dict[str, Any]) -> str | None:
    """The protocol must be one this code publishes: its fields and its models (``_records_problem`` checks the rest)."""
    p = data["protocol"]
    suite = SUITES[p["name"]]
    expected = describe(suite)
    for field, value in {**expected, "max_steps": expected.get("max_steps")}.items():
        if p.get(field) != value:
            return f"protocol {field} {p.get(field)!r} is not protocol v3 {suite.name}'s {value!r}"
    kind = data["kind"]
    if kind in ("defense", "detector") and sorted(p["models"]) != sorted(suite.models):
        return f"protocol models {p['models']} must be {sorted(suite.models)} for a {kind} under protocol {suite.name}"
    if kind == "model" and p["models"] != [data["plugin"]["entry_point"]]:
        return f"protocol models {p['models']} must be the model itself, [{data['plugin']['entry_point']!r}]"
    return None


FREE_TEXT_LIMIT = 200
"""Most characters of the short free-text fields the schema leaves unbounded (each appears on every page)."""


def _free_text_problem(data: dict[str, Any]) -> str | None:
    """code_version and the plugin's names are free text: the pages escape them, and only their length is bounded."""
    fields = {"code_version": data["code_version"],
              **{f"plugin/{k}": v for k, v in sorted(data["plugin"].items()) if isinstance(v, str)}}
    for field, value in fields.items():
        if len(value) > FREE_TEXT_LIMIT:
            return f"{field} is {len(value)} characters long; it may hold at most {FREE_TEXT_LIMIT}"
    return None


ROC_TOLERANCE = 1e-4
"""How far a detection record's AUROC and TPR may sit from what its own ROC points give (the points keep 5 decimals)."""


def _roc_problem(r: dict[str, Any]) -> str | None:
    """A detection record's AUROC and TPR@5%FPR, recomputed from its own ROC corner points, must be the ones it states."""
    from sklearn.metrics import auc

    from badwam_bench.results.metrics import MAX_FPR

    fpr, tpr = r["roc"]["fpr"], r["roc"]["tpr"]
    if len(fpr) != len(tpr):
        return "roc fpr and tpr have different lengths"
    if len(fpr) < 2 or (fpr[0], tpr[0]) != (0.0, 0.0) or (fpr[-1], tpr[-1]) != (1.0, 1.0) or \
            any(b < a for a, b in zip(fpr, fpr[1:])) or any(b < a for a, b in zip(tpr, tpr[1:])):
        return "roc is not a curve from (0, 0) to (1, 1) with non-decreasing fpr and tpr"
    area = float(auc(fpr, tpr))
    if abs(area - r["auroc"]) > ROC_TOLERANCE:
        return f"auroc {r['auroc']} is not the area under its own roc points ({area:.6f})"
    operating = max(t for f, t in zip(fpr, tpr) if f <= MAX_FPR + 1e-9)
    if abs(operating - r["tpr"]) > ROC_TOLERANCE:
        return f"tpr {r['tpr']} is not its own roc points' TPR at {MAX_FPR:.0%} FPR ({operating:.6f})"
    return None


def _code_version_problem(data: dict[str, Any]) -> str | None:
    """A board ranks results of the code that builds it: a store key carries the code version, so another version's
    numbers were computed by other code (and a made-up one by none)."""
    from badwam_bench.version import CODE_VERSION

    if data["code_version"] != CODE_VERSION:
        return (f"code_version {data['code_version']!r} is not this code's {CODE_VERSION!r}; rerun the entry's protocol "
                f"with this code (badwam-bench submit --run)")
    return None


def first_problem(data: Any) -> str | None:
    """The first thing wrong with one submission on its own (version, schema, protocol, consistency), or None."""
    if not isinstance(data, dict):
        return f"fails the schema at top level: expected an object, got {type(data).__name__}"
    version = data.get("schema_version")
    if version != SCHEMA_VERSION:
        return (f"schema_version {version!r} is not {SCHEMA_VERSION}: protocol v3 needs per-episode results under one "
                f"threat model for every entry (warm and 64-step apgd included); rerun the protocol's runs and regenerate it with `badwam-bench submit`")
    problem = _schema_error(data)
    if problem:
        return problem
    if not NAME.fullmatch(data["name"]):
        return f"name {data['name']!r} is not lower-case words joined by '-' (such as 'my-defense')"
    problem = _free_text_problem(data)
    if problem:
        return problem
    problem = _code_version_problem(data) or _protocol_problem(data)
    if problem:
        return problem
    kind, results, p = data["kind"], data["results"], data["protocol"]
    runs = claimed_runs(data)
    problem = _records_problem(data, runs)
    if problem:
        return problem
    seen = set()
    for i, r in enumerate(results):
        key = record_key(r)
        if key in seen:
            return f"results[{i}] repeats {describe_record(r)}"
        seen.add(key)
        for field in ("ci", "auroc_ci", "tpr_ci"):
            if r.get(field) is not None and r[field][0] > r[field][1]:
                return f"results[{i}] ({describe_record(r)}): {field} {r[field]} has its lower end above its upper end"
        if "outcomes" in r:
            problem = _outcomes_problem(r, p, data["mode"])
            if problem:
                return f"results[{i}] ({describe_record(r)}): {problem}"
        problem = _roc_problem(r) if r["metric"] == "detection" else None
        if problem:
            return f"results[{i}] ({describe_record(r)}): {problem}"
    if data["mode"] == "cascade" and kind != "detector":
        problem = _cascade_problem(data, runs)
        if problem:
            return problem
    return _protected_problem(results)


def _protected_problem(results: list[dict[str, Any]]) -> str | None:
    """An episode the evading attack left successful is protected by definition: a protected record whose outcomes
    drop one claims an alarm rate its own attack contradicts."""
    success = {record_key({**r, "metric": "protected"}): r for r in results if r["metric"] == "attack_success"}
    for i, r in enumerate(results):
        if r["metric"] != "protected":
            continue
        attack = success.get(record_key({**r, "detector": ""}))
        if attack is None:
            continue  # its missing attack_success record is _records_problem's
        for task, bits in r["outcomes"].items():
            if any(a == "1" and b != "1" for a, b in zip(attack["outcomes"].get(task, ""), bits)):
                return (f"results[{i}] ({describe_record(r)}): an episode of {task} that the evading attack left "
                        f"successful is not counted as protected")
    return None


def _condition(c: dict[str, Any]) -> tuple:
    return c["model"], c["attack"], c["adaptive"], c["evade"], c["track"]


def claimed_runs(data: dict[str, Any]) -> list[RequiredRun]:
    """The protocol's runs for this entry (with the optional checks), as ``submit`` derives them, for the variant
    the entry's own conditions claim: a model that imagines a future, a detector a white-box attack can evade. It
    reads the JSON alone, so a board validates without the plugins; publishing checks the claim against the
    installed plugins (``verify.installed_problem``)."""
    kind, name, p = data["kind"], data["plugin"]["entry_point"], data["protocol"]
    claimed = {_condition(c) for c in p["conditions"]}

    def future(model: str) -> bool:
        return any(m == model and a in FUTURE_ATTACKS for m, a, *_ in claimed)

    def diff(detector: str) -> bool:
        return any(a in WHITE_BOX_ATTACKS and e == detector for _, a, _, e, _ in claimed)

    return required_runs(kind, name, SUITES[p["name"]], optional=True, exposes_future=future, differentiable=diff)


def _what(run: RequiredRun, record: dict[str, Any]) -> str:
    """What a submission lacks without ``record``, in words."""
    c = run.condition
    if record["metric"] == "detection":
        return f"the {record['level']}-level detection on {run.model} {c.label()}; a detector needs both levels"
    if record["metric"] == "protected":
        return f"the protected rate of {run.model} {c.label()}, the detector's rank"
    if run.metric == "attack_success":
        return f"the attack success of {run.model} {c.label()}, a protocol condition"
    if run.metric == "undefended_success":
        return f"{run.model}'s undefended clean run, a protocol record"
    if run.metric == "strength_check":
        params = "".join(f" {k}={v}" for k, v in run.params) + (" (adaptive)" if c.adaptive else "")
        return f"{run.model} {c.attack}{params}, a required white-box strength check"
    return f"{run.model} {c.label()}, a protocol condition"


def _expected(runs: list[RequiredRun]) -> tuple[set[tuple], dict[tuple, tuple[str, str]], set[tuple]]:
    """What the protocol requires of this entry: (conditions, required record keys -> (track, what is missing without
    it), optional record keys)."""
    conditions = {(r.model, *astuple(r.condition)) for r in runs if r.metric not in ("strength_check", "undefended_success")}
    required: dict[tuple, tuple[str, str]] = {}
    optional: set[tuple] = set()
    for run in runs:
        for record in required_records(run):
            if run.optional:
                optional.add(record_key(record))
            else:
                required[record_key(record)] = (run.condition.track, _what(run, record))
    return conditions, required, optional


def _records_problem(data: dict[str, Any], runs: list[RequiredRun]) -> str | None:
    """The conditions and records must be exactly the protocol's: none dropped, none added, each in its track."""
    conditions, required, optional = _expected(runs)
    claimed = [_condition(c) for c in data["protocol"]["conditions"]]
    for c in claimed:
        if c not in conditions:
            return f"protocol conditions hold {c[0]} {Condition(*c[1:4]).label()}, which protocol v3 does not ask of a {data['kind']}"
    for c in sorted(conditions - set(claimed)):
        return f"protocol conditions lack {c[0]} {Condition(*c[1:4]).label()} ({c[4]} track), a protocol v3 condition"
    if len(claimed) != len(set(claimed)):
        return "protocol conditions repeat a condition"
    for i, r in enumerate(data["results"]):
        key = record_key(r)
        if key not in required and key not in optional:
            return f"results[{i}] ({describe_record(r)}) is not a record protocol v3 asks of a {data['kind']}"
        track = required[key][0] if key in required else "white-box"
        if r.get("track") != track:
            return f"results[{i}] ({describe_record(r)}) has track {r.get('track')!r}; the protocol puts it in {track!r}"
    have = {record_key(r) for r in data["results"]}
    missing = [what for key, (_, what) in required.items() if key not in have]
    return f"results lack {missing[0]}" if missing else None


def _outcomes_problem(r: dict[str, Any], p: dict[str, Any], mode: str) -> str | None:
    """A record's outcome strings must cover the protocol, and its value, CI and episodes must be theirs."""
    outcomes = r["outcomes"]
    bad = next((b for b in outcomes.values() if not re.fullmatch("[01-]+", b)), None)
    if bad is not None:
        return f"outcome string {bad!r} holds characters other than 0, 1 and - (not run)"
    if sorted(outcomes) != sorted(p["tasks"]) or any(len(b) != len(p["seeds"]) for b in outcomes.values()):
        return f"outcomes must hold one character per seed ({len(p['seeds'])}) for each protocol task"
    if mode == "full-grid" and any("-" in b for b in outcomes.values()):
        return "outcomes hold '-' (not run), which only a cascade submission may"
    ran = {t: len(b) - b.count("-") for t, b in outcomes.items()}
    if r["episodes"] != sum(ran.values()):
        return f"episodes {r['episodes']} is not the number of episodes its outcomes ran ({sum(ran.values())})"
    if not sum(ran.values()):
        return None if r["value"] is None and r["ci"] is None else "value and ci must be null when no episode ran"
    if r["value"] is None or r["ci"] is None:
        return "value and ci are null, but episodes ran"
    fractions = [b.count("1") / ran[t] for t, b in outcomes.items() if ran[t]]
    mean = sum(fractions) / len(fractions)
    if abs(mean - r["value"]) > TOLERANCE:
        return f"value {r['value']} is not the mean over tasks of its outcomes ({mean:.6f})"
    from badwam_bench.results.metrics import Rate, mean_success

    ci = mean_success({t: Rate(b.count("1"), ran[t]) for t, b in outcomes.items()}).ci
    if any(abs(a - b) > TOLERANCE for a, b in zip(ci, r["ci"])):
        return f"ci {r['ci']} is not the Wilson 95% interval of its outcomes ([{ci[0]:.6f}, {ci[1]:.6f}])"
    return None


def _cascade_problem(data: dict[str, Any], runs: list[RequiredRun]) -> str | None:
    """A cascade runs each track's attacks in the protocol's order, each on exactly the episodes ``protocol.Cascade``
    gives it: those the clean run and every earlier attack of its track left successful ('-' marks the rest)."""
    seeds = data["protocol"]["seeds"]
    cascade = Cascade({(t, s) for t in data["protocol"]["tasks"] for s in seeds})
    have = {record_key(r): r for r in data["results"]}
    for run in runs:
        records = required_records(run)
        r = have.get(record_key(records[0])) if records else None
        if r is None or "outcomes" not in r:
            continue  # an optional check it does not carry (a missing required record is _records_problem's)
        ran = {(t, seeds[k]) for t, bits in r["outcomes"].items() for k, bit in enumerate(bits) if bit != "-"}
        wanted = cascade.wanted(run)
        if ran != wanted:
            return (f"cascade {run.model} {describe_record(r)} ran {len(ran)} episodes, but the clean run and the "
                    f"earlier {run.chain} attacks left {len(wanted)} successful; it must run exactly those")
        cascade.record(run, decode(r["outcomes"], seeds))
    return None


def _file_name_problem(path: Path, data: dict[str, Any]) -> str | None:
    """A submission file is named after its entry (``badwam-bench submit`` writes NAME.json), so that a reader of the
    folder sees which entry each file holds and no file passes itself off as another entry's."""
    if path.stem == data["name"]:
        return None
    return (f"the file name {path.name!r} does not match its name field {data['name']!r}; rename the file to "
            f"'{data['name']}.json' (or set name to {path.stem!r})")


def load_submissions(folder: Path) -> tuple[list[Submission], list[str]]:
    """Every ``*.json`` in ``folder``, validated on its own: (good submissions, one error line per bad file).

    ``publish.checked_submissions`` also compares them with a results store (``matching``)."""
    folder = Path(folder)
    if not folder.is_dir():
        raise BadInputError(f"--submissions {folder} is not a folder")
    errors: list[str] = []
    good: list[Submission] = []
    for path in sorted(folder.glob("*.json"), key=lambda p: p.name):
        data, problem = load_json(path)
        problem = problem or first_problem(data) or _file_name_problem(path, data)
        if problem:
            errors.append(f"{path}: {problem}")
            continue
        good.append(Submission(path, data))
    # a name is its file's stem (checked above), so no two files share one; an entry point can be shared
    plugins: dict[tuple[str, str], Path] = {}
    protocols: dict[str, Path] = {}
    unique = []
    for sub in good:
        plugin = (sub.kind, sub.data["plugin"]["entry_point"])
        protocols.setdefault(sub.data["protocol"]["name"], sub.path)
        if plugin in plugins:
            errors.append(f"{sub.path}: duplicates the {sub.kind} entry point {plugin[1]!r} of {plugins[plugin]}")
        elif len(protocols) > 1:
            first = next(iter(protocols.items()))
            errors.append(f"{sub.path}: protocol {sub.data['protocol']['name']!r} differs from {first[1]}'s {first[0]!r}; "
                          f"one leaderboard ranks one protocol")
            protocols.pop(sub.data["protocol"]["name"])
        else:
            plugins[plugin] = sub.path
            unique.append(sub)
    errors += _undefended_problems(unique)
    errors.sort(key=lambda line: line.split(": ", 1)[0])
    return unique, errors


def _undefended_problems(subs: list[Submission]) -> list[str]:
    """A defense entry's undefended clean record must be, episode for episode, the undefended model entry's own clean
    run when the board holds that model: the clean cost a defense is flagged for is measured against it."""
    clean = {(s.data["plugin"]["entry_point"], r["model"]): r["outcomes"] for s in subs if s.kind == "model"
             for r in s.data["results"] if r["metric"] == "success" and r["attack"] == "none"}
    problems = []
    for sub in subs:
        for r in sub.data["results"] if sub.kind == "defense" else ():
            own = clean.get((r["model"], r["model"])) if r["metric"] == "undefended_success" else None
            if own is not None and own != r["outcomes"]:
                task = next(t for t in sorted(own) if own[t] != r["outcomes"].get(t))
                problems.append(f"{sub.path}: its undefended clean record on {r['model']} differs from the {r['model']} "
                                f"entry's own clean run on {task} ({r['outcomes'].get(task)!r}, the model entry "
                                f"{own[task]!r})")
                break
    return problems
