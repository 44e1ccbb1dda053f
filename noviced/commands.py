"""The daemon's command table: every verb declared once, with its arguments (type, unit,
range, default), whether it answers at once (``inline``) or runs as a job on the daemon's
job runner (``job``), the role that may call it and the error codes it can return.

Everything else is generated from it: the daemon's argument validation (:func:`validate`),
the ``novice`` client's subcommands and their help (:func:`add_subcommands`,
:func:`arguments_from`), the observer's access-control key expressions
(:func:`observer_verbs`) and the README's command table (:func:`markdown_table`; a test
checks that the README carries it, ``python -m noviced.commands --readme README.md``
rewrites it). Ranges that depend on the configuration name their key
(``devices.base.max_move_mm``); the daemon resolves them from the running configuration.
This module imports nothing of the robot: the client uses it without numpy or OpenCV.
"""

from __future__ import annotations

import argparse
import math
import re
import sys
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from noviced.bus import CommandError

NETWORKS = ("approaching", "centering", "paralleling", "reaching", "adjusting")
ADJUST_METHODS = ("heuristic", "network")

ArgKind = Literal["number", "integer", "choice", "names", "numbers"]
Role = Literal["observer", "commander"]

# Codes any verb can return: produced by the bus itself (noviced.bus documents them).
BUS_ERRORS = ("bad_payload", "unknown_verb", "internal", "overloaded", "shutting_down")
# Codes every job can return: refusals before it is queued, and how a running job ends badly.
JOB_ERRORS = ("bad_args", "out_of_range", "busy", "estopped", "device_down", "device", "fault", "cancelled")

ERROR_TEXT = {
    "bad_payload": "the payload is not a JSON object",
    "unknown_verb": "no such verb",
    "internal": "the daemon failed (its log has the traceback)",
    "overloaded": "too many commands waiting at once",
    "shutting_down": "the daemon is stopping",
    "bad_args": "an argument is missing, unknown or of the wrong type; nothing moved",
    "out_of_range": "an argument is outside its range; nothing moved",
    "busy": "another job is queued or running",
    "estopped": "the robot is e-stopped (or the job was stopped by the e-stop)",
    "device_down": "a device does not answer (or stopped answering during the job); the daemon retries it with backoff",
    "device": "a device failed during the job",
    "fault": "a device's latched fault (a bumper stop, an arm collision stop) blocks motion until reset",
    "cancelled": "the job was cancelled",
    "untrained": "the networks are not trained or loaded",
    "training_failed": "a training procedure could not collect its samples from where the robot stands",
    "no_job": "no job is queued or running",
    "unknown_job": "no job with that id in the history",
}

# What a user of the ``novice`` client can do about each error.
HINTS = {
    "estopped": "`novice reset` clears the e-stop",
    "busy": "`novice status` shows the job; `novice cancel` stops it",
    "device_down": "`novice status` shows which device is down and when it is retried",
    "fault": "`novice reset` clears the latched fault (move away from what was hit first)",
    "untrained": "`novice train` trains the networks, `novice load` loads stored ones",
    "training_failed": "train from facing the table's near edge 1-2 m away, the target on it in view (`novice move`, "
                       "`novice turn` to get there), or train only the networks that failed (`--networks`)",
    "unknown_verb": "`novice --help` lists the commands",
    "overloaded": "retry in a moment",
}


@dataclass(frozen=True)
class Arg:
    """One argument of a verb: its JSON key, kind, unit and range.

    ``bounds``: a static ``(lo, hi)``; ``bounds_key``: a configuration key holding the limit
    (a number ``L`` means ``-L..L``, a pair means ``lo..hi``). ``default_key``: the default is
    that configuration key's value. ``positional``: the client takes it without ``--name``.
    """

    name: str
    kind: ArgKind
    help: str
    unit: str = ""
    required: bool = False
    default: Any = None
    bounds: tuple[float, float] | None = None
    bounds_key: str | None = None
    default_key: str | None = None
    choices: tuple[str, ...] = ()
    length: int | None = None  # "numbers": exactly this many
    positional: bool = False
    metavar: str | None = None

    def range_text(self) -> str:
        if self.bounds is not None:
            lo, hi = self.bounds
            return f"{lo:g}..{hi:g}"
        if self.bounds_key is not None:
            return f"within `{self.bounds_key}`"
        return ""

    def describe(self) -> str:
        """One cell of the README's table: ``name`` (kind, unit, range, default)."""
        kind = {"number": "number", "integer": "integer", "choice": " or ".join(self.choices),
                "names": "list of " + ", ".join(self.choices),
                "numbers": f"{self.length} numbers"}[self.kind]
        parts = [kind + (f", {self.unit}" if self.unit else "")]
        if self.range_text():
            parts.append(self.range_text())
        if self.required:
            parts.append("required")
        elif self.default_key is not None:
            parts.append(f"default `{self.default_key}`")
        elif self.default is not None:
            shown = ", ".join(self.default) if isinstance(self.default, tuple) else f"{self.default}"
            parts.append(f"default {shown}")
        return f"`{self.name}` ({'; '.join(parts)})"


@dataclass(frozen=True)
class Verb:
    """One command: ``cmd/<name>`` on the bus, ``novice <name>`` in the client."""

    name: str
    help: str
    kind: Literal["inline", "job"]
    role: Role = "commander"
    args: tuple[Arg, ...] = ()
    errors: tuple[str, ...] = ()  # beyond BUS_ERRORS (and JOB_ERRORS for jobs)
    any_payload: bool = False  # acted on whatever the payload (the e-stop)
    urgent: bool = False  # run as the query arrives, ahead of every queued command (the e-stop)
    timeout_s: float = 30.0  # the client's default wait for the final reply, wall seconds

    def error_codes(self) -> tuple[str, ...]:
        base = BUS_ERRORS + (JOB_ERRORS if self.kind == "job" else ())
        return tuple(dict.fromkeys(base + self.errors))


def _number(name: str, help: str, unit: str, **kw: Any) -> Arg:
    return Arg(name, "number", help, unit, **kw)


def _integer(name: str, help: str, lo: int, hi: int, default: int) -> Arg:
    return Arg(name, "integer", help, bounds=(lo, hi), default=default)


VERBS: tuple[Verb, ...] = (
    Verb("status", "the daemon's state: phase, devices, hold, job, networks, loop timing", "inline",
         role="observer"),
    Verb("config", "the running configuration", "inline"),
    Verb("save", "store the networks now", "inline", errors=("device_down",)),
    Verb("stop", "e-stop: the platform and the arm stop now; every motion is refused until reset", "inline",
         any_payload=True, urgent=True),
    Verb("reset", "clear the e-stop and the devices' latched faults (a bumper stop, an arm collision stop)",
         "inline", errors=("busy", "device")),
    Verb("cancel", "stop the queued or running job (motion stops; the job ends as cancelled)", "inline",
         args=(Arg("job", "integer", "the job's id (default: the current job)", bounds=(1, 1_000_000_000)),),
         errors=("bad_args", "out_of_range", "no_job", "unknown_job")),
    Verb("load", "load the stored networks", "job"),
    Verb("train", "train networks from the robot's own motions (default: all five)", "job",
         args=(Arg("networks", "names", "which networks (centering and paralleling train together)",
                   choices=NETWORKS, default=NETWORKS, metavar="NET"),
               _integer("reaching", "reaching samples (paper: 8, 22, 63, 143)", 8, 500, 63),
               _integer("adjusting", "adjusting perturbations", 5, 200, 20),
               _integer("turning", "turning rotations (centering and paralleling)", 4, 60, 12)),
         errors=("training_failed",), timeout_s=3600.0),
    Verb("dock", "the whole task: dock at the table and grasp the target", "job",
         errors=("untrained", "dock_failed"), timeout_s=1800.0),
    Verb("approach", "one step towards the table, if the approaching network allows it", "job",
         errors=("untrained", "approach_failed"), timeout_s=120.0),
    Verb("center", "turn the platform to centre the target in both images", "job",
         errors=("untrained", "center_failed"), timeout_s=120.0),
    Verb("parallel", "turn the platform square to the table edge", "job",
         args=(_integer("max_turns", "corrective turns at most", 1, 10, 3),),
         errors=("untrained", "parallel_failed"), timeout_s=120.0),
    Verb("reach", "put the gripper where the reaching network places the target", "job",
         errors=("untrained", "reach_failed"), timeout_s=120.0),
    Verb("adjust", "correct the gripper towards the target until within the threshold", "job",
         args=(Arg("method", "choice", "the correction: the paper's heuristic or the adjusting network",
                   choices=ADJUST_METHODS, default="heuristic"),
               _number("threshold_mm", "reaching error at the gripper to stop at", "mm", bounds=(0.1, 100.0),
                       default_key="controller.adjust_threshold_mm"),
               _integer("max_steps", "corrections at most", 1, 50, 12)),
         errors=("untrained", "adjust_failed"), timeout_s=300.0),
    Verb("move", "drive straight", "job",
         args=(_number("mm", "distance (- backwards)", "mm", required=True, positional=True,
                       bounds_key="devices.base.max_move_mm"),), timeout_s=120.0),
    Verb("turn", "turn in place", "job",
         args=(_number("deg", "angle (+ left)", "deg", required=True, positional=True,
                       bounds_key="devices.base.max_turn_deg"),), timeout_s=120.0),
    Verb("joints", "move the arm to five joint angles (within devices.arm.joint_limits_deg)", "job",
         args=(Arg("deg", "numbers", "waist shoulder elbow wrist-pitch wrist-roll", "deg", required=True,
                   length=5, positional=True, metavar="DEG"),), timeout_s=120.0),
    Verb("grip", "set the gripper opening", "job",
         args=(_number("mm", "opening", "mm", required=True, positional=True,
                       bounds_key="devices.arm.gripper_mm"),), timeout_s=60.0),
)
BY_NAME: dict[str, Verb] = {verb.name: verb for verb in VERBS}
# The jobs refused "untrained" before they are queued.
NEEDS_NETWORKS = frozenset(v.name for v in VERBS if "untrained" in v.errors)


def verb(name: str) -> Verb:
    """The declaration of ``name`` (KeyError if there is none)."""
    return BY_NAME[name]


def observer_verbs() -> tuple[str, ...]:
    """The verbs an observer may query (the access-control rules are built from these)."""
    return tuple(v.name for v in VERBS if v.role == "observer")


# -- validation (the daemon) --------------------------------------------------------------------

def lookup(config: Any, dotted: str) -> Any:
    """The value of a dotted configuration key (``devices.base.max_move_mm``) on ``config``."""
    value = config
    for part in dotted.split("."):
        value = getattr(value, part)
    return value


def _shown(value: Any, limit: int = 80) -> str:
    """``repr(value)``, cut short: an error names what was wrong without echoing a megabyte."""
    text = repr(value)
    return text if len(text) <= limit else f"{text[:limit - 3]}..."


def finite(value: Any) -> bool:
    """A JSON number (not a bool) that is finite."""
    if not isinstance(value, (int, float)) or isinstance(value, bool):
        return False
    try:
        return math.isfinite(value)
    except OverflowError:  # an integer beyond any float
        return False


def _bounds(arg: Arg, config: Any) -> tuple[float, float] | None:
    if arg.bounds is not None:
        return arg.bounds
    if arg.bounds_key is None or config is None:
        return None
    limit = lookup(config, arg.bounds_key)
    if isinstance(limit, (int, float)):
        return -float(limit), float(limit)
    lo, hi = limit
    return float(lo), float(hi)


def _check(verb_name: str, arg: Arg, value: Any, config: Any) -> Any:
    key = arg.name
    if arg.kind in ("number", "integer"):
        if arg.kind == "integer" and (not isinstance(value, int) or isinstance(value, bool)):
            raise CommandError("bad_args", f"{verb_name}: {key} must be an integer, got {_shown(value)}")
        if not finite(value):
            raise CommandError("bad_args", f"{verb_name}: {key} must be a number, got {_shown(value)}")
        bounds = _bounds(arg, config)
        if bounds is not None and not bounds[0] <= value <= bounds[1]:
            unit = f" {arg.unit}" if arg.unit else ""
            raise CommandError("out_of_range", f"{verb_name}: {key} = {_shown(value)} is out of range "
                                               f"{bounds[0]:g}..{bounds[1]:g}{unit}")
        return value if arg.kind == "integer" else float(value)
    if arg.kind == "choice":
        if value not in arg.choices:
            raise CommandError("bad_args", f"{verb_name}: {key} must be one of {', '.join(arg.choices)}, "
                                           f"got {_shown(value)}")
        return value
    if arg.kind == "names":
        if not (isinstance(value, list) and value and all(isinstance(n, str) for n in value)):
            raise CommandError("bad_args", f"{verb_name}: {key} must be a list of names "
                                           f"({', '.join(arg.choices)}), got {_shown(value)}")
        unknown = sorted(set(value) - set(arg.choices))
        if unknown:
            raise CommandError("bad_args", f"{verb_name}: unknown {key} {', '.join(unknown)} "
                                           f"(known: {', '.join(arg.choices)})")
        return list(dict.fromkeys(value))
    # numbers
    if not (isinstance(value, list) and len(value) == arg.length and all(finite(v) for v in value)):
        raise CommandError("bad_args", f"{verb_name}: {key} must be a list of {arg.length} numbers "
                                       f"({arg.help}), got {_shown(value)}")
    return [float(v) for v in value]


def validate(name: str, args: Mapping[str, Any], config: Any = None) -> dict[str, Any]:
    """``args`` checked against the declaration of ``name``, defaults filled in.

    ``config``: the running configuration, for ranges and defaults that name a key. Raises
    :class:`CommandError` ``bad_args`` (unknown, missing or mistyped) or ``out_of_range``.
    """
    return check_args(name, verb(name).args, args, config)


def refuse_unknown(name: str, args: Mapping[str, Any], known: set[str]) -> None:
    """:class:`CommandError` ``bad_args`` naming every key of ``args`` not in ``known``."""
    unknown = sorted(set(args) - known)
    if unknown:
        raise CommandError("bad_args", f"{name}: unknown argument(s) {', '.join(unknown)} "
                                       f"(known: {', '.join(sorted(known)) or 'none'})")


def check_args(name: str, declared: Sequence[Arg], args: Mapping[str, Any], config: Any = None) -> dict[str, Any]:
    """``args`` checked against the arguments ``declared`` for verb ``name`` (see :func:`validate`)."""
    refuse_unknown(name, args, {arg.name for arg in declared})
    out: dict[str, Any] = {}
    for arg in declared:
        if arg.name in args:
            out[arg.name] = _check(name, arg, args[arg.name], config)
        elif arg.required:
            raise CommandError("bad_args", f"{name}: {arg.name} is required ({arg.describe()})")
        elif arg.default_key is not None and config is not None:
            out[arg.name] = lookup(config, arg.default_key)
        elif arg.default is not None:
            out[arg.name] = list(arg.default) if isinstance(arg.default, tuple) else arg.default
    return out


# -- the client ---------------------------------------------------------------------------------

def add_subcommands(sub: Any) -> None:
    """One ``novice`` subcommand per verb, with its arguments and help, on ``sub`` (the
    ``add_subparsers()`` object of an :class:`argparse.ArgumentParser`)."""
    for declared in VERBS:
        parser = sub.add_parser(declared.name, help=declared.help, description=declared.help)
        for arg in declared.args:
            _add_argument(parser, arg)


def _add_argument(parser: argparse.ArgumentParser, arg: Arg) -> None:
    text = arg.help + (f", {arg.unit}" if arg.unit else "")
    if arg.range_text():
        text += f" ({arg.range_text().replace('`', '')})"
    flag = [arg.name] if arg.positional else ["--" + arg.name.replace("_", "-")]
    options: dict[str, Any] = {"help": text}
    if not arg.positional:
        options["dest"] = arg.name
        options["default"] = None  # the daemon fills in the default: one place decides it
    if arg.metavar:
        options["metavar"] = arg.metavar
    if arg.kind in ("number", "numbers"):
        options["type"] = float
    elif arg.kind == "integer":
        options["type"] = int
    else:
        options["choices"] = arg.choices
    if arg.kind == "numbers":
        options["nargs"] = arg.length
    elif arg.kind == "names":
        options["nargs"] = "+"
    if arg.default is not None or arg.default_key is not None:
        shown = arg.default_key or (", ".join(arg.default) if isinstance(arg.default, tuple) else arg.default)
        options["help"] += f"; default {shown}"
    parser.add_argument(*flag, **options)


def arguments_from(namespace: argparse.Namespace) -> dict[str, Any]:
    """The JSON arguments of the parsed subcommand: those given (the daemon fills in the rest)."""
    declared = verb(namespace.verb)
    out: dict[str, Any] = {}
    for arg in declared.args:
        value = getattr(namespace, arg.name, None)
        if value is not None:
            out[arg.name] = list(value) if isinstance(value, (list, tuple)) else value
    return out


# -- the README ---------------------------------------------------------------------------------

README_BEGIN = "<!-- command table: generated by `python -m noviced.commands --readme README.md` -->"
README_END = "<!-- end of the command table -->"


def markdown_table() -> str:
    """The README's command table, one row per verb, then what each error code means."""
    rows = ["| verb | kind | role | arguments | errors beyond the common ones | what it does |",
            "|---|---|---|---|---|---|"]
    for declared in VERBS:
        args = "<br>".join(arg.describe() for arg in declared.args) or "—"
        errors = ", ".join(f"`{code}`" for code in declared.errors if code not in JOB_ERRORS) or "—"
        rows.append(f"| `{declared.name}` | {declared.kind} | {declared.role} | {args} | {errors} | {declared.help} |")
    common = ", ".join(f"`{code}`" for code in BUS_ERRORS)
    jobs = ", ".join(f"`{code}`" for code in JOB_ERRORS)
    codes = sorted({code for v in VERBS for code in v.error_codes()})
    meanings = "\n".join(f"- `{code}`: {ERROR_TEXT.get(code, _failed_text(code))}" for code in codes)
    return "\n".join(rows) + (
        f"\n\nEvery verb can answer {common}; every job also {jobs}.\n\n{meanings}")


def _failed_text(code: str) -> str:
    match = re.fullmatch(r"(\w+)_failed", code)
    return f"the {match[1]} operation did not succeed; the message says why" if match else code


def readme_section(text: str) -> str | None:
    """The command table currently in a README's text (None if its markers are missing)."""
    start, end = text.find(README_BEGIN), text.find(README_END)
    if start < 0 or end < start:
        return None
    return text[start + len(README_BEGIN):end].strip("\n")


def with_table(text: str) -> str:
    """``text`` (a README) with its command table replaced by the generated one."""
    start, end = text.find(README_BEGIN), text.find(README_END)
    if start < 0 or end < start:
        raise ValueError(f"the README has no command table markers ({README_BEGIN!r} ... {README_END!r})")
    return text[:start + len(README_BEGIN)] + "\n" + markdown_table() + "\n" + text[end:]


def main(argv: Sequence[str] | None = None, out: Callable[[str], Any] = sys.stdout.write) -> int:
    parser = argparse.ArgumentParser(prog="python -m noviced.commands", description="the command table")
    parser.add_argument("--readme", type=Path, help="rewrite this README's command table in place")
    args = parser.parse_args(argv)
    if args.readme is None:
        out(markdown_table() + "\n")
        return 0
    args.readme.write_text(with_table(args.readme.read_text()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
