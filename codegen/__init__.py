"""servogen: dual-stage (VCM + PZT) focus servo design to bit-exact fixed-point C.

The import package is ``codegen``; the command is ``servogen`` (also
``python -m codegen``).  The pipeline's stages are listed in
:mod:`codegen.pipeline`.
"""
__version__ = "0.1.0"

from .config import load, loads  # noqa: E402
from .errors import ConfigError, DesignError, RealizationError, ServogenError, ToolchainError  # noqa: E402
from .pipeline import Build, build  # noqa: E402

__all__ = ["__version__", "load", "loads", "build", "Build", "ServogenError", "ConfigError",
           "DesignError", "RealizationError", "ToolchainError"]
