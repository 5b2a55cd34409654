"""Errors that reach the user as one line and exit code 2.

Every stage raises one of these for input it cannot accept; the CLI prints
``str(err)`` and exits 2, with no traceback.  Messages name the config field
(or CSV column) and the offending value, following scipy's ``abcd_normalize``.
"""
from __future__ import annotations

__all__ = ["ServogenError", "ConfigError", "DesignError", "RealizationError", "ToolchainError",
           "NO_VALUE"]

class _NoValue:
    def __reduce__(self):     # pickled by name: still ``NO_VALUE`` in another process
        return "NO_VALUE"


#: Pass as ``value`` when the message should name only the field.
NO_VALUE = _NoValue()


class ServogenError(Exception):
    """Base class: bad input or an unrealisable request (exit code 2)."""


class ConfigError(ServogenError):
    """A config field is missing, malformed or out of range.

    Parameters
    ----------
    field : str
        Dotted path of the field, e.g. ``plants.pzt.den[0]``.
    value : object
        The offending value (repr'd into the message).
    reason : str
        What is wrong and, where useful, what is expected.
    """

    def __init__(self, field: str, value: object, reason: str):
        self.field = field
        self.value = value
        self.reason = reason
        shown = "" if value is NO_VALUE else f" = {_short(value)}"
        super().__init__(f"{field}{shown}: {reason}")

    def __reduce__(self):    # picklable, so that a worker process can raise it (pipeline.checked_build)
        return (type(self), (self.field, self.value, self.reason))


class DesignError(ServogenError):
    """The design targets cannot be met; names the config field behind it."""

    def __init__(self, field: str, reason: str):
        self.field = field
        self.reason = reason
        super().__init__(f"{field}: {reason}")

    def __reduce__(self):
        return (type(self), (self.field, self.reason))


class RealizationError(ServogenError):
    """A block cannot be realised in the chosen word lengths."""


class ToolchainError(ServogenError):
    """A compiler or tool the requested stage needs is missing or failed."""


def _short(value: object, limit: int = 60) -> str:
    """A value as the config spells it: TOML booleans, full strings (paths), short lists."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return repr(value)
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."
