"""The fixed-point arithmetic contract, in Python.

This module and ``firmware/runtime/servogen_fixed.h`` are the two
implementations of the contract written in the README ("Arithmetic
contract").  Tests compare them on edge cases; the integer model
(:mod:`codegen.intmodel`) uses only these functions.

* Coefficients and signals are two's-complement integers: signals of at most
  ``state_bits`` (int32 in C), coefficients of at most ``coef_bits``
  (int32), accumulators of at most ``acc_bits`` (int64).  Integrator states
  are accumulators: int64, kept across samples.
* A product is ``int64(c) * int64(x)``; products are summed in the
  accumulator in tap order.  No sum can overflow: every partial sum is bounded
  by the proof in :mod:`codegen.fixedpoint.quantize`.
* ``round_shift(acc, s)`` divides by 2^s and rounds (half up by default:
  ``floor((acc + 2^(s-1)) / 2^s)``).  C evaluates the floor without shifting
  a negative value, so it is defined behaviour in C99.
* Results are either proved to fit their word, or clamped/saturated
  explicitly (integrator clamps, DAC outputs).  Nothing ever wraps.
"""
from __future__ import annotations

from ..spec import Rounding

__all__ = ["round_shift", "rounding_error_range", "saturate", "word_max", "word_min"]


def word_max(bits: int) -> int:
    """Largest value of a signed ``bits``-bit word."""
    return (1 << (bits - 1)) - 1


def word_min(bits: int) -> int:
    return -(1 << (bits - 1))


def round_shift(acc: int, shift: int, mode: Rounding) -> int:
    """``acc / 2^shift`` rounded by ``mode`` (Python ints: exact, floor semantics of >>)."""
    if shift == 0:
        return acc
    if mode is Rounding.HALF_UP:
        return (acc + (1 << (shift - 1))) >> shift
    if mode is Rounding.FLOOR:
        return acc >> shift
    q = acc >> shift
    r = acc - (q << shift)
    half = 1 << (shift - 1)
    if r > half or (r == half and q & 1):
        q += 1
    return q


def rounding_error_range(mode: Rounding) -> tuple[float, float]:
    """Range of ``round_shift(acc, s) - acc / 2^s`` in output LSB (s >= 1)."""
    if mode is Rounding.FLOOR:
        return (-1.0, 0.0)
    return (-0.5, 0.5)


def saturate(value: int, lo: int, hi: int) -> int:
    return lo if value < lo else hi if value > hi else value
