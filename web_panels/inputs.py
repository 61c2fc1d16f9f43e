"""Typed values from the browser's text fields: a field the user typed into is parsed when it is used, and a
value that is not what the field takes is refused with one message naming the field, the value and the
accepted range (a number input would silently keep its previous value or turn a huge number into 0)."""

from __future__ import annotations

MAX_SEED = 2**31 - 1  # numpy, torch and SAPIEN all take seeds this large


class InputError(ValueError):
    """A typed value is not what its field takes."""


def parse_int(value, field: str, lo: int, hi: int) -> int:
    """``value`` (text or a number) as a whole number in [lo, hi], else ``InputError`` naming ``field``."""
    text = str(value).strip()
    try:
        if isinstance(value, bool):
            raise ValueError
        if isinstance(value, float):
            if not value.is_integer():
                raise ValueError
            n = int(value)
        else:
            n = int(text.replace("_", ""), 10)
    except (ValueError, OverflowError):
        raise InputError(f"{field}: {text[:40]!r} is not a whole number (use {lo} to {hi})") from None
    if not lo <= n <= hi:
        raise InputError(f"{field}: {n} is outside {lo} to {hi}")
    return n
