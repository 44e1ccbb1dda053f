"""The daemon's configuration: one TOML file, its schema, and its strict validation.

This module owns the daemon's configuration file: every key outside ``[devices]``, the
key's type, default, allowed range and meaning (kept beside the field, rendered in
``docs/configuration.md`` and ``systemd/noviced.example.toml``), the checks across
sections, and the mapping of those values onto what the rest of the daemon takes. Each
``[devices.*]`` table is declared and validated by the backend its ``interface`` key
names (``drivers.registry``; the keys every backend of a kind shares, such as the
limits, are ``drivers.sections``), and ``drivers.registry.open_base`` & co. open a device
from its parsed section. The validation toolkit itself is ``drivers.spec``. Also here: the
controller's dataclasses (:func:`controller_config`, :func:`navigation_config`), the vision's
thresholds (:func:`vision_config`), the
emulated rig's device paths (:func:`for_rig`) and the users' passwords
(:func:`read_credentials`).

Validation is Klipper-style: at start-up an unknown key, a wrong type or an out-of-range
value raises :class:`ConfigError` naming the dotted key and what is allowed; every
problem in the file is collected and reported together, one per line, so an operator
fixes the file in one pass. Every key is optional: the defaults drive the simulated rig.
Multicast scouting is always off (DESIGN.md network rules) and no key can turn it on.

``python -m noviced.config --check FILE`` prints ``ok`` or the problems (exit 0 / 2);
``python -m noviced.config --reference docs/configuration.md`` rewrites that file's key
tables from the schema (``reference_table``).
"""

from __future__ import annotations

import argparse
import dataclasses
import ipaddress
import json
import logging
import os
import re
import stat
import sys
import tomllib
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import MISSING, dataclass, field, fields
from pathlib import Path
from typing import TYPE_CHECKING, Any

from drivers import registry
from drivers.interfaces import JOINT_NAMES
from drivers.sections import PHYSICAL as _PHYSICAL
from drivers.sections import ArmSection, BaseSection, CameraSection, JointLimitsDeg
from drivers.spec import INVALID as _INVALID
from drivers.spec import Bool as _Bool
from drivers.spec import Choice as _Choice
from drivers.spec import KeyInfo
from drivers.spec import Number as _Number
from drivers.spec import OrNone as _Optional
from drivers.spec import Pair as _Pair
from drivers.spec import Problems as _BaseProblems
from drivers.spec import Spec as _Spec
from drivers.spec import Str as _Str
from drivers.spec import Vector as _Vector
from drivers.spec import dump as _dump
from drivers.spec import integer as _int
from drivers.spec import key as _key
from drivers.spec import kind as _kind
from drivers.spec import num as _num
from drivers.spec import number as _float
from drivers.spec import parse_section as _parse_section
from drivers.spec import section as _section
from drivers.spec import shown as _shown
from drivers.spec import unknown as _spec_unknown
from drivers.spec import walk as _walk_keys
from drivers.spec import wrong_type as _wrong_type
from noviced import NovicedError

if TYPE_CHECKING:  # the controller modules pull in the networks; `--check` should not need them
    from noviced.master import NavigationConfig
    from noviced.robot import ControllerConfig
    from noviced.vision import VisionConfig

log = logging.getLogger(__name__)

__all__ = [
    "ROBOT_NAME_PATTERN",
    "ROLES",
    "ZENOH_MODES",
    "AuthSettings",
    "AuthUser",
    "Config",
    "ConfigError",
    "ControllerSettings",
    "Credential",
    "Devices",
    "JointLimitsDeg",
    "KeyInfo",
    "LoopSettings",
    "NavigationSettings",
    "PublishSettings",
    "SimSettings",
    "VisionSettings",
    "ZenohSettings",
    "controller_config",
    "data_path",
    "default",
    "for_rig",
    "from_dict",
    "load",
    "main",
    "navigation_config",
    "read_credentials",
    "reference_table",
    "schema",
    "to_dict",
    "vision_config",
    "with_reference",
]


class ConfigError(NovicedError, ValueError):
    """The configuration is invalid; ``problems`` lists each one, naming its dotted key."""

    def __init__(self, problems: Sequence[str]) -> None:
        self.problems = list(problems)
        super().__init__("\n".join(self.problems))


ROBOT_NAME_PATTERN = r"[a-z0-9_-]{1,32}"
ROLES = ("commander", "observer")
ZENOH_MODES = ("router", "peer", "client")
USER_NAME_PATTERN = r"[A-Za-z0-9_.@-]{1,64}"  # no ':' — zenoh's password dictionary is `user:password` lines


def _scouting_hint(name: str) -> str:
    if "scout" in name.lower() or "multicast" in name.lower():
        return "; multicast scouting is always off in noviced and cannot be enabled"
    return ""


class _Problems(_BaseProblems):
    """The toolkit's problem list, with the daemon's hint on a mistyped scouting key."""

    def __init__(self) -> None:
        super().__init__(_scouting_hint)


# -- value specifications (the toolkit is drivers.spec; these are the daemon's own) -------------
@dataclass(frozen=True)
class _Hsv(_Spec):
    """[H, S, V] integers in OpenCV's HSV ranges (H 0..179, S and V 0..255)."""

    type_text = "[int, int, int]"

    def range_text(self) -> str:
        return "H 0..179, S 0..255, V 0..255"

    def parse(self, key: str, value: object, problems: _BaseProblems) -> Any:
        if (not isinstance(value, (list, tuple)) or len(value) != 3
                or any(isinstance(v, bool) or not isinstance(v, int) for v in value)):
            problems.add(key, _wrong_type("[H, S, V]: three integers", value))
            return _INVALID
        h, s, v = value
        if not (0 <= h <= 179 and 0 <= s <= 255 and 0 <= v <= 255):
            problems.add(key, f"{_shown(value)} is out of range {self.range_text()}")
            return _INVALID
        return (h, s, v)


@dataclass(frozen=True)
class _OddInt(_Number):
    """An odd integer (a filter's aperture)."""

    def range_text(self) -> str:
        return f"odd, {super().range_text()}"

    def parse(self, key: str, value: object, problems: _BaseProblems) -> Any:
        parsed = super().parse(key, value, problems)
        if parsed is not _INVALID and parsed % 2 == 0:
            problems.add(key, f"{_shown(value)} is even; an odd aperture is needed")
            return _INVALID
        return parsed


@dataclass(frozen=True)
class _Endpoints(_Spec):
    type_text = "array of strings"

    def range_text(self) -> str:
        return "each tcp/HOST:PORT or udp/HOST:PORT"

    def parse(self, key: str, value: object, problems: _BaseProblems) -> Any:
        if not isinstance(value, (list, tuple)):
            problems.add(key, _wrong_type("an array of endpoint strings", value))
            return _INVALID
        ok, seen = True, set()
        for index, item in enumerate(value):
            item_key = f"{key}[{index}]"
            if not isinstance(item, str):
                problems.add(item_key, _wrong_type("an endpoint string", item))
                ok = False
                continue
            wrong = _endpoint_problem(item)
            if wrong is not None:
                problems.add(item_key, f"{_shown(item)} {wrong}")
                ok = False
            elif item in seen:
                problems.add(item_key, f"{_shown(item)} is listed twice")
                ok = False
            seen.add(item)
        if not ok:
            problems.bad.add(key)
            return _INVALID
        return tuple(value)


@dataclass(frozen=True)
class _Tables(_Spec):
    """An array of tables, each parsed as the dataclass ``item``."""

    item: type = object
    type_text = "array of tables"

    def parse(self, key: str, value: object, problems: _BaseProblems) -> Any:
        if not isinstance(value, (list, tuple)):
            problems.add(key, _wrong_type("an array of tables", value))
            return _INVALID
        before = len(problems.lines)
        items = [_parse_section(self.item, entry, f"{key}[{index}]", problems, set())
                 for index, entry in enumerate(value)]
        if len(problems.lines) > before:
            problems.bad.add(key)
            return _INVALID
        return tuple(items)

    def dump(self, value: Any) -> Any:
        return [_dump(item) for item in value]

    def document(self, name: str, f: Any, interface: str = "") -> Iterator[KeyInfo]:
        yield KeyInfo(name, self.type_text, [], "", "", f.metadata["doc"], interface)
        yield from _walk_keys(self.item, f"{name}[]", interface)


# -- string checks --------------------------------------------------------------------------
_HOST_LABEL = re.compile(r"(?!-)[A-Za-z0-9-]{1,63}(?<!-)")
_LOCATOR = re.compile(r"(?P<proto>tcp|udp)/(?P<host>\[[^\]]*\]|[^/:\[\]]+):(?P<port>[0-9]{1,5})")


def _endpoint_host(endpoint: str) -> str:
    match = _LOCATOR.fullmatch(endpoint)
    assert match is not None
    return match["host"].strip("[]")


def _endpoint_problem(endpoint: str) -> str | None:
    match = _LOCATOR.fullmatch(endpoint)
    if match is None:
        return "is not an explicit locator tcp/HOST:PORT or udp/HOST:PORT (IPv6 as tcp/[::1]:7447)"
    host, port = match["host"], int(match["port"])
    if not 1 <= port <= 65535:
        return f"has port {port}, out of range 1..65535"
    if host.startswith("["):
        try:
            ipaddress.IPv6Address(host[1:-1])
        except ValueError:
            return f"has {host}, not an IPv6 address"
        return None
    if re.fullmatch(r"[0-9.]+", host):
        try:
            ipaddress.IPv4Address(host)
        except ValueError:
            return f"has {host}, not an IPv4 address"
        return None
    if len(host) > 253 or not all(_HOST_LABEL.fullmatch(label) for label in host.split(".")):
        return f"has {host!r}, not a host name"
    return None


def _is_loopback(host: str) -> bool:
    if host.lower() == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False  # a host name other than localhost may resolve anywhere


def _robot_name_problem(name: str) -> str | None:
    if re.fullmatch(ROBOT_NAME_PATTERN, name):
        return None
    return f"must match {ROBOT_NAME_PATTERN} (it becomes a Zenoh key chunk: novice/<robot>/...)"


def _non_empty(value: str) -> str | None:
    return None if value.strip() else "is empty"


def _user_name_problem(name: str) -> str | None:
    return None if re.fullmatch(USER_NAME_PATTERN, name) else f"must match {USER_NAME_PATTERN}"


def _password_file_problem(path: str) -> str | None:
    if path == "":
        return None  # allowed while auth is off; required when it is on (checked across keys)
    # A password pasted here instead of a path would most likely not start like a path.
    if path.startswith(("/", "~", "$")) and "\n" not in path:
        return None
    return ("must be an absolute path to a file holding the password (not the password itself); "
            "~ and $VARIABLES such as $CREDENTIALS_DIRECTORY are expanded when it is read")


# -- the schema -----------------------------------------------------------------------------
@dataclass(frozen=True)
class Devices:
    """The three devices; each section's ``interface`` key picks its backend (``drivers.registry``),
    whose own section class declares and validates the section's keys."""

    base: BaseSection = registry.base_field("the platform")
    arm: ArmSection = registry.arm_field("the arm")
    cameras: CameraSection = registry.cameras_field("the two cameras")


@dataclass(frozen=True)
class NavigationSettings:
    """Going round the table (``noviced.master.NavigationConfig``)."""

    backoff_mm: float = _key(300.0, _float(0.0, 2000.0, lo_open=True), "back-off from the table before turning", "mm")
    past_table_mm: float = _key(1200.0, _float(0.0, 5000.0, lo_open=True),
                                "along the near edge, past its corner with room to turn", "mm")
    forward_mm: float = _key(900.0, _float(0.0, 5000.0, lo_open=True),
                             "along the side edge before the first look", "mm")
    search_step_mm: float = _key(200.0, _float(0.0, 2000.0, lo_open=True),
                                 "further along the side edge between looks", "mm")
    search_legs: int = _key(8, _int(1, 50), "looks along the side edge before giving up")
    speed_mm_s: float = _key(300.0, _float(0.0, 1500.0, lo_open=True), "driving speed while navigating", "mm/s")
    creep_speed_mm_s: float = _key(120.0, _float(0.0, 1500.0, lo_open=True),
                                   "speed of the last creep up to the table", "mm/s")
    creep_max_mm: float = _key(200.0, _float(0.0, 1000.0, lo_open=True), "longest creep up to the table", "mm")
    bumper_backoff_mm: float = _key(120.0, _float(0.0, 1000.0, lo_open=True),
                                    "back-off after a bumper stop on the way round, then the rest re-planned", "mm")


@dataclass(frozen=True)
class ControllerSettings:
    """What an operator tunes in the learned controller (``noviced.robot.ControllerConfig``)."""

    rotor_deg: tuple[float, float] = _key((-25.0, 25.0), _Pair(*_PHYSICAL.bounds_deg[0]),
                                          "reaching bounds of the rotor (waist); inside the arm's joint limits", "deg")
    shoulder_deg: tuple[float, float] = _key((20.0, 110.0), _Pair(*_PHYSICAL.bounds_deg[1]),
                                             "reaching bounds of the shoulder", "deg")
    elbow_deg: tuple[float, float] = _key((-125.0, -5.0), _Pair(*_PHYSICAL.bounds_deg[2]),
                                          "reaching bounds of the elbow", "deg")
    park_deg: tuple[float, ...] = _key((0.0, 90.0, 0.0, 0.0, 0.0), _Vector(5, "inside the arm's joint limits"),
                                       "all five joints while driving: out of both cameras' view", "deg")
    gripper_open_mm: float = _key(75.0, _float(*_PHYSICAL.gripper_mm), "opening before a grasp", "mm")
    gripper_closed_mm: float = _key(0.0, _float(*_PHYSICAL.gripper_mm), "commanded width to grasp", "mm")
    approach_step_mm: float = _key(60.0, _float(1.0, 500.0), "one approaching step towards the table", "mm")
    approach_speed_mm_s: float = _key(250.0, _float(0.0, 1500.0, lo_open=True), "speed of approaching steps", "mm/s")
    center_threshold_px: float = _key(6.0, _float(0.5, 64.0), "target this close to the image middle is centred",
                                      "px")
    parallel_threshold: float = _key(0.01, _float(0.001, 0.5),
                                     "mean edge slope counted as square to the table (0.01 ~ 2 deg)", "rows/col")
    reach_threshold_px: float = _key(4.0, _float(0.5, 50.0), "adjust when the reaching error exceeds this", "px")
    grasp_tolerance_px: float = _key(6.0, _float(0.5, 50.0),
                                     "grasp anyway within this when adjusting stops short; >= reach_threshold_px", "px")
    reach_margin_deg: float = _key(4.0, _float(0.0, 30.0), "approach further while a reach is this close to a bound",
                                   "deg")
    max_adjust_steps: int = _key(8, _int(0, 100), "adjusting steps per reach")
    max_reach_attempts: int = _key(3, _int(1, 20), "reach-adjust-grasp attempts in one dock")
    table_clearance_px: float = _key(1.5, _float(0.0, 50.0),
                                     "a reach's descent, or a downward adjusting correction, stops before the grasp "
                                     "point is this far below the target in both images (the fingertips reach 10 mm "
                                     "below it)", "px")
    navigation: NavigationSettings = _section(NavigationSettings, "navigation round the table")


@dataclass(frozen=True)
class VisionSettings:
    """The vision's thresholds (``noviced.vision.VisionConfig``): the cues' colours in OpenCV HSV
    and the shapes that tell them from other things of those colours. Defaults fit the rig;
    README "Tuning vision on real cameras" and ``python -m noviced.vision_tune`` fit them to
    real ones."""

    target_hsv_low: tuple[int, int, int] = _key((176, 150, 50), _Hsv(),
                                                "target (red) colour, lower [H, S, V]; H above high wraps through 180")
    target_hsv_high: tuple[int, int, int] = _key((6, 255, 255), _Hsv(), "target colour, upper [H, S, V]")
    gripper_hsv_low: tuple[int, int, int] = _key((45, 100, 40), _Hsv(), "finger pads (green), lower [H, S, V]")
    gripper_hsv_high: tuple[int, int, int] = _key((74, 255, 255), _Hsv(), "finger pads, upper [H, S, V]")
    edge_hsv_low: tuple[int, int, int] = _key((20, 150, 60), _Hsv(), "table edge band (yellow), lower [H, S, V]")
    edge_hsv_high: tuple[int, int, int] = _key((34, 255, 255), _Hsv(), "edge band, upper [H, S, V]")
    cleanup_aperture_px: int = _key(3, _OddInt(True, 1, 15), "majority filter on each colour mask; 1: none", "px")
    min_target_area_px: int = _key(12, _int(1, 10000), "smaller red blobs are noise", "px")
    max_target_area_frac: float = _key(0.025, _float(0.0, 1.0, lo_open=True),
                                       "a red cluster covering more of the image is not the target", "of image")
    max_target_aspect: float = _key(2.5, _float(1.0, 20.0), "a red cluster longer than this times its width is "
                                    "not the target")
    min_target_fill: float = _key(0.35, _float(0.0, 1.0), "a red cluster filling less of its bounding box is not "
                                  "the target")
    target_merge_gap_px: int = _key(6, _int(0, 50), "red blobs this close are one target split by an occluder", "px")
    target_fringe_hsv_low: tuple[int, int, int] = _key(
        (150, 170, 30), _Hsv(),
        "colours beside the target's (crimson, orange), lower [H, S, V]: a red cluster ringed by them is a seam "
        "of mixed pixels")
    target_fringe_hsv_high: tuple[int, int, int] = _key((22, 255, 255), _Hsv(), "colours beside the target's, upper "
                                                        "[H, S, V]")
    max_fringe_fraction: float = _key(0.25, _float(0.0, 1.0), "a red cluster whose surrounding ring is more than this "
                                      "of target_fringe colours is not the target; 1: rule off", "of ring")
    max_fringe_area_px: int = _key(50, _int(0, 10000), "the target_fringe rule judges red clusters up to this size "
                                   "only (a bigger one beside the cup is the target)", "px")
    ambiguity_area_ratio: float = _key(0.3, _float(0.0, 1.0, lo_open=True),
                                       "a second target-like cluster this big (of the largest) makes T ambiguous")
    min_pad_area_px: int = _key(4, _int(1, 10000), "smaller green blobs are noise", "px")
    min_pad_px: int = _key(30, _int(1, 10000), "a green cluster (fragments joined) smaller than this is no pad (a "
                           "colour seam along a teal edge)", "px")
    max_pad_area_frac: float = _key(0.0065, _float(0.0, 1.0, lo_open=True),
                                    "a green cluster covering more of the image is no finger pad", "of image")
    pad_closing_px: int = _key(5, _OddInt(True, 1, 15), "closing that joins a pad's fragments; 1: none", "px")
    min_pad_separation: float = _key(1.0, _float(0.0, 100.0),
                                     "two pads at least this far apart, in sqrt(pad area)")
    max_pad_separation: float = _key(12.0, _float(0.0, 100.0, lo_open=True),
                                     "two pads at most this far apart, in sqrt(pad area)")
    max_pad_area_ratio: float = _key(4.0, _float(1.0, 100.0),
                                     "a green cluster smaller than the biggest by more than this is no pad")
    max_edge_slope: float = _key(1.2, _float(0.0, 100.0, lo_open=True),
                                 "a yellow band steeper than this (abs dv/du) is not a table edge", "rows/col")
    min_edge_columns: int = _key(12, _int(2, 4096), "shortest edge band", "px")
    edge_outlier_px: float = _key(2.0, _float(0.1, 50.0),
                                  "band columns farther than this off its line are occluded or another edge", "px")
    corner_slope_margin: float = _key(0.2, _float(0.0, 10.0),
                                      "at a table corner, the band meeting the middle one and flatter by this "
                                      "(abs dv/du) is the edge faced", "rows/col")
    max_edge_extrapolation_px: float = _key(40.0, _float(0.0, 256.0),
                                            "the faced edge's E_Y is its line extrapolated at most this far to M_X",
                                            "px")


@dataclass(frozen=True)
class LoopSettings:
    rate_hz: float = _key(20.0, _float(1.0, 200.0), "control loop rate (timing measured: period, jitter, overruns)",
                          "Hz")
    timing_window: int = _key(1000, _int(10, 100000), "status loop.recent_late_*: lateness over this many latest "
                              "ticks", "ticks")


def _rate(default: float, what: str) -> Any:
    return _key(default, _float(0.0, 200.0, lo_open=True), f"{what}; at most loop.rate_hz", "Hz")


@dataclass(frozen=True)
class PublishSettings:
    """Rates of the state topics ``novice/<robot>/state/<topic>`` and the camera images."""

    pose: float = _rate(10.0, "state/pose: odometry")
    arm: float = _rate(10.0, "state/arm: joints commanded/actual, gripper")
    vision: float = _rate(5.0, "state/vision: features per camera")
    job: float = _rate(2.0, "state/job: current operation and progress")
    health: float = _rate(1.0, "state/health: links, devices, loop timing, errors")
    camera: float = _key(2.0, _float(0.0, 30.0), "camera/{left,right} annotated JPEG frames; 0: not published",
                         "Hz")
    camera_jpeg_quality: int = _key(70, _int(1, 100), "JPEG quality of the camera frames")


@dataclass(frozen=True)
class ZenohSettings:
    """The daemon's Zenoh session. Multicast scouting is always off (no key enables it)."""

    mode: str = _key("router", _Choice(ZENOH_MODES),
                     "router: its own session others connect to; client/peer: join an existing zenohd")
    listen: tuple[str, ...] = _key(("tcp/127.0.0.1:7447",), _Endpoints(),
                                   "endpoints to listen on; a non-loopback address is logged as a warning "
                                   "(a client listens on none)")
    connect: tuple[str, ...] = _key((), _Endpoints(), "endpoints to connect to (a client needs one)")


@dataclass(frozen=True)
class AuthUser:
    name: str = _key(MISSING, _Str(_user_name_problem, USER_NAME_PATTERN), "Zenoh user name (unique)")
    password_file: str = _key("", _Str(_password_file_problem, "absolute path"),
                              "file holding the password (required when auth is on); read at start-up")
    role: str = _key("observer", _Choice(ROLES), "commander: may command; observer: may only read state")


@dataclass(frozen=True)
class AuthSettings:
    """Zenoh user/password authentication and per-role access."""

    enabled: bool = _key(False, _Bool(), "require a user name and password from every Zenoh peer")
    users: tuple[AuthUser, ...] = _key((), _Tables(AuthUser), "the users: [[auth.users]] tables")


@dataclass(frozen=True)
class SimSettings:
    """``noviced --sim``: the PyBullet rig started as a child process."""

    scene: str | None = _key(None, _Optional(_Str(_non_empty, "path")), "scene file (TOML); none: scene from seed")
    seed: int | None = _key(None, _Optional(_int(0)), "random scene from this seed; none: standard scene")
    time_scale: float = _key(1.0, _float(0.0, 100.0, lo_open=True), "robot seconds per wall second", "x")


@dataclass(frozen=True)
class Config:
    """The whole configuration file. ``default()`` drives the simulated rig."""

    robot: str = _key("novice", _Str(_robot_name_problem, ROBOT_NAME_PATTERN),
                      "robot name in the Zenoh keys novice/<robot>/...")
    data_dir: str = _key("noviced-data", _Str(_non_empty, "path"),
                         "networks and training sets; a relative path is taken from $STATE_DIRECTORY "
                         "(systemd StateDirectory=) if set, else the working directory")
    devices: Devices = _section(Devices, "the devices")
    controller: ControllerSettings = _section(ControllerSettings, "the learned controller")
    vision: VisionSettings = _section(VisionSettings, "the vision's thresholds")
    loop: LoopSettings = _section(LoopSettings, "the control loop")
    publish: PublishSettings = _section(PublishSettings, "state publishing")
    zenoh: ZenohSettings = _section(ZenohSettings, "Zenoh")
    auth: AuthSettings = _section(AuthSettings, "authentication")
    sim: SimSettings = _section(SimSettings, "the emulated rig")


# -- parsing --------------------------------------------------------------------------------
def _unknown(prefix: str, key: object, known: Sequence[str]) -> str:
    return _spec_unknown(prefix, key, known, _scouting_hint(str(key)))


def _check_scouting(zenoh: dict[str, Any], problems: _Problems) -> None:
    """Accept ``zenoh.scouting.multicast.enabled = false`` (Zenoh's own spelling); refuse the rest."""
    if "scouting" not in zenoh:
        return
    scouting = zenoh.pop("scouting")
    prefix = "zenoh.scouting"
    if not isinstance(scouting, Mapping):
        problems.add(prefix, _wrong_type("a table", scouting))
        return
    for key, multicast in scouting.items():
        if key != "multicast":
            problems.lines.append(_unknown(prefix, key, ["multicast"]))
            continue
        if not isinstance(multicast, Mapping):
            problems.add(f"{prefix}.multicast", _wrong_type("a table", multicast))
            continue
        for sub, value in multicast.items():
            key_name = f"{prefix}.multicast.{sub}"
            if sub != "enabled":
                problems.lines.append(_unknown(f"{prefix}.multicast", sub, ["enabled"]))
            elif value is True:
                problems.add(key_name, "true: multicast scouting is always off in noviced (traffic stays on "
                                       "loopback and explicit endpoints) and cannot be enabled; remove the key")
            elif value is not False:
                problems.add(key_name, _wrong_type("false", value))


def _cross_check(cfg: Config, problems: _Problems, given: set[str]) -> Config:
    """Checks between keys; each runs only when the keys it compares parsed cleanly."""
    ok = problems.usable
    base, arm, ctl = cfg.devices.base, cfg.devices.arm, cfg.controller
    nav = ctl.navigation

    def at_most(key: str, value: float, limit_key: str, limit: float) -> None:
        if ok(key, limit_key) and value > limit:
            problems.add(key, f"{_num(value)} is above {limit_key} ({_num(limit)})")

    # (The platform's own default speeds against its limits: its section's validate.)
    for key, value in (("controller.approach_speed_mm_s", ctl.approach_speed_mm_s),
                       ("controller.navigation.speed_mm_s", nav.speed_mm_s),
                       ("controller.navigation.creep_speed_mm_s", nav.creep_speed_mm_s)):
        at_most(key, value, "devices.base.max_speed_mm_s", base.max_speed_mm_s)
    # Each of these is one move command; the driver would refuse a longer one mid-job.
    for name in ("backoff_mm", "past_table_mm", "forward_mm", "search_step_mm", "creep_max_mm"):
        at_most(f"controller.navigation.{name}", getattr(nav, name), "devices.base.max_move_mm", base.max_move_mm)
    at_most("controller.approach_step_mm", ctl.approach_step_mm, "devices.base.max_move_mm", base.max_move_mm)

    vis = cfg.vision
    if ok("vision.min_pad_separation", "vision.max_pad_separation") and \
            not vis.min_pad_separation < vis.max_pad_separation:
        problems.add("vision.min_pad_separation", f"{_num(vis.min_pad_separation)} must be below "
                     f"vision.max_pad_separation ({_num(vis.max_pad_separation)})")
    for cue in ("target", "gripper", "edge", "target_fringe"):
        low_key, high_key = f"vision.{cue}_hsv_low", f"vision.{cue}_hsv_high"
        low, high = getattr(vis, f"{cue}_hsv_low"), getattr(vis, f"{cue}_hsv_high")
        # The hue may wrap (red: 176..6); saturation and value may not.
        if ok(low_key, high_key) and not (low[1] <= high[1] and low[2] <= high[2]):
            problems.add(low_key, f"{_shown(list(low))}: S and V must not exceed {high_key}'s "
                         f"{_shown(list(high))}")

    limits = arm.joint_limits_deg
    for key, (low, high), joint in (("controller.rotor_deg", ctl.rotor_deg, "waist"),
                                    ("controller.shoulder_deg", ctl.shoulder_deg, "shoulder"),
                                    ("controller.elbow_deg", ctl.elbow_deg, "elbow")):
        limit_key = f"devices.arm.joint_limits_deg.{joint}"
        lim_low, lim_high = getattr(limits, joint)
        if ok(key, limit_key) and not (lim_low <= low and high <= lim_high):
            problems.add(key, f"{_shown([low, high])} is outside {limit_key} {_shown([lim_low, lim_high])}")
    if ok("controller.park_deg", "devices.arm.joint_limits_deg"):
        for index, (angle, (low, high)) in enumerate(zip(ctl.park_deg, limits.bounds())):
            if not low <= angle <= high:
                problems.add("controller.park_deg", f"joint {index + 1} ({JOINT_NAMES[index]}) {_num(angle)} is "
                             f"outside devices.arm.joint_limits_deg.{JOINT_NAMES[index]} {_shown([low, high])}")
    grip_low, grip_high = arm.gripper_mm
    for key in ("controller.gripper_open_mm", "controller.gripper_closed_mm"):
        value = getattr(ctl, key.rsplit(".", 1)[1])
        if ok(key, "devices.arm.gripper_mm") and not grip_low <= value <= grip_high:
            problems.add(key, f"{_num(value)} is outside devices.arm.gripper_mm {_shown([grip_low, grip_high])}")
    if ok("controller.gripper_open_mm", "controller.gripper_closed_mm") and \
            not ctl.gripper_closed_mm < ctl.gripper_open_mm:
        problems.add("controller.gripper_closed_mm",
                     f"{_num(ctl.gripper_closed_mm)} must be below controller.gripper_open_mm "
                     f"({_num(ctl.gripper_open_mm)})")
    if ok("controller.grasp_tolerance_px", "controller.reach_threshold_px") and \
            ctl.grasp_tolerance_px < ctl.reach_threshold_px:
        problems.add("controller.grasp_tolerance_px", f"{_num(ctl.grasp_tolerance_px)} is below "
                     f"controller.reach_threshold_px ({_num(ctl.reach_threshold_px)})")

    # State is sampled by the control loop: a topic cannot be fresher than the loop.
    for name in ("pose", "arm", "vision", "job", "health"):
        at_most(f"publish.{name}", getattr(cfg.publish, name), "loop.rate_hz", cfg.loop.rate_hz)

    zenoh = cfg.zenoh
    if ok("zenoh.mode", "zenoh.listen", "zenoh.connect"):
        if zenoh.mode == "client":
            if "zenoh.listen" in given and zenoh.listen:
                problems.add("zenoh.listen", "a Zenoh client does not listen: leave it out or empty in client mode")
            elif zenoh.listen:
                zenoh = dataclasses.replace(zenoh, listen=())  # the router-mode default does not apply
            if not zenoh.connect:
                problems.add("zenoh.connect", "is empty: a Zenoh client needs an endpoint to connect to")
        elif not zenoh.listen and not zenoh.connect:
            problems.add("zenoh.listen", f"is empty, and so is zenoh.connect: nothing could reach this {zenoh.mode}")

    auth = cfg.auth
    if ok("auth.users"):
        seen: dict[str, int] = {}
        for index, user in enumerate(auth.users):
            if user.name in seen:
                problems.add(f"auth.users[{index}].name",
                             f"{_shown(user.name)} is already the name of auth.users[{seen[user.name]}]")
            seen.setdefault(user.name, index)
            if ok("auth.enabled") and auth.enabled and not user.password_file:
                problems.add(f"auth.users[{index}].password_file", "missing: required when auth.enabled is true")
        if ok("auth.enabled") and auth.enabled and not auth.users:
            problems.add("auth.users", "none given while auth.enabled is true: nobody could connect")

    if ok("sim.scene", "sim.seed") and cfg.sim.scene is not None and cfg.sim.seed is not None:
        problems.add("sim.seed", f"{cfg.sim.seed} is given together with sim.scene: give one "
                                 "(a scene file may hold its own seed)")
    return dataclasses.replace(cfg, zenoh=zenoh)


def _warn(cfg: Config) -> None:
    """Allowed but worth an operator's attention (DESIGN: traffic on loopback only)."""
    exposed = [e for e in cfg.zenoh.listen if not _is_loopback(_endpoint_host(e))]
    for endpoint in exposed:
        log.warning("config key zenoh.listen: %s is not a loopback address: other machines can reach this "
                    "daemon%s", endpoint, "" if cfg.auth.enabled else ", and auth.enabled is false")
    if cfg.auth.enabled and not any(user.role == "commander" for user in cfg.auth.users):
        log.warning("config key auth.users: no user has the role commander: nobody can command the robot")


def from_dict(data: Mapping[str, Any]) -> Config:
    """Validate a parsed file (or a ``to_dict()`` result); raises ConfigError listing every problem."""
    problems = _Problems()
    if not isinstance(data, Mapping):
        raise ConfigError([f"config: expected a table at the top level, got {_kind(data)}"])
    data = dict(data)
    zenoh = data.get("zenoh")
    if isinstance(zenoh, Mapping):
        data["zenoh"] = dict(zenoh)
        _check_scouting(data["zenoh"], problems)
    given: set[str] = set()
    cfg = _parse_section(Config, data, "", problems, given)
    cfg = _cross_check(cfg, problems, given)
    if problems.lines:
        raise ConfigError(problems.lines)
    _warn(cfg)
    return cfg


def load(path: str | os.PathLike[str]) -> Config:
    """Read and validate one TOML file."""
    try:
        with open(path, "rb") as fh:
            data = tomllib.load(fh)
    except OSError as exc:
        raise ConfigError([f"config file {path}: cannot read it: {exc.strerror or exc}"]) from exc
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError([f"config file {path}: not valid TOML: {exc}"]) from exc
    return from_dict(data)


def default() -> Config:
    """The configuration with every key at its default (the simulated rig)."""
    return Config()


def to_dict(cfg: Config) -> dict[str, Any]:
    """Plain dicts, lists and scalars (JSON-ready; None where a key is unset); ``from_dict`` reads it back."""
    return _dump(cfg)


# -- documentation of the schema ------------------------------------------------------------
def _walk(cls: type, prefix: str) -> Iterator[KeyInfo]:
    for info in _walk_keys(cls, prefix):
        yield info
        if info.key == "zenoh.connect":
            yield KeyInfo("zenoh.scouting.multicast.enabled", "bool", False, "false only", "",
                          "multicast scouting: always off; true is an error")


def schema() -> list[KeyInfo]:
    """Every key of the file in file order (``auth.users[].name``: a key of each user table). A
    device table's keys come once per backend that has them, the default backend's first,
    each with its ``KeyInfo.interface``; ``devices.<device>.interface`` itself has none."""
    return list(_walk(Config, ""))


# -- the reference tables of docs/configuration.md ------------------------------------------
REFERENCE_TABLES = ("virtual", "every")  # <!-- reference: NAME --> ... <!-- end reference --> in the doc
_REFERENCE = re.compile(r"(<!-- reference: (?P<name>[a-z]+) -->\n)(?P<table>.*?)(<!-- end reference -->)", re.DOTALL)


def _cell(text: str) -> str:
    return text.replace("|", "&#124;")


def _default_cell(info: KeyInfo) -> str:
    if info.required:
        return "(required)"
    return "`none`" if info.default is None else f"`{json.dumps(info.default)}`"


def reference_table(name: str) -> str:
    """One Markdown table of the schema: ``every`` key of the file with the default backend of
    each device, or the keys of the ``virtual`` backends' sections."""
    if name not in REFERENCE_TABLES:
        raise ValueError(f"unknown reference table {name!r}; known: {', '.join(REFERENCE_TABLES)}")
    keys = schema()
    default_backend = {info.key.removesuffix(".interface"): info.default for info in keys
                       if info.key.startswith("devices.") and info.key.endswith(".interface") and not info.interface}
    rows = ["| key | type | default | range | meaning |", "| --- | --- | --- | --- | --- |"]
    for info in keys:
        device = ".".join(info.key.split(".")[:2])
        if name == "virtual" and info.interface != "virtual":
            continue
        if name == "every" and info.interface not in ("", default_backend.get(device)):
            continue
        allowed = f"`{info.range}`" if "{" in info.range else info.range  # a pattern, as code
        rows.append(f"| `{info.key}` | {_cell(info.type)} | {_default_cell(info)} | "
                    f"{_cell(' '.join(part for part in (allowed, info.unit) if part))} | {_cell(info.doc)} |")
    return "\n".join(rows) + "\n"


def with_reference(text: str) -> str:
    """``text`` (docs/configuration.md) with each ``<!-- reference: NAME -->`` table made anew
    from the schema."""
    return _REFERENCE.sub(lambda m: m[1] + reference_table(m["name"]) + m[4], text)


# -- mapping onto the rest of the daemon ----------------------------------------------------
def controller_config(cfg: Config) -> ControllerConfig:
    """The controller's settings: the configured keys over ControllerConfig's own defaults."""
    from noviced.robot import ControllerConfig

    ctl = cfg.controller
    return dataclasses.replace(
        ControllerConfig(),
        rotor_deg=ctl.rotor_deg, shoulder_deg=ctl.shoulder_deg, elbow_deg=ctl.elbow_deg, park_deg=ctl.park_deg,
        arm_speed_pct=cfg.devices.arm.speed_pct,
        gripper_open_mm=ctl.gripper_open_mm, gripper_closed_mm=ctl.gripper_closed_mm,
        approach_step_mm=ctl.approach_step_mm, approach_speed_mm_s=ctl.approach_speed_mm_s,
        center_threshold_px=ctl.center_threshold_px, parallel_threshold=ctl.parallel_threshold,
        reach_threshold_px=ctl.reach_threshold_px, grasp_tolerance_px=ctl.grasp_tolerance_px,
        reach_margin_deg=ctl.reach_margin_deg, max_adjust_steps=ctl.max_adjust_steps,
        max_reach_attempts=ctl.max_reach_attempts, table_clearance_px=ctl.table_clearance_px,
    )


def vision_config(cfg: Config) -> VisionConfig:
    """The vision's thresholds: the configured keys over VisionConfig's own defaults."""
    from noviced.vision import HsvRange, VisionConfig

    v = cfg.vision
    return dataclasses.replace(
        VisionConfig(),
        target_hsv=HsvRange(v.target_hsv_low, v.target_hsv_high),
        gripper_hsv=HsvRange(v.gripper_hsv_low, v.gripper_hsv_high),
        edge_hsv=HsvRange(v.edge_hsv_low, v.edge_hsv_high),
        cleanup_aperture_px=v.cleanup_aperture_px, min_target_area_px=v.min_target_area_px,
        max_target_area_frac=v.max_target_area_frac, max_target_aspect=v.max_target_aspect,
        min_target_fill=v.min_target_fill, target_merge_gap_px=v.target_merge_gap_px,
        ambiguity_area_ratio=v.ambiguity_area_ratio, min_pad_area_px=v.min_pad_area_px,
        max_pad_area_frac=v.max_pad_area_frac, pad_closing_px=v.pad_closing_px,
        min_pad_separation=v.min_pad_separation, max_pad_separation=v.max_pad_separation,
        max_pad_area_ratio=v.max_pad_area_ratio,
        max_edge_slope=v.max_edge_slope, min_edge_columns=v.min_edge_columns, edge_outlier_px=v.edge_outlier_px,
        corner_slope_margin=v.corner_slope_margin, max_edge_extrapolation_px=v.max_edge_extrapolation_px,
    )


def navigation_config(cfg: Config) -> NavigationConfig:
    """Navigation round the table: the configured keys over NavigationConfig's own defaults."""
    from noviced.master import NavigationConfig

    nav = cfg.controller.navigation
    return dataclasses.replace(NavigationConfig(), **{f.name: getattr(nav, f.name) for f in fields(nav)})


def for_rig(cfg: Config, info: Mapping[str, Any]) -> Config:
    """The same configuration with the devices pointed at a running rig (``novice-rig``'s JSON line).

    The rig speaks the Labmate's and the CRS Plus's wire protocols and serves camera streams:
    a device whose section has a serial ``port`` (cameras: ``left``/``right`` sources) is
    pointed at the rig's; a device of another backend (``interface = "virtual"``) stays as it is.
    """
    try:
        base, arm = str(info["labmate"]), str(info["crsplus"])
        left, right = str(info["cameras"]["left"]), str(info["cameras"]["right"])
    except (KeyError, TypeError) as exc:
        raise ConfigError([f"config: the rig's device list lacks {exc}"]) from None
    devices = cfg.devices
    pointed: dict[str, Any] = {}
    for name, section, changes in (("base", devices.base, {"port": base}), ("arm", devices.arm, {"port": arm}),
                                   ("cameras", devices.cameras, {"left": left, "right": right})):
        if all(hasattr(section, key) for key in changes):
            pointed[name] = dataclasses.replace(section, **changes)  # type: ignore[type-var]
        else:
            log.info("config key devices.%s.interface: %s, not on the rig", name, section.interface)
    return dataclasses.replace(cfg, devices=dataclasses.replace(devices, **pointed))


def data_path(cfg: Config, environ: Mapping[str, str] | None = None) -> Path:
    """``data_dir`` resolved: ``~`` expanded; relative to $STATE_DIRECTORY (systemd) if set, else to the cwd."""
    env = os.environ if environ is None else environ
    path = Path(cfg.data_dir).expanduser()
    if path.is_absolute():
        return path
    state = env.get("STATE_DIRECTORY", "").split(":")[0]  # systemd lists several directories colon-separated
    return (Path(state) if state else Path.cwd()) / path


@dataclass(frozen=True)
class Credential:
    name: str
    role: str
    password: str = field(repr=False)  # never in a log line or a traceback


def _expand(path: str, env: Mapping[str, str]) -> str:
    def var(match: re.Match[str]) -> str:
        name = match.group(1) or match.group(2)
        if name not in env:
            raise KeyError(name)
        return env[name]

    return os.path.expanduser(re.sub(r"\$\{(\w+)\}|\$(\w+)", var, path))


def read_credentials(cfg: Config, environ: Mapping[str, str] | None = None) -> list[Credential]:
    """Each user's password from its file (one line; a trailing newline is dropped). Empty when auth is off.

    Raises ConfigError naming every file that is missing, unreadable, empty or more than one line.
    """
    if not cfg.auth.enabled:
        return []
    env = os.environ if environ is None else environ
    problems: list[str] = []
    found: list[Credential] = []
    for index, user in enumerate(cfg.auth.users):
        key = f"config key auth.users[{index}].password_file"
        try:
            path = _expand(user.password_file, env)
        except KeyError as exc:
            problems.append(f"{key}: {user.password_file}: environment variable ${exc.args[0]} is not set")
            continue
        try:
            with open(path, encoding="utf-8") as fh:
                text = fh.read()
                mode = os.fstat(fh.fileno()).st_mode
        except (OSError, UnicodeDecodeError) as exc:
            reason = exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc)
            problems.append(f"{key}: cannot read {path}: {reason}")
            continue
        password = text.removesuffix("\n")
        password = password.removesuffix("\r")
        if not password:
            problems.append(f"{key}: {path} is empty")
            continue
        if "\n" in password or "\r" in password:
            problems.append(f"{key}: {path} holds more than one line (the password is the whole first line)")
            continue
        if mode & (stat.S_IRWXG | stat.S_IRWXO):
            log.warning("%s: %s is readable by group or others (chmod 600 it)", key, path)
        found.append(Credential(user.name, user.role, password))
    if problems:
        raise ConfigError(problems)
    return found


# -- python -m noviced.config --check FILE | --reference DOC ---------------------------------
def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m noviced.config",
                                     description="Validate a noviced configuration file.")
    what = parser.add_mutually_exclusive_group(required=True)
    what.add_argument("--check", metavar="FILE", help="the TOML file to validate")
    what.add_argument("--reference", metavar="DOC", type=Path,
                      help="rewrite the key tables of DOC (docs/configuration.md) from the schema")
    args = parser.parse_args(argv)
    if args.reference is not None:
        text = args.reference.read_text(encoding="utf-8")
        if not _REFERENCE.search(text):
            sys.stdout.write(f"{args.reference}: no <!-- reference: NAME --> table to rewrite\n")
            return 2
        updated = with_reference(text)
        if updated != text:
            args.reference.write_text(updated, encoding="utf-8")
        sys.stdout.write(f"{args.reference}: {'rewritten' if updated != text else 'up to date'}\n")
        return 0
    logging.basicConfig(level=logging.WARNING, stream=sys.stderr, format="%(levelname)s %(message)s")
    try:
        load(args.check)
    except ConfigError as exc:
        sys.stdout.write(f"{exc}\n")
        return 2
    sys.stdout.write("ok\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
