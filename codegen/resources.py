"""Locate the shipped data directories (templates, C runtime, examples).

In a source checkout they sit at the top level (``templates/``,
``firmware/runtime/``...).  In an installed wheel, pyproject.toml maps them to
``codegen/_data/``.  Both layouts are found here and nowhere else.
"""
from __future__ import annotations

from pathlib import Path

__all__ = ["data_dir", "templates_dir", "runtime_dir", "host_dir", "examples_dir", "default_config"]

_PACKAGE = Path(__file__).resolve().parent


def data_dir(relative: str) -> Path:
    """Return the directory ``relative`` (e.g. ``"firmware/runtime"``)."""
    for base in (_PACKAGE / "_data", _PACKAGE.parent):
        candidate = base / relative
        if candidate.is_dir():
            return candidate
    raise FileNotFoundError(f"servogen data directory {relative!r} is missing from the installation")


def templates_dir() -> Path:
    return data_dir("templates")


def runtime_dir() -> Path:
    return data_dir("firmware/runtime")


def host_dir() -> Path:
    return data_dir("firmware/host")


def examples_dir() -> Path:
    return data_dir("examples")


def default_config() -> Path:
    """The shipped drive, ``examples/mini_odd.toml``."""
    return examples_dir() / "mini_odd.toml"
