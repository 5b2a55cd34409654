"""Stage 7: IsrProgram -> ``<prefix>.h`` and ``<prefix>.c`` (Jinja2 templates).

The environment is strict (``StrictUndefined``) and the templates are dumb:
every name, literal and comment comes pre-formatted from
:func:`codegen.lower.lower`.  Output is deterministic: no timestamps, no
absolute paths, so regenerating gives byte-identical files.
"""
from __future__ import annotations

import jinja2

from .lower import IsrProgram
from .resources import templates_dir

__all__ = ["render", "environment"]


def environment() -> jinja2.Environment:
    return jinja2.Environment(
        loader=jinja2.FileSystemLoader(str(templates_dir())),
        undefined=jinja2.StrictUndefined,
        trim_blocks=True,
        lstrip_blocks=True,
        keep_trailing_newline=True,
        autoescape=False,
    )


def render(program: IsrProgram) -> dict[str, str]:
    """File name -> text of the generated C files."""
    env = environment()
    return {
        f"{program.prefix}.h": env.get_template("servo.h.j2").render(p=program),
        f"{program.prefix}.c": env.get_template("servo.c.j2").render(p=program),
    }
