"""Validation of configuration values.

Every number that enters the framework from a file or a keyword goes through one of these checks,
so a bad value is refused with a message that names the field, the value and what is allowed.
"""

from __future__ import annotations

import math
from dataclasses import field
from typing import Any, Callable, Iterable, Sequence


def read_toml(path, what: str) -> dict:
    """The tables of a TOML file; a missing or malformed file is a ConfigError naming it."""
    import tomllib
    from pathlib import Path

    path = Path(path)
    try:
        with path.open("rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise ConfigError(what, str(path), "no such file") from None
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(what, str(path), f"is not valid TOML ({err})") from None


class ConfigError(ValueError):
    """A configuration value is invalid. The message names the field, the value and what is allowed."""

    def __init__(self, field: str, value: Any, allowed: str):
        self.field = field
        self.value = value
        self.allowed = allowed
        super().__init__(f"{field} = {value!r}: {allowed}")


def _is_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def check_int(field: str, value: Any, lo: int | None = None, hi: int | None = None) -> int:
    """An integer in [lo, hi] (either bound optional)."""
    if hasattr(value, "item") and not isinstance(value, (list, tuple)):  # numpy scalar
        value = value.item()
    rng = _range_text(lo, hi)
    if not _is_int(value):
        raise ConfigError(field, value, f"must be an integer{rng}")
    if (lo is not None and value < lo) or (hi is not None and value > hi):
        raise ConfigError(field, value, f"must be an integer{rng}")
    return int(value)


def check_float(
    field: str,
    value: Any,
    lo: float | None = None,
    hi: float | None = None,
    lo_open: bool = False,
    hi_open: bool = False,
) -> float:
    """A finite real number in the given interval (bounds optional, open or closed)."""
    if hasattr(value, "item") and not isinstance(value, (list, tuple)):
        value = value.item()
    rng = _range_text(lo, hi, lo_open, hi_open)
    if not _is_number(value) or not math.isfinite(value):
        raise ConfigError(field, value, f"must be a finite number{rng}")
    v = float(value)
    if lo is not None and (v < lo or (lo_open and v == lo)):
        raise ConfigError(field, value, f"must be a finite number{rng}")
    if hi is not None and (v > hi or (hi_open and v == hi)):
        raise ConfigError(field, value, f"must be a finite number{rng}")
    return v


def check_bool(field: str, value: Any) -> bool:
    if not isinstance(value, bool):
        raise ConfigError(field, value, "must be true or false")
    return value


def check_choice(field: str, value: Any, choices: Sequence[str]) -> str:
    if not isinstance(value, str) or value not in choices:
        raise ConfigError(field, value, "must be one of " + ", ".join(repr(c) for c in choices))
    return value


def check_str(field: str, value: Any) -> str:
    if not isinstance(value, str):
        raise ConfigError(field, value, "must be a string")
    return value


def check_points(field: str, value: Any, width: int, allowed: str) -> list[list[Any]]:
    """A list of rows of `width` numbers each (the value of a TOML array of arrays)."""
    if hasattr(value, "tolist"):
        value = value.tolist()
    if not isinstance(value, (list, tuple)):
        raise ConfigError(field, value, f"must be a list of [{allowed}] rows")
    rows = []
    for i, row in enumerate(value):
        if hasattr(row, "tolist"):
            row = row.tolist()
        if not isinstance(row, (list, tuple)) or len(row) != width:
            raise ConfigError(f"{field}[{i}]", row, f"must be a list of {width} numbers [{allowed}]")
        for j, v in enumerate(row):
            if not _is_number(v) or not math.isfinite(v):
                raise ConfigError(f"{field}[{i}]", list(row), f"must hold {width} finite numbers [{allowed}]")
        rows.append(list(row))
    return rows


def check_keys(section: str, data: dict, allowed: Iterable[str]) -> None:
    """Refuse unknown keys, so a typo never silently falls back to a default."""
    if not isinstance(data, dict):
        raise ConfigError(section, data, "must be a table of key = value pairs")
    allowed = list(allowed)
    for key in data:
        if key not in allowed:
            name = f"{section}.{key}" if section else key
            raise ConfigError(name, data[key], "unknown key; allowed keys: " + ", ".join(allowed))


def _range_text(lo, hi, lo_open=False, hi_open=False) -> str:
    if lo is None and hi is None:
        return ""
    if hi is None:
        return f" {'>' if lo_open else '>='} {lo}"
    if lo is None:
        return f" {'<' if hi_open else '<='} {hi}"
    return f" in {'(' if lo_open else '['}{lo}, {hi}{')' if hi_open else ']'}"


# ---------------------------------------------------------------------- rules of dataclass fields
class Rule:
    """A check of one field, callable as rule(field_name, value) -> value, that can describe itself.

    The description (`allowed`) is what the generated config reference prints, so the documented
    range and the enforced one are the same object."""

    def __init__(self, fn: Callable[[str, Any], Any], allowed: str):
        self.fn = fn
        self.allowed = allowed

    def __call__(self, name: str, value: Any) -> Any:
        return self.fn(name, value)

    def __repr__(self) -> str:
        return f"Rule({self.allowed!r})"


def param(default: Any, check: Rule, doc: str = "") -> Any:
    """A dataclass field with its rule and a one-line description."""
    if isinstance(default, (list, dict)) or hasattr(default, "shape"):
        return field(default_factory=lambda: default.copy(), metadata={"check": check, "doc": doc})
    return field(default=default, metadata={"check": check, "doc": doc})


def int_in(lo=None, hi=None) -> Rule:
    return Rule(lambda name, v: check_int(name, v, lo, hi), "integer" + _range_text(lo, hi))


def float_in(lo=None, hi=None, lo_open=False, hi_open=False) -> Rule:
    return Rule(lambda name, v: check_float(name, v, lo, hi, lo_open, hi_open),
                "number" + _range_text(lo, hi, lo_open, hi_open))


def one_of(*choices) -> Rule:
    return Rule(lambda name, v: check_choice(name, v, choices), "one of " + ", ".join(f'"{c}"' for c in choices))


def boolean() -> Rule:
    return Rule(check_bool, "true or false")


def text() -> Rule:
    return Rule(check_str, "string")


def points(width: int, what: str, min_rows: int = 0, more: str = "") -> Rule:
    def check(name, v):
        rows = check_points(name, v, width, what)
        if len(rows) < min_rows:
            raise ConfigError(name, v, f"must hold at least {min_rows} row(s) of [{what}]")
        return rows

    allowed = f"list of [{what}]" + (f", at least {min_rows}" if min_rows else "") + (f"; {more}" if more else "")
    return Rule(check, allowed)
