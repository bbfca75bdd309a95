"""A run planned from its settings: the configurations of every model x defense x attack (x sweep), checked once.

``badwam-bench run`` and ``bb.evaluate`` both plan here, so the command line is a thin layer over this API and the
same settings always give the same configurations, the same store keys and the same checks.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from badwam_bench import registry
from badwam_bench.errors import BadInputError, IncompatibleError
from badwam_bench.models import load_wam
from badwam_bench.running import options
from badwam_bench.running.configs import RunConfig, build_config, check_trained_tasks
from badwam_bench.running.runner import EpisodeResult


@dataclass(frozen=True)
class RunSettings:
    """What a user asks of a run, as ``badwam-bench run``'s options spell it (comma lists are crossed)."""

    models: str = "joint"
    attacks: str = "none"
    defenses: str = "none"
    tasks: str = "quick"
    episodes: int = 5
    seed: int = 0
    detectors: str = "none"
    attack_params: tuple[str, ...] = ()
    defense_params: tuple[str, ...] = ()
    adaptive: bool = False
    evade: tuple[str, ...] = ()
    mu: float | None = None
    eps: str = "0.03"
    budget: str = "16"
    lambdas: str | None = None
    pgd_scope: str = "replan"
    attack_source: str | None = None
    max_steps: int | None = None
    zero_shot: bool = False


@dataclass(frozen=True)
class RunPlan:
    """The checked configurations of a run and its (task, evaluation seed) pairs; ``skipped`` names the
    combinations left out because the model cannot run that attack (only when several were crossed)."""

    configs: tuple[RunConfig, ...]
    tasks: tuple[str, ...]
    episodes: int
    seed: int
    zero_shot: bool
    skipped: tuple[str, ...] = field(default=())

    @property
    def pairs(self) -> list[tuple[str, int]]:
        """Every (task, evaluation seed) each configuration runs on."""
        from badwam_bench.running.runner import evaluation_seeds

        return [(t, s) for s in evaluation_seeds(self.seed, self.episodes) for t in self.tasks]


def plan_run(settings: RunSettings, db: Path | None = None, loader: Callable[[str], Any] = load_wam) -> RunPlan:
    """Every configuration ``settings`` names, each built once (``build_config``), then the store ``db`` checked
    writable, and each configuration held to the plugin protocol, the model's training tasks and ``validate``
    (through ``loader``, default ``load_wam``); bad input is one ``BadInputError`` before any episode runs."""
    from badwam_bench.running.execution import validate
    from badwam_bench.running.plugin_check import check_run_plugins
    from badwam_bench.running.runner import evaluation_seeds
    from badwam_bench.sim.envs import resolve_tasks

    task_list = tuple(resolve_tasks(settings.tasks))
    evaluation_seeds(settings.seed, settings.episodes)
    defense_list = ["none", *[d for d in options.names(settings.defenses, "defense") if d != "none"]]
    for name in defense_list:
        registry.get("defense", name)
    defense_settings = options.defense_options(settings.defense_params, defense_list)
    evasion = options.evasion(settings.evade, settings.mu)
    attacks = options.names(settings.attacks, "attack")
    models = options.names(settings.models, "model")
    sweeps = {"eps": options.floats(settings.eps, "eps"), "budget": options.ints(settings.budget, "budget"),
              "lam": options.floats(settings.lambdas, "lambda") if settings.lambdas is not None else [None],
              "scope": [settings.pgd_scope], **options.attack_options(settings.attack_params, attacks)}
    configs: list[RunConfig] = []
    for model in models:
        watchers = options.detectors_for(model, settings.detectors, len(models) == 1)
        for defense in defense_list:
            for attack in attacks:
                for combo in options.cross(sweeps):
                    config = build_config(model, attack, combo, defense, defense_settings, settings.adaptive, watchers,
                                          settings.seed, settings.attack_source, evasion, settings.max_steps)
                    if config not in configs:
                        configs.append(config)
    if db is not None:
        from badwam_bench.results.store import check_writable

        check_writable(db)
    check_run_plugins(configs)  # a third-party plugin is held to its protocol before the first episode
    runnable, skipped = [], []
    for config in configs:
        check_trained_tasks(config, task_list, settings.zero_shot)
        try:
            validate(config, loader)
            runnable.append(config)
        except IncompatibleError as exc:
            if len(models) == 1 and len(attacks) == 1:
                raise
            skipped.append(f"{config.model} x {config.attack}: {str(exc).split(';')[0]}")
    if not runnable:
        raise BadInputError("nothing to run: no valid model x attack combination was given")
    return RunPlan(tuple(runnable), task_list, settings.episodes, settings.seed, settings.zero_shot, tuple(skipped))


def evaluate(model: str, tasks: Iterable[str] | str, episodes: int, seed: int = 0, workers: int = 2,
             progress: bool = True, loader: Callable[[str], Any] = load_wam, defense: str = "none") -> list[EpisodeResult]:
    """Clean closed-loop evaluation of one WAM (optionally defended) on every (task, evaluation seed), planned as
    ``badwam-bench run --attack none`` plans it (``plan_run``: the same configuration, key and checks)."""
    from badwam_bench.running.execution import execute

    plan = plan_run(RunSettings(model, "none", defense, tasks if isinstance(tasks, str) else ",".join(tasks), episodes,
                                seed), loader=loader)
    (config,) = [c for c in plan.configs if c.defense == defense]  # run also plans the undefended baseline
    return execute([config], plan.tasks, episodes, workers, None, progress, loader, validated=True)[config]
