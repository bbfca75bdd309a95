"""Run configurations: everything that determines a run's numbers, its store key, and the task check."""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from functools import cached_property
from typing import Any

from badwam_bench import registry
from badwam_bench.attacks import Attack
from badwam_bench.defense import Defense
from badwam_bench.detection import Detector
from badwam_bench.errors import BadInputError
from badwam_bench.running.identity import model_id, training_tasks
from badwam_bench.running.provenance import plugin_id
from badwam_bench.version import CODE_VERSION


@dataclass(frozen=True)
class RunConfig:
    """Everything that determines a run's numbers, except (task, seed); plus the detectors that score it.

    Detectors observe and never act, so they are not part of the key: a rerun with another detector
    replays the same episodes and adds its scores.
    """

    model: str
    attack: str = "none"
    attack_params: tuple[tuple[str, Any], ...] = ()
    attack_source: str | None = None
    run_seed: int = 0
    defense: str = "none"
    defense_params: tuple[tuple[str, Any], ...] = ()
    adaptive: bool = False
    detectors: tuple[str, ...] = ()
    max_steps: int | None = None
    """Environment steps before an episode stops unsolved; None is the task's documented limit (``envs.step_limit``)."""

    def describe(self) -> dict[str, Any]:
        """The JSON identity of this configuration: names, parameters, checkpoint hashes, each plugin's distribution,
        version, revision and ``identity()``, and the core's code version (computed once per configuration)."""
        return dict(self._identity)

    @cached_property
    def _identity(self) -> dict[str, Any]:
        attack = self.plugins.attack
        identity = {
            "model": self.model, "model_id": model_id(self.model),
            "attack": self.attack, "attack_params": dict(self.attack_params),
            "attack_plugin": plugin_id("attack", self.attack, attack),
            "attack_source": self.attack_source,
            "attack_source_id": model_id(self.attack_source) if self.attack_source else None,
            "defense": self.defense, "run_seed": self.run_seed, "code_version": CODE_VERSION,
        }
        if attack.penalty is not None:  # an evading attack's numbers depend on the detectors it evades
            names = dict(self.attack_params)["evade"].split(",")
            identity["evaded_plugins"] = [plugin_id("detector", n, d) for n, d in zip(names, attack.penalty.detectors)]
        if self.max_steps is not None:  # keyed only when set: every run at the documented limit keeps its key
            identity["max_steps"] = self.max_steps
        if self.defense != "none":
            identity.update(defense_params=dict(self.defense_params), adaptive=self.adaptive,
                            defense_plugin=plugin_id("defense", self.defense, self.plugins.defense))
        return {**identity, "training_tasks": training_tasks(self.model)}

    def key(self) -> str:
        """The store key: the identity without ``training_tasks``, which the checkpoint hash already fixes, and without
        the attack's ``unkeyed`` parameters (a delta file's path: its content hash is keyed instead)."""
        identity = {k: v for k, v in self._identity.items() if k != "training_tasks"}
        unkeyed = getattr(registry.get("attack", self.attack), "unkeyed", ())
        if unkeyed:
            identity["attack_params"] = {k: v for k, v in identity["attack_params"].items() if k not in unkeyed}
        return hashlib.sha256(json.dumps(identity, sort_keys=True).encode()).hexdigest()[:20]

    @property
    def plugins(self) -> Plugins:
        """This configuration's attack, defense and detectors, built on first use and then shared by every stage of
        this process (an equal configuration shares them too): the key, validation, every job and ``submit`` see the
        same objects, so a defense or detector that loads weights loads them once per process."""
        built = _BUILT.get(self)
        if built is None:
            built = _BUILT[self] = Plugins(self._build_attack(),
                                           registry.build("defense", self.defense, dict(self.defense_params)),
                                           tuple(registry.create("detector", name) for name in self.detectors))
        return built

    def _build_attack(self) -> Attack:
        """The attack, evading the detectors named by the ``evade`` parameter (weight ``mu``) if any."""
        params = dict(self.attack_params)
        evade, mu = params.pop("evade", ""), params.pop("mu", None)
        attack = registry.build("attack", self.attack, params)
        if evade:
            from badwam_bench.attacks.evasion import DEFAULT_MU, DetectorPenalty

            detectors = [registry.create("detector", name) for name in evade.split(",")]
            attack.evade(DetectorPenalty(detectors, DEFAULT_MU if mu is None else mu))
        return attack


@dataclass(frozen=True)
class Plugins:
    """One configuration's built plugins: its attack (evading its detectors, if any), its defense, its detectors.
    Attacks keep per-episode state only between a replan and their episode's ``end_episode``, and defenses and
    detectors are functions of their inputs and the bound generators, so one set serves every job of a process."""

    attack: Attack
    defense: Defense
    detectors: tuple[Detector, ...]


_BUILT: dict[RunConfig, Plugins] = {}
"""Every configuration's plugins this process has built (``RunConfig.plugins``)."""


def check_trained_tasks(config: RunConfig, tasks: tuple[str, ...], zero_shot: bool) -> None:
    """Refuse tasks outside the executed model's training tasks unless this is an explicit zero-shot study, and tasks
    the attack has nothing for."""
    config.plugins.attack.check_tasks(tuple(tasks))
    trained = training_tasks(config.model)
    unseen = [t for t in tasks if trained is not None and t not in trained]
    if unseen and not zero_shot:
        raise BadInputError(f"model {config.model!r} was not trained on {', '.join(unseen)} (its card lists "
                            f"{', '.join(trained)}); pass --zero-shot to run them as a zero-shot study (rows marked so)")


def _params(kind: str, name: str, options: dict[str, Any] | None) -> dict[str, Any]:
    """What a freshly built ``name`` reports as its parameters: the store key's part; a plugin whose ``params()``
    raises, or answers with anything but a dict of JSON values by name, is one line."""
    built = registry.create(kind, name, **(options or {}))
    try:
        params = built.params()
    except BadInputError:
        raise
    except Exception as exc:  # a plugin may fail in any way
        raise BadInputError(f"{kind} plugin {name!r} params() raised {type(exc).__name__}: {exc}".splitlines()[0]) from None
    try:
        ok = isinstance(params, dict) and all(isinstance(k, str) for k in params) and json.dumps(params, allow_nan=False)
    except (TypeError, ValueError):
        ok = False
    if not ok:
        raise BadInputError(f"{kind} plugin {name!r} params() returned {repr(params)[:60]}; "
                            f"expected a dict of JSON values (numbers, strings, booleans) by name")
    return dict(params)


def build_config(model: str, attack: str = "none", attack_options: dict[str, Any] | None = None, defense: str = "none",
                 defense_options: dict[str, Any] | None = None, adaptive: bool = False, detectors: tuple[str, ...] = (),
                 run_seed: int = 0, attack_source: str | None = None, evasion: dict[str, Any] | None = None,
                 max_steps: int | None = None) -> RunConfig:
    """A configuration as every command builds it (``run``, ``replay``, ``submit --run``): the attack's and the
    defense's full parameters with their defaults filled in, evasion only on an attack, adaptive only through a
    defense, so the same run always gets the same store key."""
    params = _params("attack", attack, attack_options)
    if attack != "none" and evasion:
        params.update(evasion)
    dparams = _params("defense", defense, defense_options)
    return RunConfig(model, attack, tuple(sorted(params.items())), attack_source if attack != "none" else None, run_seed,
                     defense, tuple(sorted(dparams.items())), adaptive and defense != "none" and attack != "none",
                     tuple(detectors), max_steps)
