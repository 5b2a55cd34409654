"""C99 integer literals as the generated code spells them (every literal the lowering prepares)."""
from __future__ import annotations

__all__ = ["c32", "c64"]


def c64(v: int) -> str:
    """An ``int64_t`` constant.  C99 7.18.4: the macro's argument is an unsuffixed, non-negative constant."""
    return f"INT64_C({v})" if v >= 0 else f"(-INT64_C({-v}))"


def c32(v: int) -> str:
    """An ``int32_t`` constant."""
    return f"INT32_C({v})" if v >= 0 else f"(-INT32_C({-v}))"
