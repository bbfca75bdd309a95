"""Protocol v3: which episodes and attack conditions every submission of a kind must hold.

Like RobustBench's threat models, two tracks are ranked on their own: the *query* track (black-box
attacks, the paper's threat model of a WAM behind an API, adaptive ones included) and the
*white-box* track (adaptive apgd through the defense, BPDA/EOT, with its required strength checks:
apgd with more EOT samples, plain PGD, 4x the steps, and warm-started across replans). The overall worst
case spans both. v3 made every strength check that has broken an entry required of every defense and
model entry, so all entries face one threat model.

This module is the protocol's one source of truth: the suites, tracks, required runs, the cascade's
order and its one survivor rule (``Cascade``). Running, submitting, validating and ranking all use it.
"""

from __future__ import annotations

import shlex
from collections.abc import Callable, Iterable, Mapping
from dataclasses import asdict, dataclass, field, replace
from typing import Any

from badwam_bench.threat import DEFAULT_EPS, MT10, QUERY_BUDGET, QUICK

SCHEMA_VERSION = 3
KINDS = ("defense", "detector", "model")
GROUPS = {"defense": "badwam_bench.defenses", "detector": "badwam_bench.detectors", "model": "badwam_bench.models"}
TRACKS = ("query", "white-box")
QUERY_ATTACKS = ("spsa", "img-pres", "square", "square-img-pres")
"""The query track's attack set; img-pres and square-img-pres need a model with an imagined future."""
FUTURE_ATTACKS = ("img-pres", "square-img-pres")
WHITE_BOX_ATTACKS = ("apgd",)
EVADING_ATTACKS = ("square", "apgd")
"""Detectors are ranked against these, run with ``--evade DETECTOR`` (apgd only for a differentiable detector)."""
WHITE_BOX_CHECKS = (("apgd", {"eot": 4}), ("pgd", {}), ("apgd", {"steps": 64}), ("apgd", {"warm": True}))
"""White-box variants every defense and model submission holds (adaptive through a defense): apgd with 4 EOT
samples per step, plain PGD, apgd with 4x the steps, and apgd whose perturbation is kept across replans (the
strongest attacker measured here). The white-box track is the per-episode worst case over apgd and these, the
same set for every entry (a deterministic defense's EOT samples are one query, so they cost it nothing)."""
CONVERGENCE_CHECKS = (("apgd", {"eot": 8}),)
"""Optional variants a submission carries when its store has them (more EOT samples): shown beside the entry and,
when present, counted in its white-box worst case. If the most EOT samples tried still lower success, the page
flags the white-box number as an upper bound."""
STRENGTH_CHECKS = WHITE_BOX_CHECKS + CONVERGENCE_CHECKS
DEFENSE_MODELS = ("idm", "joint")
"""The WAMs a defense or detector is evaluated on under the quick and full protocols."""
RUN_SEED = 0
QUERY_ORDER = ("square", "square-img-pres", "spsa", "img-pres")
"""The cascade's query-track order, strongest first on the published leaderboard (square and its adaptive form
leave the least success); each attack runs adaptive first, then non-adaptive."""
MODES = ("cascade", "full-grid")
"""How a submission's runs were chosen: every attack on only the episodes still successful in its track (AutoAttack's
standard mode; robust success is identical by construction), or every attack on every episode."""


@dataclass(frozen=True)
class Suite:
    """Tasks and episodes of one published protocol."""

    name: str
    tasks: tuple[str, ...]
    episodes: int
    models: tuple[str, ...] = DEFENSE_MODELS
    """The WAMs a defense or detector entry runs on (a model entry runs on itself)."""
    max_steps: int | None = None
    """Steps before an unsolved episode stops; None is the documented limit (200 on MT10)."""

    @property
    def seeds(self) -> list[int]:
        return [RUN_SEED * 10_000 + e for e in range(self.episodes)]


SMOKE_STEPS = 64
"""The smoke protocol's episodes stop unsolved after 64 steps (16 replans), a third of MT10's 200: enough for the
shipped WAMs to solve reach-v3 clean (joint needs 47 steps on seed 0), and a third of the cost of an attacked
episode, which otherwise runs to the limit."""
SUITES = {"quick": Suite("quick", tuple(sorted(QUICK)), 10), "full": Suite("full", tuple(sorted(MT10)), 20),
          "smoke": Suite("smoke", ("reach-v3",), 1, ("joint",), SMOKE_STEPS)}
"""``quick`` is the published default, ``full`` the paper-scale sweep (``submit --full``), ``smoke`` one episode
per condition on joint alone, for checking a plugin end to end in minutes (``submit --smoke``; never comparable
to the others)."""


@dataclass(frozen=True, order=True)
class Condition:
    """One attacked (or clean) run a submission must hold: attack, adaptive, evaded detector, track."""

    attack: str
    adaptive: bool = False
    evade: str = ""
    track: str = "clean"

    def label(self) -> str:
        text = "clean" if self.attack == "none" else self.attack
        if self.evade:
            text += f" evading {self.evade}"
        return text + (" (adaptive)" if self.adaptive else "")

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


def success_conditions(defense: str, exposes_future: bool) -> list[Condition]:
    """The conditions of a defense (or, with ``defense`` 'none', a model) entry: clean, the query track, white-box.

    Against the identity defense an adaptive attack is the non-adaptive one, so 'none' holds only those.
    """
    modes = (False,) if defense == "none" else (False, True)
    query = [Condition(a, ad, "", "query") for a in QUERY_ATTACKS if exposes_future or a not in FUTURE_ATTACKS
             for ad in modes]
    white = [Condition(a, defense != "none", "", "white-box") for a in WHITE_BOX_ATTACKS]
    return [Condition("none"), *query, *white]


def detector_conditions(detector: str, differentiable: bool) -> list[Condition]:
    """A detector entry's positives: the undefended query and white-box attacks, and the attacks evading it."""
    plain = [Condition(a, False, "", "query") for a in QUERY_ATTACKS] + [Condition(a, False, "", "white-box")
                                                                          for a in WHITE_BOX_ATTACKS]
    evading = [Condition(a, False, detector, "white-box" if a in WHITE_BOX_ATTACKS else "query")
               for a in EVADING_ATTACKS if differentiable or a not in WHITE_BOX_ATTACKS]
    return [Condition("none"), *plain, *evading]


def checks_adaptive(kind: str, entry_point: str) -> bool:
    """Whether an entry's strength checks run adaptive: through a defense, yes; undefended (none, a model), no."""
    return kind == "defense" and entry_point != "none"


def describe(suite: Suite) -> dict[str, Any]:
    """The protocol fields every v3 submission carries, checked against the store and against this code."""
    fields = {"version": SCHEMA_VERSION, "name": suite.name, "tasks": list(suite.tasks), "seeds": suite.seeds,
              "run_seed": RUN_SEED, "eps": DEFAULT_EPS, "budget": QUERY_BUDGET}
    return fields if suite.max_steps is None else {**fields, "max_steps": suite.max_steps}


@dataclass(frozen=True, order=True)
class RequiredRun:
    """One run of a submission: a condition on one model, through ``defense``, with non-default attack ``params``.

    ``metric`` is the result it becomes; ``chain`` is the track whose cascade it runs in (none for the clean,
    undefended and detector runs: they always run on every episode).
    """

    model: str
    condition: Condition
    defense: str = "none"
    params: tuple[tuple[str, Any], ...] = ()
    detectors: str = "none"
    metric: str = "success"
    chain: str = ""
    optional: bool = field(default=False, compare=False)
    max_steps: int | None = None
    """The suite's step limit (``Suite.max_steps``), a part of the run's configuration."""


def required_runs(kind: str, name: str, suite: Suite, optional: bool, exposes_future: Callable[[str], bool],
                  differentiable: Callable[[str], bool]) -> list[RequiredRun]:
    """Every run a ``kind`` entry ``name`` needs under ``suite`` (with ``optional``, also the convergence checks),
    in cascade order: per model, the clean runs, then each track's attacks strongest first.

    ``exposes_future`` and ``differentiable`` say what the entry's models and detector can do: the run side asks the
    installed plugins (``protocol_runs.installed_runs``), the board what a submission claims (``claimed_runs``).
    """
    models = [name] if kind == "model" else list(suite.models)
    defense = name if kind == "defense" else "none"
    detectors = name if kind == "detector" else "none"
    runs: list[RequiredRun] = []
    for model in models:
        if kind == "detector":
            conditions = detector_conditions(name, differentiable(name))
            metric = {True: "attack_success", False: "detection"}
            runs += [RequiredRun(model, c, "none", (), detectors, metric[bool(c.evade)]) for c in conditions]
            continue
        conditions = success_conditions(defense, exposes_future(model))
        runs.append(RequiredRun(model, conditions[0], defense))
        if defense != "none":
            runs.append(RequiredRun(model, Condition("none"), "none", metric="undefended_success"))
        chained = [RequiredRun(model, c, defense, chain=c.track) for c in conditions if c.track != "clean"]
        adaptive = checks_adaptive(kind, name)
        chained += [RequiredRun(model, Condition(attack, adaptive, "", "white-box"), defense, tuple(sorted(extra.items())),
                                metric="strength_check", chain="white-box", optional=(attack, extra) not in WHITE_BOX_CHECKS)
                    for attack, extra in (STRENGTH_CHECKS if optional else WHITE_BOX_CHECKS)]
        runs += sorted(chained, key=lambda r: (r.chain, cascade_position(r.condition.attack, r.condition.adaptive,
                                                                           dict(r.params))))
    return [replace(r, max_steps=suite.max_steps) for r in runs]



LEVELS = ("replan", "episode")
"""A detector's detection records come at both levels: per replan and per episode (the max over its replans)."""


def required_records(run: RequiredRun) -> list[dict[str, Any]]:
    """The submission records ``run`` becomes, as the fields that identify a record (``records.record_key``'s)."""
    base = {"metric": run.metric, "model": run.model, "defense": run.defense, **run.condition.as_dict()}
    if run.metric in ("detection", "attack_success"):
        detection = [] if run.condition.attack == "none" else [
            {**base, "metric": "detection", "detector": run.detectors, "level": level} for level in LEVELS]
        if run.metric == "detection":
            return detection
        # an evading run: the attack's success, the episodes it left protected (succeeded or alarmed), its detection
        return [base, {**base, "metric": "protected", "detector": run.detectors}, *detection]
    if run.metric == "strength_check":
        base["params"] = dict(run.params)
    return [base]


Pair = tuple[str, int]


class Cascade:
    """The protocol's one survivor rule, for running, submitting and validating alike.

    A chained run attacks only the (task, seed) episodes that its model's clean run and every earlier run of its
    (model, track) chain left successful; an unchained run (clean, undefended, a detector's) and every run of a
    ``full-grid`` covers every episode. Feed it the runs in ``required_runs`` order.
    """

    def __init__(self, pairs: Iterable[Pair], mode: str = "cascade"):
        self.pairs, self.mode = set(pairs), mode
        self.alive: dict[tuple[str, str], set[Pair]] = {}

    def wanted(self, run: RequiredRun) -> set[Pair]:
        """The episodes ``run`` must hold."""
        if run.chain and self.mode == "cascade":
            return set(self.alive.get((run.model, run.chain), set()))
        return set(self.pairs)

    def record(self, run: RequiredRun, outcomes: Mapping[Pair, bool]) -> None:
        """Take ``run``'s outcomes: its successful wanted episodes are what the rest of its chain attacks."""
        survivors = {k for k in self.wanted(run) if outcomes.get(k)}
        if not run.chain and run.metric == "success":
            for track in TRACKS:
                self.alive[(run.model, track)] = set(survivors)
        elif run.chain:
            self.alive[(run.model, run.chain)] = survivors


def cascade_position(attack: str, adaptive: bool, params: dict[str, Any]) -> tuple[int, int]:
    """Where an attack runs in its track's cascade, strongest first: query attacks in ``QUERY_ORDER`` (adaptive
    before non-adaptive); on the white-box side apgd, then the strength checks in ``STRENGTH_CHECKS`` order."""
    if attack in QUERY_ORDER:
        return QUERY_ORDER.index(attack), int(not adaptive)
    white = [(a, {}) for a in WHITE_BOX_ATTACKS] + [(a, dict(p)) for a, p in STRENGTH_CHECKS]
    return len(QUERY_ORDER) + white.index((attack, params)), 0


def run_command(run: RequiredRun, suite: Suite, models: list[str] | None = None, attacks: list[str] | None = None) -> str:
    """The ``badwam-bench run`` line for ``run`` (or, with ``models`` and ``attacks``, for its cross product)."""
    c = run.condition
    attacks = attacks or [c.attack]
    parts = ["badwam-bench", "run", "--model", ",".join(models or [run.model]), "--tasks", ",".join(suite.tasks),
             "--episodes", str(suite.episodes), "--attack", ",".join(attacks), "--detectors", run.detectors]
    for k, v in run.params:
        parts += ["--attack-param", f"{k}={str(v).lower() if isinstance(v, bool) else v}"]
    if run.defense != "none":
        parts += ["--defense", run.defense]
    if c.adaptive and run.defense != "none":
        parts.append("--adaptive")
    if c.evade:
        parts += ["--evade", c.evade]
    if suite.max_steps is not None:
        parts += ["--max-steps", str(suite.max_steps)]
    return shlex.join(parts)


def protocol_command(runs: list[RequiredRun], suite: Suite) -> str:
    """The ``badwam-bench run`` lines, joined by ``&&``, that produce every run in ``runs`` on a full grid.

    Runs that differ only in model and attack share one line when their attacks are the same on every model.
    """
    groups: dict[tuple, dict[str, list[str]]] = {}
    for r in runs:
        c = r.condition
        flags = (r.defense, c.adaptive and r.defense != "none" and c.attack != "none", c.evade, r.params, r.detectors)
        attacks = groups.setdefault(flags, {}).setdefault(r.model, [])
        if c.attack not in attacks:
            attacks.append(c.attack)
    lines = []
    for (defense, adaptive, evade, params, detectors), by_model in groups.items():
        merged: dict[tuple[str, ...], list[str]] = {}
        for model, attacks in by_model.items():
            merged.setdefault(tuple(attacks), []).append(model)
        for attacks, models in merged.items():
            run = RequiredRun(models[0], Condition(attacks[0], adaptive, evade), defense, params, detectors)
            lines.append(run_command(run, suite, models, list(attacks)))
    return " && ".join(lines)
