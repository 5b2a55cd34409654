"""Atomic outputs: a command writes everything, or nothing.

Files are written into a temporary sibling and moved into place with
``os.replace``; a directory is built whole beside its target and swapped in.
"""
from __future__ import annotations

import json
import os
import shutil
import sys
import tempfile
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

__all__ = ["json_text", "write_json", "write_files", "commit_files", "staged_dir"]


def json_text(doc: dict) -> str:
    return json.dumps(doc, indent=2) + "\n"


def write_json(path: str, doc: dict) -> None:
    """Write ``doc`` to ``path`` atomically ('-' is stdout)."""
    if path == "-":
        sys.stdout.write(json_text(doc))
        return
    commit_files({Path(path): json_text(doc)})


def write_files(directory: Path, files: dict[str, str | bytes]) -> None:
    """Write several files into ``directory``; none appears unless all were written."""
    commit_files({Path(directory) / name: content for name, content in files.items()})


def commit_files(files: dict[Path, str | bytes]) -> None:
    """Write every file to a temporary sibling first, then move them all into place."""
    staged: list[tuple[Path, Path]] = []
    try:
        for target, content in files.items():
            target.parent.mkdir(parents=True, exist_ok=True)
            fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", dir=target.parent)
            with os.fdopen(fd, "wb") as fh:
                fh.write(content.encode("utf-8") if isinstance(content, str) else content)
            staged.append((target, Path(tmp)))
        for target, tmp in staged:
            os.replace(tmp, target)
        staged.clear()
    finally:
        for _, tmp in staged:
            tmp.unlink(missing_ok=True)


@contextmanager
def staged_dir(target: Path) -> Iterator[Path]:
    """Yield an empty directory that replaces ``target`` only if the block succeeds."""
    target = Path(target)
    target.parent.mkdir(parents=True, exist_ok=True)
    work = Path(tempfile.mkdtemp(prefix=f".{target.name}.", dir=target.parent))
    try:
        yield work
    except BaseException:
        shutil.rmtree(work, ignore_errors=True)
        raise
    old = None
    if target.exists():
        old = Path(tempfile.mkdtemp(prefix=f".{target.name}.old.", dir=target.parent))
        os.replace(target, old / "x")
    os.replace(work, target)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)
