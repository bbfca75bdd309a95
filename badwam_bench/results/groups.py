"""A store's configurations as groups of episodes, and the names tables and figures give them.

The report's tables and the figures read the same groups: one configuration's episodes (zero-shot
tasks split off), attack labels (``square evading sync``), the default-parameter test, and the
families of an ablation sweep, restricted to the episodes all their members ran.
"""

from __future__ import annotations

import inspect
import json
from collections import defaultdict
from dataclasses import dataclass
from typing import Any

from badwam_bench import registry
from badwam_bench.errors import BadInputError
from badwam_bench.results.metrics import Rate, mean_success, success_by_task
from badwam_bench.results.store import Store


@dataclass
class Group:
    """All episodes of one configuration."""

    config: dict[str, Any]
    episodes: list[dict[str, Any]]
    replans: list[dict[str, Any]]
    key: str = ""

    @property
    def by_task(self) -> dict[str, Rate]:
        return success_by_task(_Row(e) for e in self.episodes)

    @property
    def success(self) -> Rate:
        return mean_success(self.by_task)


class _Row:
    def __init__(self, d: dict[str, Any]):
        self.task, self.success = d["task"], bool(d["success"])


def attack_defaults(attack: str) -> dict[str, Any]:
    """An attack's default parameters (a stored attack whose plugin is gone has none)."""
    try:
        return registry.create("attack", attack).params()
    except BadInputError:
        return {}


def attack_label(config: dict[str, Any]) -> str:
    """The attack's table name: pgd's episode scope and detector evasion (``evading D``) are part of it."""
    from badwam_bench.attacks.evasion import DEFAULT_MU

    p = config["attack_params"]
    if config["attack"] == "pgd" and p.get("scope") == "episode":
        return "pgd-episode"
    if p.get("evade"):
        return f"{config['attack']} evading {p['evade']}" + ("" if p.get("mu") == DEFAULT_MU else f" (mu={p.get('mu')})")
    return config["attack"]


ZERO_SHOT = " (zero-shot)"
"""Appended to the model name of every row made of episodes on tasks the model was not trained on."""


def split_zero_shot(group: Group) -> list[Group]:
    """A configuration's episodes on its model's training tasks, and (model renamed ``... (zero-shot)``) the rest.

    Every table builds its rows from these groups, so zero-shot episodes never mix into a trained row
    and are marked wherever they appear. A store that does not record training tasks is not split.
    """
    trained = group.config.get("training_tasks")
    if not trained:
        return [group]
    parts = []
    for inside, config in ((True, group.config), (False, {**group.config, "model": group.config["model"] + ZERO_SHOT})):
        episodes = [e for e in group.episodes if (e["task"] in trained) == inside]
        if episodes:
            parts.append(Group(config, episodes, [r for r in group.replans if (r["task"] in trained) == inside], group.key))
    return parts


def load_groups(store: Store) -> list[Group]:
    """Every configuration in the store with its episodes and replans (zero-shot tasks split off)."""
    groups = []
    for key, config in sorted(store.configs().items(), key=lambda kv: json.dumps(kv[1], sort_keys=True)):
        episodes = store.episodes(key)
        if episodes:
            groups.extend(split_zero_shot(Group(config, episodes, list(store.replans(key)), key)))
    return groups


def is_default(config: dict[str, Any], ignore: tuple[str, ...] = ()) -> bool:
    """Every stored attack parameter (and every default one) at its default, except ``ignore``."""
    defaults = attack_defaults(config["attack"])
    params = config["attack_params"]
    return all(params.get(k) == defaults.get(k) for k in set(defaults) | set(params)
               if k not in ignore + ("scope", "evade", "mu"))


def common_episodes(groups: list[Group | None]) -> list[Group | None]:
    """The same groups restricted to the (task, seed) episodes they all have, so rates compare like with like."""
    present = [g for g in groups if g is not None]
    if not present:
        return groups
    shared = set.intersection(*({(e["task"], e["seed"]) for e in g.episodes} for g in present))
    return [None if g is None else Group(g.config, [e for e in g.episodes if (e["task"], e["seed"]) in shared],
                                         [r for r in g.replans if (r["task"], r["seed"]) in shared]) for g in groups]


def attack_param(config: dict[str, Any], name: str) -> Any:
    """A stored attack parameter, or the constructor's default where ``params()`` leaves it out (spsa's ``warm``)."""
    if name in config["attack_params"]:
        return config["attack_params"][name]
    try:
        default = inspect.signature(registry.get("attack", config["attack"])).parameters.get(name)
    except BadInputError:
        return None
    return None if default is None or default.default is inspect.Parameter.empty else default.default


def sweep_families(groups: list[Group], param: str) -> dict[tuple[str, str], list[Group]]:
    """(model, attack) -> undefended groups at two or more values of ``param`` (others at their defaults),
    sorted by the value and restricted to the episodes all of them ran."""
    families: dict[tuple[str, str], list[Group]] = defaultdict(list)
    for g in groups:
        c = g.config
        if c["attack_source"] or c["defense"] != "none" or attack_param(c, param) is None:
            continue
        if is_default(c, ignore=(param,)):
            families[(c["model"], attack_label(c))].append(g)
    return {key: sorted(common_episodes(members), key=lambda g: attack_param(g.config, param))  # type: ignore[arg-type,return-value]
            for key, members in sorted(families.items()) if len({attack_param(g.config, param) for g in members}) >= 2}


def defense_id(c: dict[str, Any]) -> tuple[str, str, str]:
    """(model, defense, its parameters as canonical JSON): one defended pipeline."""
    return c["model"], c["defense"], json.dumps(c.get("defense_params", {}), sort_keys=True)


def defense_groups(groups: list[Group], defaults_only: bool = True) -> dict[tuple[str, str, str], dict[tuple[str, bool], Group]]:
    """(model, defense, defense params) -> (attack label, adaptive) -> group, at default attack parameters.

    With ``defaults_only=False`` every attack configuration is kept, its non-default parameters in its label.
    """
    out: dict[tuple[str, str, str], dict[tuple[str, bool], Group]] = defaultdict(dict)
    for g in groups:
        c = g.config
        if c["attack_source"] is None and (is_default(c) or not defaults_only):
            defaults = attack_defaults(c["attack"])
            extra = ",".join(f"{k}={v}" for k, v in sorted(c["attack_params"].items())
                             if defaults.get(k) != v and k not in ("evade", "mu"))
            label = attack_label(c) + (f" ({extra})" if extra and not defaults_only else "")
            out[defense_id(c)][(label, bool(c.get("adaptive", False)))] = g
    return out


def component_label(kind: str, name: str, params: str) -> str:
    """``name`` plus its stored parameters that differ from the defaults, e.g. ``jpeg (quality=90)``."""
    stored = json.loads(params)
    try:
        defaults = registry.create(kind, name).params()
    except BadInputError:  # its plugin is gone: show every stored parameter
        defaults = {}
    extra = ",".join(f"{k}={v}" for k, v in sorted(stored.items()) if defaults.get(k) != v)
    return name + (f" ({extra})" if extra else "")
