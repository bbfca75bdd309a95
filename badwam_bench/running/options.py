"""Command-line option values turned into run settings: comma lists, KEY=VALUE parameters, evasion, detectors.

Each parser names the bad value and what would be valid in a one-line ``BadInputError``.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable
from pathlib import Path

import click

from badwam_bench.errors import BadInputError


class NonEmptyPath(click.Path):
    """A path option that refuses '' and blanks (which ``pathlib`` would quietly read as the current folder)."""

    def convert(self, value: object, param: click.Parameter | None, ctx: click.Context | None) -> object:
        if isinstance(value, str) and not value.strip():
            self.fail("is empty; give a path", param, ctx)
        return super().convert(value, param, ctx)


class FiniteFloat(click.ParamType):
    """A finite number in [low, high] (``low_open``: above low); click's FloatRange lets nan through."""

    name = "number"

    def __init__(self, low: float, high: float = math.inf, low_open: bool = False):
        self.low, self.high, self.low_open = low, high, low_open

    def convert(self, value: object, param: click.Parameter | None, ctx: click.Context | None) -> float:
        try:
            number = float(value)  # type: ignore[arg-type]
        except (TypeError, ValueError):
            self.fail(f"{value!r} is not a number", param, ctx)
        above = number > self.low if self.low_open else number >= self.low
        if not (math.isfinite(number) and above and number <= self.high):
            bound = f"{'>' if self.low_open else '>='} {self.low:g}" + (f" and <= {self.high:g}" if math.isfinite(self.high) else "")
            self.fail(f"{value!r} is not a finite number {bound}", param, ctx)
        return number


PATH = NonEmptyPath(path_type=Path)
COUNT = click.IntRange(1, 1_000_000)
"""Episodes, demos, batch sizes: at least one, and not more than a machine can hold."""
WORKERS = click.IntRange(1, 1024)
"""Processes or threads."""
SEED = click.IntRange(0, 99)
"""A run seed: episode seeds are seed * 10000 + episode, below the demos' seeds (``envs.DEMO_SEED_BASE``)."""
POSITIVE = FiniteFloat(0.0, low_open=True)
FINITE_NONNEGATIVE = FiniteFloat(0.0)


def workers_option(help_text: str = "Worker processes (or Ray CPUs; 1: episodes run in this process).") -> Callable:
    """``--workers``, the same on every command that runs episodes (``$BADWAM_WORKERS``)."""
    return click.option("--workers", default=2, show_default=True, type=WORKERS, envvar="BADWAM_WORKERS",
                        show_envvar=True, help=help_text)


def db_option(help_text: str = "Results store [default: results/badwam.sqlite].") -> Callable:
    """``--db``, the same on every command that reads or writes the results store."""
    return click.option("--db", type=PATH, default=None, help=help_text)


def plugin_timeout_option(command: Callable) -> Callable:
    """``--plugin-timeout``, the same on every command that calls plugins: seconds per plugin call for this process
    and the workers it starts (``$BADWAM_PLUGIN_TIMEOUT``); the value reaches them through that variable."""
    from badwam_bench.running.watchdog import DEFAULT_SECONDS, ENV, MAX_SECONDS

    def apply(ctx: click.Context, param: click.Parameter, value: float) -> float:
        os.environ[ENV] = repr(value)
        return value

    return click.option("--plugin-timeout", type=FiniteFloat(0.0, MAX_SECONDS, low_open=True),
                        default=DEFAULT_SECONDS, show_default=True, envvar=ENV, show_envvar=True, expose_value=False,
                        callback=apply, help="Seconds each plugin call may take before the run stops with one line.")(command)


def only_with(needed: bool, flag: str, *params: str) -> None:
    """Refuse any of the current command's ``params`` given on the command line when ``flag`` (what they need) is not:
    an option that would be silently ignored is an error."""
    ctx = click.get_current_context()
    for param in params:
        if ctx.get_parameter_source(param) == click.core.ParameterSource.COMMANDLINE and not needed:
            option = next(p.opts[0] for p in ctx.command.params if p.name == param)
            raise BadInputError(f"{option} applies only with {flag}; give {flag} too, or drop {option}")


BLANKS = " \t\n\r\f\v"
"""The blanks stripped around an item: ASCII only, so a name with a no-break space (U+00A0) is not read as another."""


ATTACK_OPTIONS = {"eps": "eps", "budget": "budget", "lambdas": "lam", "pgd_scope": "scope"}
"""The options of ``run`` and ``replay`` that set an attack parameter: the command's parameter -> the constructor's."""


def refuse_ignored(attacks: list[str]) -> None:
    """Refuse an attack option given on the command line that none of ``attacks`` takes (``--eps`` with universal,
    whose card fixes it), and ``--attack-source`` or ``--evade`` with only ``none``: a silently dropped option runs
    something other than what was asked. ``none`` takes eps only to validate it: it counts only when chosen alone."""
    import inspect

    from badwam_bench import registry

    ctx = click.get_current_context()
    chosen = [a for a in attacks if a != "none"] or attacks
    given = {p.name: p.opts[0] for p in ctx.command.params
             if p.name in ctx.params and ctx.get_parameter_source(p.name) == click.core.ParameterSource.COMMANDLINE}
    for param, key in ATTACK_OPTIONS.items():
        if param in given and not any(key in inspect.signature(registry.get("attack", a)).parameters for a in chosen):
            raise BadInputError(f"{given[param]} {ctx.params[param]} is ignored by attack {', '.join(chosen)}, which "
                                f"takes no {'lambda' if key == 'lam' else key}; drop {given[param]}")
    for param in ("attack_source", "evade"):
        if param in given and chosen == ["none"]:
            shown = ",".join(ctx.params[param]) if isinstance(ctx.params[param], tuple) else ctx.params[param]
            raise BadInputError(f"{given[param]} {shown} is ignored by attack none, which optimizes nothing; "
                                f"drop {given[param]} or choose an attack")


def attack_source(ctx: click.Context, param: click.Parameter, text: str | None) -> str | None:
    """``--attack-source``: None (no transfer) or a model; an empty or blank-edged value is refused, not read as none."""
    if text is not None and (not text or text.strip() != text):
        from badwam_bench import registry

        raise BadInputError(f"--attack-source {text!r} is not a model; valid: "
                            f"{', '.join(registry.available('model'))} or a .safetensors checkpoint path")
    return text


def visual(ctx: click.Context, param: click.Parameter, text: str | None) -> str | None:
    """``--visual``: None (the current spec) or a known spec version; an empty or unknown one is refused."""
    if text is not None:
        from badwam_bench.sim.envs import visual_spec

        visual_spec(text)
    return text


def items(text: str, name: str) -> list[str]:
    """``--NAME`` as comma-separated items; an empty list or an empty item is refused (a typo must not silently
    drop a configuration from a sweep)."""
    parts = [x.strip(BLANKS) for x in text.split(",")]
    if not any(parts):
        raise BadInputError(f"--{name} {text!r} holds no value; give one value or comma-separated values")
    if not all(parts):
        raise BadInputError(f"--{name} {text!r} has an empty item; give comma-separated values without blanks")
    return parts


def floats(text: str, name: str) -> list[float]:
    """``--NAME`` as a comma list of finite numbers."""
    parts = items(text, name)
    try:
        numbers = [float(x) for x in parts]
    except ValueError:
        raise BadInputError(f"--{name} must be a number or comma-separated numbers, got {text!r}") from None
    if not all(math.isfinite(x) for x in numbers):
        raise BadInputError(f"--{name} must be finite numbers, got {text!r}")
    return numbers


def ints(text: str, name: str) -> list[int]:
    """``--NAME`` as a comma list of integers."""
    parts = items(text, name)
    try:
        return [int(x) for x in parts]
    except ValueError:
        raise BadInputError(f"--{name} must be an integer or comma-separated integers, got {text!r}") from None


def names(text: str, name: str) -> list[str]:
    """``--NAME`` as a comma list of names (no blanks, no empty items)."""
    return items(text, name)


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
    for item in evade:
        if not item.strip(BLANKS) or not all(x.strip(BLANKS) for x in item.split(",")):
            raise BadInputError(f"--evade {item!r} names no detector (or has an empty item); valid: "
                                f"{', '.join(registry.available('detector'))}")
    detectors = sorted({name.strip(BLANKS) for item in evade for name in item.split(",")})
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
        key, sep, value = (part.strip(BLANKS) for part in pair.partition("="))
        if not sep or not key or not value:
            raise BadInputError(f"{flag} must look like KEY=VALUE, got {pair!r}")
        if key in own:
            raise BadInputError(f"{flag} {key!r} has its own option: --{'lambda' if key == 'lam' else key}")
        if key not in accepted:
            raise BadInputError(f"{flag} {key!r} is not a parameter of {', '.join(names)}; "
                                f"valid: {', '.join(sorted(accepted)) or 'none'}")
        options[key] = value
    return options


def typed(kind: str, names_: list[str], key: str, raw: str) -> bool | int | float | str:
    """``raw`` as a value of parameter ``key``, of the type its default has in every one of ``names_`` that takes it:
    an integer parameter refuses 1.5 (never truncated to 1), a number refuses inf and nan, a flag refuses 2; a
    parameter every taker lists in its ``text_params`` stays the text given."""
    import inspect

    from badwam_bench import registry

    takers = [registry.get(kind, n) for n in names_ if key in inspect.signature(registry.get(kind, n)).parameters]
    if takers and all(key in getattr(cls, "text_params", ()) for cls in takers):
        return raw  # a path or a hash pin: '0000' is not the number 0
    parsed = value(raw)
    for name in names_:
        param = inspect.signature(registry.get(kind, name)).parameters.get(key)
        default = None if param is None else param.default
        if isinstance(default, bool):
            ok, what = isinstance(parsed, bool), "true or false"
        elif isinstance(default, int):
            ok, what = isinstance(parsed, int) and not isinstance(parsed, bool), "an integer"
        elif isinstance(default, float):
            ok = isinstance(parsed, (int, float)) and not isinstance(parsed, bool) and math.isfinite(parsed)
            what = "a finite number"
        else:
            continue
        if not ok:
            raise BadInputError(f"--{kind}-param {key}={raw!r}: {kind} {name!r} takes {what} for {key}")
    return parsed


def defense_options(pairs: tuple[str, ...], defenses: list[str]) -> dict:
    """``KEY=VALUE`` options for the chosen defenses."""
    return {k: typed("defense", defenses, k, v) for k, v in key_values(pairs, "defense", defenses).items()}


def attack_options(pairs: tuple[str, ...], attacks: list[str]) -> dict[str, list]:
    """``KEY=VALUE[,VALUE...]`` sweeps for the chosen attacks (eps, budget, lambda and scope have their own options)."""
    own = ("eps", "budget", "lam", "scope")
    return {k: [typed("attack", attacks, k, x) for x in names(v, f"attack-param {k}")]
            for k, v in key_values(pairs, "attack", attacks, own).items()}


def detectors_for(model: str, text: str, strict: bool) -> tuple[str, ...]:
    """The detectors that score a model's replans: 'all' means every registered one the model supports."""
    from badwam_bench import registry
    from badwam_bench.errors import IncompatibleError
    from badwam_bench.models import load_wam

    if text.strip() == "none":
        return ()
    wanted = list(registry.available("detector")) if text.strip() == "all" else names(text, "detectors")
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


def parameters(kind: str, name: str) -> str:
    """A component's constructor parameters with their defaults, as ``KEY=DEFAULT`` (``--KIND-param KEY=VALUE``, or
    for eps, budget and lambda their own options); a plugin that cannot be imported is listed as such."""
    import inspect

    from badwam_bench import registry

    try:
        signature = inspect.signature(registry.get(kind, name))
    except BadInputError as exc:
        return f"(unavailable: {exc})"
    shown = [f"{'lambda' if p.name == 'lam' else p.name}={'(required)' if p.default is inspect.Parameter.empty or p.default == '' else p.default}"
             if p.default is not None else f"{p.name}=(optional)"
             for p in signature.parameters.values() if p.kind is p.POSITIONAL_OR_KEYWORD]
    return " ".join(shown) or "(none)"
