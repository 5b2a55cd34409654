"""How far the design can be trusted in floating point: its decisions' margins and its sensitivity.

* :mod:`.decisions`: every threshold the design chooses at, recorded with its value.
* :mod:`.perturb`: the plant models moved by a few ulps (what another CPU's rounding does).
* :mod:`.sensitivity`: the design redone on perturbed plants; the coefficients' largest relative
  change and each decision's measured error and margin (``design --json`` ``numerics``).
"""
from .decisions import Decision, DecisionLog, decide, note, recording

__all__ = ["Decision", "DecisionLog", "decide", "note", "recording"]
