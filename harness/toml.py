"""A configuration written out as TOML (what ``noviced --config`` reads): the harness writes
the files it starts daemons on, so a run can be repeated by hand from them."""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from typing import Any


def to_toml(data: Mapping[str, Any]) -> str:
    """``data`` (``noviced.config.to_dict``: tables, arrays of tables, scalars, lists) as TOML;
    unset keys (None) are left out, so the file's reader applies their defaults."""
    lines: list[str] = []

    def table(name: str, mapping: Mapping[str, Any], header: str) -> None:
        if name:
            lines.extend(["", header])
        for key, value in mapping.items():
            if value is not None and not isinstance(value, Mapping) and not _tables(value):
                lines.append(f"{key} = {_value(value)}")
        for key, value in mapping.items():
            child = f"{name}.{key}" if name else key
            if isinstance(value, Mapping):
                table(child, value, f"[{child}]")
            elif _tables(value):
                for item in value:
                    table(child, item, f"[[{child}]]")

    table("", data, "")
    return "\n".join(lines).lstrip("\n") + "\n"


def _tables(value: Any) -> bool:
    return isinstance(value, (list, tuple)) and bool(value) and all(isinstance(v, Mapping) for v in value)


def _value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if not math.isfinite(value):
            raise ValueError(f"{value} has no place in a configuration file")
        return repr(value)
    if isinstance(value, str):
        return json.dumps(value)  # a TOML basic string: JSON's escapes are TOML's
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_value(v) for v in value) + "]"
    raise TypeError(f"cannot write {type(value).__name__} {value!r} to TOML")
