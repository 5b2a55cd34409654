"""A strict reader over parsed TOML tables that names every field it rejects.

:class:`Table` wraps one TOML table with its dotted path.  Each ``take_*``
call reads and type-checks one key and remembers it, and :meth:`Table.done`
rejects keys nobody asked for, so a typo never passes silently.
"""
from __future__ import annotations

import difflib
import enum
import math
import re
from typing import Any, TypeVar

from .errors import NO_VALUE, ConfigError

__all__ = ["Table", "MISSING"]

E = TypeVar("E", bound=enum.Enum)


class _Missing:
    def __repr__(self) -> str:
        return "<missing>"


MISSING: Any = _Missing()


class Table:
    """A TOML table at ``path`` (``""`` for the document root)."""

    def __init__(self, data: Any, path: str):
        if not isinstance(data, dict):
            raise ConfigError(path or "<document>", data, "expected a table")
        self.data = data
        self.path = path
        self._used: set[str] = set()

    # ------------------------------------------------------------------ helpers
    def field(self, key: str | int) -> str:
        if isinstance(key, int):
            return f"{self.path}[{key}]"
        return f"{self.path}.{key}" if self.path else key

    def has(self, key: str) -> bool:
        return key in self.data

    def _get(self, key: str, default: Any) -> Any:
        self._used.add(key)
        if key in self.data:
            return self.data[key]
        if default is MISSING:
            unknown = [k for k in self.data if k not in self._used]
            near = difflib.get_close_matches(key, unknown, n=1)
            hint = f" (is '{near[0]}' a misspelling of it?)" if near else ""
            raise ConfigError(self.field(key), NO_VALUE, f"required field is missing{hint}")
        return default

    def done(self) -> None:
        """Reject every key of this table that was not read."""
        for key in self.data:
            if key not in self._used:
                known = ", ".join(sorted(self._used)) or "none"
                raise ConfigError(self.field(key), self.data[key], f"unknown key (expected one of: {known})")

    # ------------------------------------------------------------------ scalars
    def take_table(self, key: str, default: Any = MISSING) -> "Table":
        value = self._get(key, default)
        return Table(value, self.field(key))

    def take_float(self, key: str, default: Any = MISSING, *, positive: bool = False,
                   nonneg: bool = False, lo: float | None = None, hi: float | None = None) -> float:
        value = self._get(key, default)
        return check_float(value, self.field(key), positive=positive, nonneg=nonneg, lo=lo, hi=hi)

    def take_optional_float(self, key: str, **kw: Any) -> float | None:
        if key not in self.data:
            self._used.add(key)
            return None
        return self.take_float(key, **kw)

    def take_int(self, key: str, default: Any = MISSING, *, lo: int | None = None,
                 hi: int | None = None) -> int:
        value = self._get(key, default)
        name = self.field(key)
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(name, value, "expected an integer")
        if lo is not None and value < lo:
            raise ConfigError(name, value, f"must be at least {lo}")
        if hi is not None and value > hi:
            raise ConfigError(name, value, f"must be at most {hi}")
        return value

    def take_bool(self, key: str, default: Any = MISSING) -> bool:
        value = self._get(key, default)
        if not isinstance(value, bool):
            raise ConfigError(self.field(key), value, "expected true or false")
        return value

    def take_str(self, key: str, default: Any = MISSING, *, pattern: str | None = None,
                 what: str = "") -> str:
        value = self._get(key, default)
        name = self.field(key)
        if not isinstance(value, str):
            raise ConfigError(name, value, "expected a string")
        if pattern is not None and not re.fullmatch(pattern, value):
            raise ConfigError(name, value, f"must be {what or 'of the form ' + pattern}")
        return value

    def take_enum(self, key: str, enum_type: type[E], default: Any = MISSING) -> E:
        value = self._get(key, default)
        if isinstance(value, enum_type):
            return value
        choices = [m.value for m in enum_type]
        if not isinstance(value, str) or value not in choices:
            raise ConfigError(self.field(key), value, f"expected one of {choices}")
        return enum_type(value)

    # ------------------------------------------------------------------ arrays
    def take_floats(self, key: str, default: Any = MISSING, *, nonempty: bool = True) -> tuple[float, ...]:
        value = self._get(key, default)
        return check_floats(value, self.field(key), nonempty=nonempty)

    def take_complexes(self, key: str, default: Any = MISSING) -> tuple[complex, ...]:
        """An array of ``[re, im]`` pairs (or plain numbers for real values)."""
        value = self._get(key, default)
        name = self.field(key)
        if not isinstance(value, list):
            raise ConfigError(name, value, "expected an array of [re, im] pairs")
        out = []
        for i, item in enumerate(value):
            item_name = f"{name}[{i}]"
            if isinstance(item, list):
                if len(item) != 2:
                    raise ConfigError(item_name, item, "expected [re, im]")
                re_, im_ = (check_float(v, f"{item_name}[{j}]") for j, v in enumerate(item))
                out.append(complex(re_, im_))
            else:
                out.append(complex(check_float(item, item_name)))
        return tuple(out)

    def take_matrix(self, key: str, default: Any = MISSING) -> tuple[tuple[float, ...], ...]:
        value = self._get(key, default)
        name = self.field(key)
        if not isinstance(value, list) or not value:
            raise ConfigError(name, value, "expected a non-empty array of rows")
        rows = []
        for i, row in enumerate(value):
            rows.append(check_floats(row if isinstance(row, list) else [row], f"{name}[{i}]"))
        return tuple(rows)

    def take_strs(self, key: str, default: Any = MISSING, *, allowed: frozenset[str] | None = None) -> tuple[str, ...]:
        value = self._get(key, default)
        name = self.field(key)
        if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
            raise ConfigError(name, value, "expected an array of strings")
        for i, v in enumerate(value):
            if allowed is not None and v not in allowed:
                raise ConfigError(f"{name}[{i}]", v, f"expected one of {sorted(allowed)}")
        return tuple(value)

    def take_raw(self, key: str, default: Any = MISSING) -> Any:
        """The value as parsed, for fields that accept more than one type."""
        return self._get(key, default)

    def take_tables(self, key: str, default: Any = MISSING) -> list["Table"]:
        value = self._get(key, default)
        name = self.field(key)
        if not isinstance(value, list):
            raise ConfigError(name, value, "expected an array of tables")
        return [Table(item, f"{name}[{i}]") for i, item in enumerate(value)]


def check_float(value: Any, name: str, *, positive: bool = False, nonneg: bool = False,
                lo: float | None = None, hi: float | None = None) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(name, value, "expected a number")
    value = float(value)
    if not math.isfinite(value):
        raise ConfigError(name, value, "must be finite (NaN and inf are not accepted)")
    if positive and value <= 0:
        raise ConfigError(name, value, "must be positive")
    if nonneg and value < 0:
        raise ConfigError(name, value, "must not be negative")
    if lo is not None and value < lo:
        raise ConfigError(name, value, f"must be at least {lo:g}")
    if hi is not None and value > hi:
        raise ConfigError(name, value, f"must be at most {hi:g}")
    return value


def check_floats(value: Any, name: str, *, nonempty: bool = True) -> tuple[float, ...]:
    if not isinstance(value, list):
        raise ConfigError(name, value, "expected an array of numbers")
    if nonempty and not value:
        raise ConfigError(name, value, "must not be empty")
    return tuple(check_float(v, f"{name}[{i}]") for i, v in enumerate(value))
