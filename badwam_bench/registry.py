"""Name registries for attacks, defenses, detectors and models (WAMs), filled from package entry points.

Built-ins register through the same entry-point groups a third-party plugin uses, so a plugin is
one class plus one line in its own ``pyproject.toml``. Two entry points with one name are an
error that names both sources, never a silent shadowing.
"""

from __future__ import annotations

import inspect
from functools import cache
from importlib.metadata import Distribution, EntryPoint, entry_points
from typing import Any

from badwam_bench.errors import BadInputError

GROUPS = {"attack": "badwam_bench.attacks", "defense": "badwam_bench.defenses", "detector": "badwam_bench.detectors",
          "model": "badwam_bench.models"}


def _source(ep: EntryPoint) -> str:
    dist = getattr(ep, "dist", None)
    return "{} {}".format(*_name_and_version(dist)) if dist is not None else ep.value


@cache
def _name_and_version(dist: Distribution) -> tuple[str, str]:
    """A distribution's (name, version), read once: each ``Distribution.name`` or ``.version`` parses its METADATA file
    anew, and a run asks for its plugins' identity hundreds of times (about half a second a command)."""
    return dist.name, dist.version


@cache
def _entries(kind: str) -> dict[str, EntryPoint]:
    found: dict[str, EntryPoint] = {}
    for ep in entry_points(group=GROUPS[kind]):
        if ep.name in found and found[ep.name].value != ep.value:
            raise BadInputError(f"two {kind}s are named {ep.name!r}: {found[ep.name].value} ({_source(found[ep.name])}) "
                                f"and {ep.value} ({_source(ep)}); uninstall or rename one")
        found[ep.name] = ep
    return found


def available(kind: str) -> dict[str, str]:
    """Registered names of one kind, each with where it comes from (distribution and object)."""
    return {name: f"{ep.value} [{_source(ep)}]" for name, ep in sorted(_entries(kind).items())}


def distribution(kind: str, name: str) -> tuple[str, str]:
    """(name, version) of the installed distribution that registers ``name`` (("unknown", "") without one)."""
    dist = getattr(_entries(kind).get(name), "dist", None)
    return _name_and_version(dist) if dist is not None else ("unknown", "")


def is_builtin(kind: str, name: str) -> bool:
    """Whether ``name`` is one of badwam-bench's own components (its tests cover it) rather than a third party's."""
    dist = getattr(_entries(kind).get(name), "dist", None)
    return dist is not None and _name_and_version(dist)[0] == "badwam-bench"


def get(kind: str, name: str) -> type:
    """The class registered under ``name``; an unknown name or a plugin that fails to import is one line."""
    entries = _entries(kind)
    if name not in entries:
        listing = ", ".join(f"{n} ({_source(ep)})" for n, ep in sorted(entries.items()))
        raise BadInputError(f"unknown {kind} {name!r}; valid: {listing}")
    try:
        found = entries[name].load()
    except Exception as exc:  # a third-party plugin may fail in any way; report it in one line
        raise BadInputError(f"{kind} plugin {name!r} ({entries[name].value}) failed to import: "
                            f"{type(exc).__name__}: {exc}") from None
    base = _base(kind)
    if not (inspect.isclass(found) and issubclass(found, base) if base is not None else callable(found)):
        wanted = f"a subclass of {base.__module__}.{base.__qualname__}" if base is not None else "a class or function"
        raise BadInputError(f"{kind} plugin {name!r} ({entries[name].value}) is {type(found).__name__} "
                            f"{repr(found)[:40]}, not {wanted}")
    return found


def _base(kind: str) -> type | None:
    """The class every plugin of ``kind`` extends (imported here, late: those modules import the registry); a model is
    any class or function that returns one."""
    if kind == "attack":
        from badwam_bench.attacks.base import Attack

        return Attack
    if kind == "defense":
        from badwam_bench.defense import Defense

        return Defense
    if kind == "detector":
        from badwam_bench.detection import Detector

        return Detector
    return None


def create(kind: str, name: str, **options: Any) -> Any:
    """Instantiate ``name`` with the options its constructor accepts (others are not its business)."""
    cls = get(kind, name)
    accepted = inspect.signature(cls).parameters
    kwargs = {k: v for k, v in options.items() if k in accepted and v is not None}
    try:
        return cls(**kwargs)
    except BadInputError:
        raise
    except Exception as exc:
        raise BadInputError(f"{kind} plugin {name!r} failed to construct: {type(exc).__name__}: {exc}") from None


def build(kind: str, name: str, params: dict[str, Any]) -> Any:
    """Rebuild ``name`` from exactly the parameters its ``params()`` reported (no option is dropped).

    A class may define ``from_params`` when its ``params()`` keys differ from its constructor's.
    """
    cls = get(kind, name)
    make = getattr(cls, "from_params", None) or (lambda p: cls(**p))
    try:
        return make(params)
    except BadInputError:
        raise
    except Exception as exc:  # a third-party plugin may fail in any way; report it in one line
        raise BadInputError(f"{kind} plugin {name!r} cannot be built from {params}: {type(exc).__name__}: {exc}") from None


def kind_of(name: str, kind: str | None, kinds: tuple[str, ...]) -> str:
    """The one of ``kinds`` the registered plugin ``name`` is (``kind`` if given and valid); a name two of them hold
    needs ``kind``. Every refusal is one line naming the registered names."""
    if kind is not None:
        if kind not in kinds:
            raise BadInputError(f"unknown kind {kind!r}; valid: {', '.join(kinds)}")
        get(kind, name)
        return kind
    holding = [k for k in kinds if name in available(k)]
    if not holding:
        spelled = f"{', '.join(kinds[:-1])} or {kinds[-1]}" if len(kinds) > 1 else kinds[0]
        raise BadInputError(f"{name!r} is not a registered {spelled}; valid: "
                            + "; ".join(f"{k}s: {', '.join(available(k))}" for k in kinds))
    if len(holding) > 1:
        raise BadInputError(f"{name!r} is registered as {' and '.join(holding)}; pass --kind {' or --kind '.join(holding)}")
    return holding[0]
