"""Command-line option values turned into run settings: comma lists, KEY=VALUE parameters, evasion, detectors.

Each parser names the bad value and what would be valid in a one-line ``BadInputError``.
"""

from __future__ import annotations

import click

from badwam_bench.errors import BadInputError


def floats(text: str, name: str) -> list[float]:
    """``--NAME`` as a comma list of numbers."""
    try:
        return [float(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise BadInputError(f"--{name} must be a number or comma-separated numbers, got {text!r}") from None


def ints(text: str, name: str) -> list[int]:
    """``--NAME`` as a comma list of integers."""
    try:
        return [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise BadInputError(f"--{name} must be an integer or comma-separated integers, got {text!r}") from None


def names(text: str) -> list[str]:
    """A comma list of names, blanks dropped."""
    return [x.strip() for x in text.split(",") if x.strip()]


def value(text: str) -> bool | int | float | str:
    """A parameter value: true/false, an integer, a number, or the text itself."""
    if text.lower() in ("true", "false"):
        return text.lower() == "true"
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    return text


def evasion(evade: tuple[str, ...], mu: float | None) -> dict:
    """The attack parameters ``evade`` (sorted detector names) and ``mu`` for ``--evade``; nothing without it."""
    from badwam_bench import registry
    from badwam_bench.attacks.evasion import DEFAULT_MU, check_mu

    if not evade:
        if mu is not None:
            raise BadInputError("--mu is the weight of --evade; give --evade DETECTOR too")
        return {}
    detectors = sorted({name.strip() for item in evade for name in item.split(",") if name.strip()})
    for name in detectors:
        registry.get("detector", name)
    return {"evade": ",".join(detectors), "mu": check_mu(DEFAULT_MU if mu is None else mu)}


def key_values(pairs: tuple[str, ...], kind: str, names: list[str], own: tuple[str, ...] = ()) -> dict[str, str]:
    """``--KIND-param KEY=VALUE`` pairs; each key must be a constructor parameter of at least one of ``names``.

    ``own`` lists the parameters that have an option of their own (``--eps`` rather than ``eps=``).
    """
    import inspect

    from badwam_bench import registry

    flag = f"--{kind}-param"
    accepted = {p for n in names for p in inspect.signature(registry.get(kind, n)).parameters} - set(own)
    options = {}
    for pair in pairs:
        key, sep, value = (part.strip() for part in pair.partition("="))
        if not sep or not key or not value:
            raise BadInputError(f"{flag} must look like KEY=VALUE, got {pair!r}")
        if key in own:
            raise BadInputError(f"{flag} {key!r} has its own option: --{'lambda' if key == 'lam' else key}")
        if key not in accepted:
            raise BadInputError(f"{flag} {key!r} is not a parameter of {', '.join(names)}; "
                                f"valid: {', '.join(sorted(accepted)) or 'none'}")
        options[key] = value
    return options


def defense_options(pairs: tuple[str, ...], defenses: list[str]) -> dict:
    """``KEY=VALUE`` options for the chosen defenses."""
    return {k: value(v) for k, v in key_values(pairs, "defense", defenses).items()}


def attack_options(pairs: tuple[str, ...], attacks: list[str]) -> dict[str, list]:
    """``KEY=VALUE[,VALUE...]`` sweeps for the chosen attacks (eps, budget, lambda and scope have their own options)."""
    own = ("eps", "budget", "lam", "scope")
    return {k: [value(x) for x in names(v)] for k, v in key_values(pairs, "attack", attacks, own).items()}


def detectors_for(model: str, text: str, strict: bool) -> tuple[str, ...]:
    """The detectors that score a model's replans: 'all' means every registered one the model supports."""
    from badwam_bench import registry
    from badwam_bench.errors import IncompatibleError
    from badwam_bench.models import load_wam

    if text.strip() == "none":
        return ()
    wanted = list(registry.available("detector")) if text.strip() == "all" else names(text)
    wam = load_wam(model)
    chosen = []
    for name in wanted:
        try:
            registry.create("detector", name).check(wam, model)
            chosen.append(name)
        except IncompatibleError as exc:
            if strict and text.strip() != "all":
                raise
            if text.strip() != "all":
                click.echo(f"note: {exc}; not scoring {model} with it", err=True)
    return tuple(chosen)


def cross(sweeps: dict[str, list]) -> list[dict]:
    """Every combination of the swept values, one dict per combination."""
    combos = [{}]
    for name, values in sweeps.items():
        combos = [{**c, name: v} for c in combos for v in values]
    return combos
