"""Validation of configuration values.

Every number that enters the framework from a file or a keyword goes through one of these checks,
so a bad value is refused with a message that names the field, the value and what is allowed.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from collections.abc import Callable, Iterable, Sequence
from dataclasses import field
from pathlib import Path
from typing import Any

import tomli_w

# A config file is a few kilobytes; a bound keeps `--config /dev/zero` (or a log file given by
# mistake) from filling the memory before the parser says it is not TOML.
MAX_TOML_BYTES = 16 * 1024 * 1024
_BOM = b"\xef\xbb\xbf"


def read_toml(path, what: str) -> dict:
    """The tables of a TOML file; a missing, unreadable or malformed file is a ConfigError naming it.

    A UTF-8 byte-order mark at the start is accepted and skipped (editors on Windows write one; the
    text is the same), any other byte that is not UTF-8 is refused with its position."""
    path = Path(path)
    try:
        kind = "directory" if path.is_dir() else "special" if path.exists() and not path.is_file() else None
    except (OSError, ValueError):  # a NUL in the name, a name too long: open() below says which
        kind = None
    if kind == "directory":
        raise ConfigError(what, str(path), "is a directory; give the path of a TOML file")
    if kind == "special":  # a FIFO or a device (/dev/zero) could block or never end
        raise ConfigError(what, str(path), "is not a regular file; give the path of a TOML file")
    try:
        with path.open("rb") as fh:
            raw = fh.read(MAX_TOML_BYTES + 1)
    except FileNotFoundError:
        raise ConfigError(what, str(path), "no such file") from None
    except (OSError, ValueError) as err:  # permission denied, a NUL in the name, a name too long, ...
        raise ConfigError(what, str(path), f"cannot be read ({err})") from None
    if len(raw) > MAX_TOML_BYTES:
        raise ConfigError(what, str(path), f"is larger than {MAX_TOML_BYTES // 2**20} MiB: not a config file")
    if raw.startswith(_BOM):
        raw = raw[len(_BOM):]
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as err:
        line = raw[: err.start].count(b"\n") + 1
        raise ConfigError(what, str(path), f"is not UTF-8 text (byte {raw[err.start]:#04x} at line {line}); "
                                           f"save it as UTF-8") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(what, str(path), f"is not valid TOML ({err})") from None
    except (ValueError, RecursionError) as err:  # an integer of > 4300 digits, arrays nested thousands deep
        raise ConfigError(what, str(path), f"is not a TOML file this reader accepts ({type(err).__name__}: "
                                           f"{str(err)[:120]})") from None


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


def _is_finite_number(value: Any) -> bool:
    """A real number that converts to a finite float (an int of 400 digits does not: OverflowError)."""
    if not _is_number(value):
        return False
    try:
        return math.isfinite(float(value))
    except OverflowError:
        return False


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
    if not _is_finite_number(value):
        raise ConfigError(field, value, f"must be a finite number{rng}")
    v = float(value)
    if lo is not None and (v < lo or (lo_open and v == lo)):
        raise ConfigError(field, value, f"must be a finite number{rng}")
    if hi is not None and (v > hi or (hi_open and v == hi)):
        raise ConfigError(field, value, f"must be a finite number{rng}")
    return v


def check_bool(field: str, value: Any) -> bool:
    if getattr(getattr(value, "dtype", None), "kind", None) == "b" and getattr(value, "ndim", None) == 0:  # numpy's
        value = value.item()
    if not isinstance(value, bool):
        raise ConfigError(field, value, "must be true or false")
    return value


def check_choice(field: str, value: Any, choices: Sequence[str]) -> str:
    if not isinstance(value, str) or value not in choices:
        raise ConfigError(field, value, "must be one of " + ", ".join(repr(c) for c in choices))
    return value


def check_str(field: str, value: Any, max_len: int | None = None) -> str:
    if not isinstance(value, str):
        raise ConfigError(field, value, "must be a string" + (f" of at most {max_len} characters" if max_len else ""))
    if max_len is not None and len(value) > max_len:
        raise ConfigError(field, value[:40] + "...", f"must be a string of at most {max_len} characters")
    if any(ord(c) < 32 or ord(c) == 127 for c in value):
        raise ConfigError(field, value, "must be a string without control characters (tab, newline, NUL, ...)")
    return value


# Coordinates and heights are bounded far beyond any map (4096 cells, heights in metres), so every
# number converts to int64 and float64 and their arithmetic stays finite; the map's own bounds are
# checked afterwards (`scenario._validate_geometry`) with the exact range in the message.
MAX_COORDINATE = 1e6


def check_points(field: str, value: Any, width: int, allowed: str, max_rows: int | None = None,
                 bound: float = MAX_COORDINATE) -> list[list[Any]]:
    """A list of at most `max_rows` rows of `width` numbers each, every one of magnitude <= bound
    (the value of a TOML array of arrays)."""
    shape = getattr(value, "shape", None)
    n = shape[0] if shape else (len(value) if isinstance(value, (list, tuple)) else None)
    if max_rows is not None and n is not None and n > max_rows:  # before converting a huge array
        raise ConfigError(field, f"<{n} rows>", f"must hold at most {max_rows} rows of [{allowed}]")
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
        for v in row:
            if not _is_finite_number(v):
                raise ConfigError(f"{field}[{i}]", list(row), f"must hold {width} finite numbers [{allowed}]")
            if abs(v) > bound:
                raise ConfigError(f"{field}[{i}]", list(row), f"must hold {width} numbers [{allowed}] of "
                                                              f"magnitude <= {bound:g}")
        rows.append(list(row))
    return rows


def check_keys(section: str, data: dict, allowed: Iterable[str]) -> None:
    """Refuse unknown keys, so a typo never silently falls back to a default."""
    if not isinstance(data, dict):
        raise ConfigError(section or "configuration", data, "must be a table of key = value pairs")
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
    range and the enforced one are the same object. It may be given as a function, for a rule whose
    choices are only known when it is used (the learners of the registry, plugins included)."""

    def __init__(self, fn: Callable[[str, Any], Any], allowed: str | Callable[[], str]):
        self.fn = fn
        self._allowed = allowed

    @property
    def allowed(self) -> str:
        return self._allowed() if callable(self._allowed) else self._allowed

    def __call__(self, name: str, value: Any) -> Any:
        return self.fn(name, value)

    def __repr__(self) -> str:
        return f"Rule({self.allowed!r})"


def param(default: Any, check: Rule, doc: str = "", before: Any = None) -> Any:
    """A dataclass field with its rule and a one-line description. `before`: for a key added after runs were
    written without it whose default is not what those runs did, the value they ran with (`absent_values`)."""
    meta = {"check": check, "doc": doc, **({"before": before} if before is not None else {})}
    if isinstance(default, (list, dict)) or hasattr(default, "shape"):
        return field(default_factory=lambda: default.copy(), metadata=meta)
    return field(default=default, metadata=meta)


def absent_values(cls) -> dict[str, Any]:
    """What a key missing from a table that the project wrote (a run's config.toml, a checkpoint's config) meant
    when it was written: the key did not exist yet, so the run ran with its `before` value where it has one, else
    with its default."""
    out = {}
    for f in dataclasses.fields(cls):
        if "before" in f.metadata:
            out[f.name] = f.metadata["before"]
        elif f.default is not dataclasses.MISSING and f.default is not None:
            out[f.name] = f.default
    return out


def int_in(lo=None, hi=None) -> Rule:
    return Rule(lambda name, v: check_int(name, v, lo, hi), "integer" + _range_text(lo, hi))


def float_in(lo=None, hi=None, lo_open=False, hi_open=False) -> Rule:
    return Rule(lambda name, v: check_float(name, v, lo, hi, lo_open, hi_open),
                "number" + _range_text(lo, hi, lo_open, hi_open))


def one_of(*choices) -> Rule:
    return Rule(lambda name, v: check_choice(name, v, choices), "one of " + ", ".join(f'"{c}"' for c in choices))


def one_of_now(choices: Callable[[], Sequence[str]]) -> Rule:
    """`one_of` with the choices read when a value is checked (e.g. the names of the registered learners)."""
    return Rule(lambda name, v: check_choice(name, v, tuple(choices())),
                lambda: "one of " + ", ".join(f'"{c}"' for c in choices()))


def boolean() -> Rule:
    return Rule(check_bool, "true or false")


def text(max_len: int = 200) -> Rule:
    return Rule(lambda name, v: check_str(name, v, max_len),
                f"string of at most {max_len} characters, no control characters")


def points(width: int, what: str, min_rows: int = 0, more: str = "", max_rows: int = 4096) -> Rule:
    def check(name, v):
        rows = check_points(name, v, width, what, max_rows)
        if len(rows) < min_rows:
            raise ConfigError(name, v, f"must hold at least {min_rows} row(s) of [{what}]")
        return rows

    count = f"{min_rows} to {max_rows}" if min_rows else f"at most {max_rows}"
    allowed = f"list of [{what}], {count}" + (f"; {more}" if more else "")
    return Rule(check, allowed)


# ---------------------------------------------------------------------- dataclasses as TOML tables
def from_table(cls, data: dict[str, Any] | None, section: str):
    """Build dataclass `cls` from a TOML table, validating every value and refusing unknown keys."""
    if data is None:
        data = {}
    names = [f.name for f in dataclasses.fields(cls)]
    check_keys(section, data, names)  # also refuses a table given as a list or a number (`env = [1, 2]`)
    data = dict(data)
    values = {}
    for f in dataclasses.fields(cls):
        v = data.get(f.name, f.default)
        check = f.metadata.get("check")
        # None means "unset" only where it is the default (TOML has no null; a dict may pass one)
        unset = v is None and f.default is None
        values[f.name] = check(f"{section}.{f.name}", v) if check is not None and not unset else v
    return cls(**values)


def to_table(obj) -> dict[str, Any]:
    """A dataclass as a TOML table (None values are left out: TOML has no null)."""
    return {k: v for k, v in dataclasses.asdict(obj).items() if v is not None}


def dump_toml(data: dict[str, Any]) -> str:
    """TOML text; floats are written so that reading them back gives the same float."""
    _check_finite(data, "")
    return tomli_w.dumps(data, multiline_strings=False)


def _check_finite(data, where):
    if isinstance(data, dict):
        for k, v in data.items():
            _check_finite(v, f"{where}.{k}" if where else k)
    elif isinstance(data, (list, tuple)):
        for i, v in enumerate(data):
            _check_finite(v, f"{where}[{i}]")
    elif isinstance(data, float) and not math.isfinite(data):
        raise ConfigError(where, data, "must be finite to be written")
