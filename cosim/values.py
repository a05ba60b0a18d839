"""Values for FMI variables: one conversion from user input to a variable's FMI type."""
from __future__ import annotations

_TRUE, _FALSE = ("true", "1"), ("false", "0")


def fmi_value(var_type: str, value):
    """``value`` as a Python value of FMI type ``var_type`` (Real, Integer, Enumeration,
    Boolean, String).

    Raises
    ------
    ValueError
        If ``value`` does not denote a value of that type (e.g. 2.5 for an Integer, "maybe"
        for a Boolean).
    """
    try:
        if var_type == "Real":
            return float(value)
        if var_type in ("Integer", "Enumeration"):
            f = float(value)
            if f != int(f):
                raise ValueError
            return int(f)
        if var_type == "Boolean":
            if isinstance(value, str):
                text = value.strip().lower()
                if text not in _TRUE + _FALSE:
                    raise ValueError
                return text in _TRUE
            return bool(value)
        return str(value)
    except (TypeError, ValueError, OverflowError):
        raise ValueError(f"{value!r} is not a valid {var_type}") from None


def with_article(word: str) -> str:
    """``"an output"``, ``"a parameter"``: for messages that name a causality or a type."""
    return f"{'an' if word[:1].lower() in 'aeiou' else 'a'} {word}"
