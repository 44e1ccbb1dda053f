"""The configuration-section toolkit: value specifications, strict Klipper-style parsing of
one TOML table into a frozen dataclass, and the documentation rows of its keys.

This module owns *how* a key is declared (``key(default, spec, doc, unit)`` on a dataclass
field), parsed (an unknown key, a wrong type or an out-of-range value is a problem naming
the dotted key and what is allowed; every problem of a table is collected, not just the
first), dumped back to plain TOML/JSON values and documented (:class:`KeyInfo`). It knows
no key of its own: each driver declares its section with it (``drivers.labmate.section``,
...), and ``noviced.config`` builds the daemon's whole file from it. A field declared with
:func:`interfaced` holds one of several section classes, chosen by the table's
``interface`` key (the backend registry, ``drivers.registry``). A section class may define
``validate(self, prefix, problems)`` for checks across its own keys; it runs once the
table has parsed. It imports nothing from ``noviced``.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import MISSING, dataclass, field, fields, is_dataclass
from typing import Any

from drivers import SectionError

log = logging.getLogger(__name__)

INVALID = object()  # what a spec returns for a value it refused (its problem is recorded)


# -- value specifications -------------------------------------------------------------------
def num(value: float) -> str:
    """A bound as an operator would write it: 100 rather than 100.0."""
    return str(int(value)) if float(value).is_integer() and abs(value) < 1e15 else repr(float(value))


def shown(value: object) -> str:
    """A value from the file, quoted like TOML so that '"20"' and '20' are told apart."""
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(value, bool):
        return "true" if value else "false"
    if value is None:
        return "null"
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(shown(v) for v in value) + "]"
    if isinstance(value, float):
        return num(value) if math.isfinite(value) else repr(value)
    return repr(value) if not isinstance(value, dict) else "a table"


def kind(value: object) -> str:
    if isinstance(value, bool):
        return "boolean"
    if isinstance(value, int):
        return "integer"
    if isinstance(value, float):
        return "float"
    if isinstance(value, str):
        return "string"
    if isinstance(value, (list, tuple)):
        return "array"
    if isinstance(value, Mapping):
        return "table"
    if value is None:
        return "null"
    return type(value).__name__  # TOML dates and times


def wrong_type(expected: str, value: object) -> str:
    quoted = "" if isinstance(value, (Mapping, list, tuple)) else " " + shown(value)
    return f"expected {expected}, got {kind(value)}{quoted}"


class Problems:
    """Collects problems and remembers which keys failed, so cross-checks skip them."""

    def __init__(self, unknown_hint: Callable[[str], str] = lambda name: "") -> None:
        self.lines: list[str] = []
        self.bad: set[str] = set()
        self.unknown_hint = unknown_hint  # added to an unknown key's problem (given the key's name)

    def add(self, key: str, text: str) -> None:
        self.lines.append(f"config key {key}: {text}")
        self.bad.add(key)

    def usable(self, *keys: str) -> bool:
        """Whether none of ``keys`` (nor anything inside or around them) failed to parse."""
        return not any(b == k or k.startswith((b + ".", b + "[")) or b.startswith((k + ".", k + "["))
                       for b in self.bad for k in keys)


class Spec:
    type_text = ""

    def range_text(self) -> str:
        return ""

    def parse(self, key: str, value: object, problems: Problems) -> Any:
        raise NotImplementedError

    def dump(self, value: Any) -> Any:
        return list(value) if isinstance(value, tuple) else value

    def document(self, name: str, f: Any, interface: str = "") -> Iterator[KeyInfo]:
        """The documentation row(s) of the key ``name`` declared by field ``f`` with this spec."""
        default = None if f.default is MISSING else self.dump(f.default)
        yield KeyInfo(name, self.type_text, default, self.range_text(), f.metadata["unit"], f.metadata["doc"],
                      interface, _required(f))


@dataclass(frozen=True)
class Number(Spec):
    integer: bool = False
    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    hi_open: bool = False

    @property
    def type_text(self) -> str:  # type: ignore[override]
        return "integer" if self.integer else "float"

    def range_text(self) -> str:
        if self.lo is None and self.hi is None:
            return ""
        if self.hi is None:
            return f"{'>' if self.lo_open else '>='} {num(self.lo)}"  # type: ignore[arg-type]
        if self.lo is None:
            return f"{'<' if self.hi_open else '<='} {num(self.hi)}"
        if not (self.lo_open or self.hi_open):
            return f"{num(self.lo)}..{num(self.hi)}"
        return f"{'(' if self.lo_open else '['}{num(self.lo)}, {num(self.hi)}{')' if self.hi_open else ']'}"

    def inside(self, value: float) -> bool:
        if self.lo is not None and (value <= self.lo if self.lo_open else value < self.lo):
            return False
        return self.hi is None or not (value >= self.hi if self.hi_open else value > self.hi)

    def parse(self, key: str, value: object, problems: Problems) -> Any:
        # TOML writes 20 for a float key naturally; the reverse (1.5 retries) is a mistake.
        if (isinstance(value, bool) or not isinstance(value, (int, float))
                or (self.integer and isinstance(value, float))):
            problems.add(key, wrong_type("an integer" if self.integer else "a number", value))
            return INVALID
        if isinstance(value, float) and not math.isfinite(value):
            problems.add(key, f"expected a finite number, got {value!r}")
            return INVALID
        if not self.inside(value):
            problems.add(key, f"{shown(value)} is out of range {self.range_text()}")
            return INVALID
        return int(value) if self.integer else float(value)


@dataclass(frozen=True)
class Bool(Spec):
    type_text = "bool"

    def parse(self, key: str, value: object, problems: Problems) -> Any:
        if not isinstance(value, bool):
            problems.add(key, wrong_type("true or false", value))
            return INVALID
        return value


@dataclass(frozen=True)
class Str(Spec):
    """A string; ``check`` returns what is wrong with it, or None."""

    check: Callable[[str], str | None] | None = None
    allowed: str = ""
    type_text = "string"

    def range_text(self) -> str:
        return self.allowed

    def parse(self, key: str, value: object, problems: Problems) -> Any:
        if not isinstance(value, str):
            problems.add(key, wrong_type("a string", value))
            return INVALID
        if "\x00" in value:
            problems.add(key, f"{shown(value)} contains a NUL character")
            return INVALID
        if self.check is not None:
            wrong = self.check(value)
            if wrong is not None:
                problems.add(key, f"{shown(value)} {wrong}")
                return INVALID
        return value


@dataclass(frozen=True)
class Choice(Spec):
    options: tuple[str, ...] = ()
    type_text = "string"

    def range_text(self) -> str:
        return " | ".join(f'"{o}"' for o in self.options)

    def parse(self, key: str, value: object, problems: Problems) -> Any:
        if not isinstance(value, str):
            problems.add(key, wrong_type("a string", value))
            return INVALID
        if value not in self.options:
            problems.add(key, f"{shown(value)} is not one of {', '.join(self.options)}")
            return INVALID
        return value


@dataclass(frozen=True)
class OrNone(Spec):
    """``inner`` or null. TOML has no null: leaving the key out gives the default None."""

    inner: Spec = field(default_factory=Spec)

    @property
    def type_text(self) -> str:  # type: ignore[override]
        return f"{self.inner.type_text} or none"

    def range_text(self) -> str:
        return self.inner.range_text()

    def parse(self, key: str, value: object, problems: Problems) -> Any:
        return None if value is None else self.inner.parse(key, value, problems)


def finite_numbers(key: str, value: object, count: int, problems: Problems) -> tuple[float, ...] | None:
    if not isinstance(value, (list, tuple)) or len(value) != count or not all(
            isinstance(v, (int, float)) and not isinstance(v, bool) for v in value):
        problems.add(key, wrong_type(f"an array of {count} numbers", value)
                     if not isinstance(value, (list, tuple)) else
                     f"expected an array of {count} numbers, got {shown(value)}")
        return None
    if not all(math.isfinite(v) for v in value):
        problems.add(key, f"expected finite numbers, got {shown(value)}")
        return None
    return tuple(float(v) for v in value)


@dataclass(frozen=True)
class Pair(Spec):
    """[low, high] with low < high, both inside [lo, hi] (the hardware's own bounds)."""

    lo: float = -math.inf
    hi: float = math.inf
    type_text = "[float, float]"

    def range_text(self) -> str:
        return f"{num(self.lo)}..{num(self.hi)}, low < high"

    def parse(self, key: str, value: object, problems: Problems) -> Any:
        pair = finite_numbers(key, value, 2, problems)
        if pair is None:
            return INVALID
        low, high = pair
        if not (self.lo <= low <= self.hi and self.lo <= high <= self.hi):
            problems.add(key, f"{shown(value)} is out of range {num(self.lo)}..{num(self.hi)}")
            return INVALID
        if not low < high:
            problems.add(key, f"{shown(value)}: the low end must be below the high end")
            return INVALID
        return pair


@dataclass(frozen=True)
class Vector(Spec):
    count: int = 1
    allowed: str = ""

    @property
    def type_text(self) -> str:  # type: ignore[override]
        return f"[float × {self.count}]"

    def range_text(self) -> str:
        return self.allowed

    def parse(self, key: str, value: object, problems: Problems) -> Any:
        vector = finite_numbers(key, value, self.count, problems)
        return INVALID if vector is None else vector


# -- declaring keys -------------------------------------------------------------------------
def key(default: Any, spec: Spec, doc: str, unit: str = "") -> Any:
    """A dataclass field that is one key of a section: its default, spec, meaning and unit."""
    return field(default=default, metadata={"spec": spec, "doc": doc, "unit": unit})


def section(cls: type, doc: str) -> Any:
    """A dataclass field that is a sub-table of the section, parsed as ``cls``."""
    return field(default_factory=cls, metadata={"doc": doc})


def interfaced(choices: Mapping[str, type], default: str, doc: str) -> Any:
    """A dataclass field that is a sub-table parsed as ``choices[table["interface"]]``
    (``default`` when the table names none). Each class in ``choices`` has an
    ``interface`` key of its own accepting only its own name."""
    if default not in choices:
        raise ValueError(f"default interface {default!r} is not one of {', '.join(choices)}")
    return field(default_factory=choices[default],
                 metadata={"doc": doc, "interfaces": dict(choices), "default_interface": default})


def number(lo: float | None = None, hi: float | None = None, lo_open: bool = False, hi_open: bool = False) -> Number:
    """A float in a range (``lo_open``/``hi_open``: that end excluded)."""
    return Number(False, lo, hi, lo_open, hi_open)


def integer(lo: int | None = None, hi: int | None = None) -> Number:
    """An integer in ``lo..hi``."""
    return Number(True, lo, hi)


def interface_key(name: str, doc: str) -> Any:
    """The ``interface`` key of a section class that only ``name`` selects."""
    return key(name, Choice((name,)), doc)


# -- parsing --------------------------------------------------------------------------------
def join(prefix: str, name: str) -> str:
    return f"{prefix}.{name}" if prefix else name


def _required(f: Any) -> bool:
    return f.default is MISSING and f.default_factory is MISSING


def sub_section(f: Any) -> type | None:
    """The dataclass a field holds as a sub-table (the default one for an interfaced field), or None."""
    if f.default_factory is not MISSING:
        made = f.default_factory()
        if is_dataclass(made):
            return type(made)
    return None


def unknown(prefix: str, name: object, known: Sequence[str], hint: str = "") -> str:
    return f"config key {join(prefix, str(name))}: unknown key (known here: {', '.join(known)}){hint}"


def parse_section(cls: type, data: object, prefix: str, problems: Problems, given: set[str]) -> Any:
    """One table -> ``cls``; a failed value falls back to its default so later checks can run.
    ``given`` collects the dotted keys present in the table."""
    if not isinstance(data, Mapping):
        problems.add(prefix, wrong_type("a table", data))
        return None if any(_required(f) for f in fields(cls)) else cls()
    known = [f.name for f in fields(cls)]
    for name in data:
        if name not in known:
            problems.lines.append(unknown(prefix, name, known, problems.unknown_hint(str(name))))
            problems.bad.add(join(prefix, str(name)))
    values: dict[str, Any] = {}
    for f in fields(cls):
        name = join(prefix, f.name)
        if f.name not in data:
            if _required(f):
                problems.add(name, "missing (required)")
            continue
        given.add(name)
        if "interfaces" in f.metadata:
            values[f.name] = parse_interfaced(f.metadata["interfaces"], f.metadata["default_interface"],
                                              data[f.name], name, problems, given)
            continue
        sub = sub_section(f)
        if sub is not None:
            values[f.name] = parse_section(sub, data[f.name], name, problems, given)
            continue
        value = f.metadata["spec"].parse(name, data[f.name], problems)
        if value is not INVALID:
            values[f.name] = value
    if any(_required(f) and f.name not in values for f in fields(cls)):
        return None  # a required key is missing or bad: the problem is already recorded
    made = cls(**values)
    validate = getattr(made, "validate", None)
    if callable(validate):
        validate(prefix, problems)
    return made


def parse_interfaced(choices: Mapping[str, type], default: str, data: object, prefix: str,
                     problems: Problems, given: set[str]) -> Any:
    """A table whose ``interface`` key (``default`` if absent) picks the class it is parsed as.
    An unknown interface is one problem naming ``PREFIX.interface``; the table's other keys
    are not judged then (they belong to no known backend), and the whole table counts as bad."""
    if not isinstance(data, Mapping):
        problems.add(prefix, wrong_type("a table", data))
        return choices[default]()
    name = data.get("interface", default)
    chosen = Choice(tuple(choices)).parse(join(prefix, "interface"), name, problems)
    if chosen is INVALID:
        problems.bad.add(prefix)
        return choices[default]()
    return parse_section(choices[chosen], data, prefix, problems, given)


def parse_table(cls: type, data: object, prefix: str) -> Any:
    """One table parsed alone as ``cls``; raises :class:`drivers.SectionError` listing every problem."""
    problems = Problems()
    made = parse_section(cls, data, prefix, problems, set())
    if problems.lines:
        raise SectionError(problems.lines)
    return made


def parse_choice(choices: Mapping[str, type], default: str, data: object, prefix: str) -> Any:
    """One table parsed alone as the class its ``interface`` key picks; raises
    :class:`drivers.SectionError` listing every problem."""
    problems = Problems()
    made = parse_interfaced(choices, default, data, prefix, problems, set())
    if problems.lines:
        raise SectionError(problems.lines)
    return made


def dump(obj: Any) -> dict[str, Any]:
    """A parsed section as plain dicts, lists and scalars (None where a key is unset)."""
    out: dict[str, Any] = {}
    for f in fields(obj):
        value = getattr(obj, f.name)
        out[f.name] = dump(value) if is_dataclass(value) else f.metadata["spec"].dump(value)
    return out


# -- documentation --------------------------------------------------------------------------
@dataclass(frozen=True)
class KeyInfo:
    """One key of the file, for documentation: type, default, allowed values, meaning;
    ``interface``: the backend whose section has this key ("" when every section has it);
    ``required``: the key has no default (``default`` is None then, as for a default of none)."""

    key: str
    type: str
    default: Any
    range: str
    unit: str
    doc: str
    interface: str = ""
    required: bool = False


def walk(cls: type, prefix: str, interface: str = "") -> Iterator[KeyInfo]:
    """Every key of ``cls`` in declaration order; an interfaced field gives its
    ``interface`` key, then each backend's keys (the default backend's first)."""
    for f in fields(cls):
        name = join(prefix, f.name)
        if "interfaces" in f.metadata:
            choices: Mapping[str, type] = f.metadata["interfaces"]
            default = f.metadata["default_interface"]
            yield KeyInfo(join(name, "interface"), "string", default, Choice(tuple(choices)).range_text(), "",
                          f"which backend opens {f.metadata['doc']}")
            for backend in sorted(choices, key=lambda b: b != default):
                yield from (info for info in walk(choices[backend], name, backend)
                            if info.key != join(name, "interface"))
            continue
        sub = sub_section(f)
        if sub is not None:
            yield from walk(sub, name, interface)
            continue
        spec: Spec = f.metadata["spec"]
        yield from spec.document(name, f, interface)


__all__ = [
    "INVALID",
    "Bool",
    "Choice",
    "KeyInfo",
    "Number",
    "OrNone",
    "Pair",
    "Problems",
    "Spec",
    "Str",
    "Vector",
    "dump",
    "finite_numbers",
    "integer",
    "interface_key",
    "interfaced",
    "join",
    "key",
    "kind",
    "num",
    "number",
    "parse_choice",
    "parse_interfaced",
    "parse_section",
    "parse_table",
    "section",
    "shown",
    "sub_section",
    "unknown",
    "walk",
    "wrong_type",
]
