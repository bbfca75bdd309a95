"""Which code computed a result: the plugin identities that store keys and detector scores carry.

Kept apart from ``identity`` (which loads models) and ``detection`` so that anything may import it
without an import circle: it needs only the registry.
"""

from __future__ import annotations

import json
from typing import Any

from badwam_bench import registry
from badwam_bench.errors import BadInputError

IDENTITY_LIMIT = 200
"""Longest an ``identity()`` string may be: it is part of every stored result's key and of each submission."""


def plugin_id(kind: str, name: str, built: Any) -> str:
    """An attack's, defense's or detector's identity in the store key: the distribution that registers it and its
    version, the class's ``revision``, and the plugin's own ``identity()`` string (e.g. a weights hash) if it has one.

    badwam-bench's own components carry their revision but not the package version: a release that changes no
    number must not discard every store (the golden-episode test catches a numeric change without a bump).
    """
    dist, version = registry.distribution(kind, name)
    text = f"{dist}@r{int(getattr(type(built), 'revision', 0))}" if dist == "badwam-bench" else \
        f"{dist}=={version}@r{int(getattr(type(built), 'revision', 0))}"
    own = getattr(built, "identity", None)
    if callable(own):
        try:
            value = own()
        except Exception as exc:  # a plugin may fail in any way
            raise BadInputError(f"{kind} plugin {name!r} identity() raised {type(exc).__name__}: {exc}".splitlines()[0]) from None
        if not isinstance(value, str) or not value or len(value) > IDENTITY_LIMIT or not value.isprintable():
            raise BadInputError(f"{kind} plugin {name!r} identity() returned {repr(value)[:60]}; expected a printable "
                                f"string of 1 to {IDENTITY_LIMIT} characters (such as a weights hash)")
        text += f"+{value}"
    return text


def scores_key(detector: Any) -> tuple[str, str]:
    """(name, JSON of its params and plugin identity): how a detector's scores are keyed in the store, so an edited
    detector plugin (a new version, revision or ``identity()``) scores its episodes anew."""
    own = {"params": detector.params(), "plugin": plugin_id("detector", detector.name, detector)}
    return detector.name, json.dumps(own, sort_keys=True)
