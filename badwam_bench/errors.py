"""The one exception type that the CLI turns into a one-line message and exit code 2."""


class BadInputError(ValueError):
    """Raised for input a user can fix: unknown names, bad numbers, corrupt files."""


class IncompatibleError(BadInputError):
    """A valid model and a valid attack that cannot be combined (e.g. img-pres on action-only)."""


def choose(kind: str, value: str, valid: list[str] | tuple[str, ...]) -> str:
    """Return ``value`` if it is one of ``valid``, else raise a one-line error listing the choices."""
    if value not in valid:
        raise BadInputError(f"unknown {kind} {value!r}; valid: {', '.join(valid)}")
    return value
