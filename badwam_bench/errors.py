"""The one exception type that the CLI turns into a one-line message and exit code 2."""

from __future__ import annotations

import os
import re
import sysconfig
import unicodedata

DEBUG_HINT = "set BADWAM_DEBUG=1 for the traceback"
"""What the CLI's one line adds when it hides a plugin's traceback."""


class BadInputError(ValueError):
    """Raised for input a user can fix: unknown names, bad numbers, corrupt files."""


class IncompatibleError(BadInputError):
    """A valid model and a valid attack that cannot be combined (e.g. img-pres on action-only)."""


class PluginError(BadInputError):
    """A plugin's own code raised or hung: the CLI's one line ends with ``DEBUG_HINT``."""


def choose(kind: str, value: str, valid: list[str] | tuple[str, ...]) -> str:
    """Return ``value`` if it is one of ``valid``, else raise a one-line error listing the choices."""
    if value not in valid:
        raise BadInputError(f"unknown {kind} {value!r}; valid: {', '.join(valid)}")
    return value


_ESCAPES = re.compile(r"\x1b\[[0-?]*[ -/]*[@-~]|\x1b\][^\x07\x1b]*(?:\x07|\x1b\\)?|\x1b.?")  # CSI, OSC, other escapes


def one_line(text: object) -> str:
    """The first non-blank line of ``text`` without terminal escapes, control or format characters: what a plugin's
    message may show of itself (its later lines could pose as a traceback, its escapes could rewrite the terminal)."""
    for line in _ESCAPES.sub("", str(text)).splitlines():
        clean = "".join(c for c in line if unicodedata.category(c) not in ("Cc", "Cf")).strip()
        if clean:
            return clean
    return ""


def plugin_error(what: str, exc: BaseException) -> PluginError:
    """The one-line error for ``exc`` raised by a plugin's ``what`` (e.g. "model 'joint' predict")."""
    return PluginError(f"{what} raised {type(exc).__name__}: {one_line(exc)}".rstrip(": "))


_OWN = os.path.dirname(os.path.abspath(__file__)) + os.sep
_LIBRARIES = tuple({os.path.join(sysconfig.get_paths()[k], "") for k in ("purelib", "platlib")})
_STDLIB = os.path.join(sysconfig.get_paths()["stdlib"], "")


def raised_by_plugin(exc: BaseException) -> bool:
    """Whether ``exc`` is a ``PluginError``, or it or an exception it hides was raised outside badwam-bench and the
    standard library (in a plugin, or a library a plugin or model calls): a traceback worth ``DEBUG_HINT``."""
    seen: BaseException | None = exc
    while seen is not None:
        if isinstance(seen, PluginError):
            return True
        tb = seen.__traceback__
        while tb is not None and tb.tb_next is not None:
            tb = tb.tb_next
        if tb is not None:
            path = tb.tb_frame.f_code.co_filename
            where = os.path.abspath(path)
            if not path.startswith("<") and not where.startswith(_OWN) and (
                    where.startswith(_LIBRARIES) or not where.startswith(_STDLIB)):
                return True
        seen = seen.__cause__ or seen.__context__
    return False
