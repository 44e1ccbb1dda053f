"""The daemon's configuration: one TOML file, its schema, and its strict validation.

This module owns the daemon's configuration file as a whole: the daemon's own sections
(robot name, data directory, loop, publishing, Zenoh, authentication, the emulated rig:
each key's type, default, allowed range and meaning kept beside its field), the checks
across sections, and the file's documentation (``docs/configuration.md``'s tables, made
from the schema; ``systemd/noviced.example.toml``). Every other section is declared by its
consumer and used as parsed: ``[controller]`` is ``noviced.robot.ControllerConfig`` (with
its ``NavigationConfig``), ``[vision]`` ``noviced.vision.VisionConfig``, ``[networks]``
``noviced.nets.NetworksConfig`` (the networks' image size is the cameras',
:func:`image_size`); each
``[devices.*]`` table is the section class of the backend its ``interface`` key names
(``drivers.registry``; the keys every backend of a kind shares, such as the limits, are
``drivers.sections``), opened by ``drivers.registry.open_base`` & co. The declaration and
validation toolkit is ``drivers.spec``. Also here: the emulated rig's device paths
(:func:`for_rig`), the data directory (:func:`data_path`) and the users' passwords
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
from dataclasses import MISSING, dataclass, field
from pathlib import Path
from typing import Any

from drivers import registry
from drivers.interfaces import JOINT_NAMES
from drivers.sections import ArmSection, BaseSection, CameraSection, JointLimitsDeg
from drivers.spec import INVALID as _INVALID
from drivers.spec import Bool as _Bool
from drivers.spec import Choice as _Choice
from drivers.spec import KeyInfo
from drivers.spec import OrNone as _Optional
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
from noviced.bus.session import is_loopback
from noviced.nets import DEFAULT_IMAGE_SIZE, NetworksConfig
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
    "Credential",
    "Devices",
    "JointLimitsDeg",
    "KeyInfo",
    "LoopSettings",
    "PublishSettings",
    "SimSettings",
    "ZenohSettings",
    "data_path",
    "default",
    "for_rig",
    "from_dict",
    "image_size",
    "load",
    "main",
    "read_credentials",
    "reference_table",
    "schema",
    "to_dict",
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
class _Endpoints(_Spec):
    type_text = "array of strings"

    def range_text(self) -> str:
        return "each tcp/HOST:PORT, udp/HOST:PORT or tls/HOST:PORT"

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
_LOCATOR = re.compile(r"(?P<proto>tcp|udp|tls)/(?P<host>\[[^\]]*\]|[^/:\[\]]+):(?P<port>[0-9]{1,5})")


def _endpoint_host(endpoint: str) -> str:
    match = _LOCATOR.fullmatch(endpoint)
    assert match is not None
    return match["host"].strip("[]")


def _endpoint_problem(endpoint: str) -> str | None:
    match = _LOCATOR.fullmatch(endpoint)
    if match is None:
        return "is not an explicit locator tcp/HOST:PORT, udp/HOST:PORT or tls/HOST:PORT (IPv6 as tcp/[::1]:7447)"
    host, port = match["host"], int(match["port"])
    if not 1 <= port <= 65535:
        return f"has port {port}, out of range 1..65535"
    return _bad_host(host)


def _bad_host(host: str) -> str | None:
    """What is wrong with a host: an IPv6 address (bracketed in a locator, bare in
    ``live.host``), an IPv4 address or a host name; None when nothing is."""
    bare = host[1:-1] if host.startswith("[") else host
    if host.startswith("[") or ":" in bare:
        try:
            ipaddress.IPv6Address(bare)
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


def _robot_name_problem(name: str) -> str | None:
    if re.fullmatch(ROBOT_NAME_PATTERN, name):
        return None
    return f"must match {ROBOT_NAME_PATTERN} (it becomes a Zenoh key chunk: novice/<robot>/...)"


def _non_empty(value: str) -> str | None:
    return None if value.strip() else "is empty"


def _user_name_problem(name: str) -> str | None:
    return None if re.fullmatch(USER_NAME_PATTERN, name) else f"must match {USER_NAME_PATTERN}"


def _login_name_problem(name: str) -> str | None:
    return None if name == "" or re.fullmatch(r"[A-Za-z0-9_.@-]{1,64}", name) else "is not a user name"


def _absolute_path_problem(path: str) -> str | None:
    return None if path == "" or path.startswith("/") else "must be an absolute path"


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


def _recording_name_problem(name: str) -> str | None:
    if not name or "/" in name or name.startswith(".") or "\\" in name:
        return "is not a plain file name (no '/', not starting with '.')"
    try:
        name.format(robot="r", start="s")
    except (KeyError, IndexError, ValueError) as exc:
        return f"has a placeholder other than {{robot}} and {{start}} ({exc})"
    return None


@dataclass(frozen=True)
class RecordSettings:
    """Recording the session to MCAP files (``noviced.view.recorder``): the same channels as
    the live view, every command with its caller and reply, and the rig's truth when simulated."""

    enabled: bool = _key(False, _Bool(), "record the session")
    directory: str = _key("recordings", _Str(_non_empty, "path"),
                          "where the files go; a relative path is taken as data_dir's is")
    name: str = _key("{robot}-{start}", _Str(_recording_name_problem, "file name; {robot}, {start} filled in"),
                     "file name without .mcap ({start}: UTC start time); rotation appends .1, .2 ...")
    max_file_mb: float = _key(256.0, _float(0.01, 1e6), "start a new file once one holds this much", "MB")
    max_file_age_s: float = _key(3600.0, _float(1.0, 1e7), "start a new file once one is this old", "s")
    budget_mb: float = _key(4096.0, _float(0.01, 1e9),
                            "delete the directory's oldest recordings while all of them hold more", "MB")
    flush_s: float = _key(1.0, _float(0.05, 60.0), "finish a chunk this often: the most a kill -9 loses", "s")
    truth_hz: float = _key(2.0, _float(0.0, 50.0), "the rig's truth recorded this often when simulated; 0: not",
                           "Hz")


def _host_problem(host: str) -> str | None:
    """``live.host``: an address (IPv6 bare, not bracketed) or a host name."""
    return None if not host.startswith("[") and _bad_host(host) is None else "is not an address or a host name"


@dataclass(frozen=True)
class LiveSettings:
    """The live view (``noviced.view.live``): the Foxglove WebSocket protocol, the same
    channels as the recordings, the command verbs as services (through Zenoh, so with the
    same validation, authentication and roles)."""

    enabled: bool = _key(False, _Bool(), "serve the live view")
    host: str = _key("127.0.0.1", _Str(_host_problem, "address or host name"),
                     "address to bind; the protocol has no authentication, so a non-loopback one is refused "
                     "with auth.enabled and warned about without")
    port: int = _key(8765, _int(0, 65535), "TCP port; 0: any free one (status says which)")


@dataclass(frozen=True)
class ViewSettings:
    """How the live view and the recordings draw the arm in 3D: display only, nothing else
    uses these (the controller has no kinematic model)."""

    arm_mount_mm: tuple[float, ...] = _key((200.0, 0.0, 600.0), _Vector(3),
                                           "the shoulder joint on the platform: forward, left, up from its centre "
                                           "at the floor", "mm")
    arm_links_mm: tuple[float, ...] = _key((254.0, 254.0, 160.0), _Vector(3),
                                           "upper arm, forearm, wrist to grasp point", "mm")


@dataclass(frozen=True)
class ZenohSettings:
    """The daemon's Zenoh session. Multicast scouting is always off (no key enables it)."""

    mode: str = _key("router", _Choice(ZENOH_MODES),
                     "router: its own session others connect to; client/peer: join an existing zenohd")
    listen: tuple[str, ...] = _key(("tcp/127.0.0.1:7447",), _Endpoints(),
                                   "endpoints to listen on; a non-loopback address is logged as a warning "
                                   "(a client listens on none)")
    connect: tuple[str, ...] = _key((), _Endpoints(), "endpoints to connect to (a client needs one)")
    allow_plain_remote: bool = _key(False, _Bool(), "allow a tcp/ or udp/ endpoint that is not on loopback "
                                    "(unencrypted across a network: a loud warning); otherwise use tls/")
    tls_certificate: str = _key("", _Str(_absolute_path_problem, "absolute path"),
                                "PEM certificate this daemon shows on its tls/ listen endpoints")
    tls_private_key: str = _key("", _Str(_absolute_path_problem, "absolute path"),
                                "PEM private key of tls_certificate")
    tls_root_ca: str = _key("", _Str(_absolute_path_problem, "absolute path"),
                            "PEM certificate of the authority that signed the tls/ routers it connects to")
    user: str = _key("", _Str(_login_name_problem, "[A-Za-z0-9_.@-]{1,64}"),
                     "the user this daemon logs in as to the router it connects to (with password_file)")
    password_file: str = _key("", _Str(_password_file_problem, "absolute path"),
                              "file holding that user's password; read at start-up")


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
    controller: ControllerConfig = _section(ControllerConfig, "the learned controller")
    vision: VisionConfig = _section(VisionConfig, "the vision's thresholds")
    networks: NetworksConfig = _section(NetworksConfig, "the networks' hidden-layer sizes, and how reaching fits")
    loop: LoopSettings = _section(LoopSettings, "the control loop")
    publish: PublishSettings = _section(PublishSettings, "state publishing")
    zenoh: ZenohSettings = _section(ZenohSettings, "Zenoh")
    auth: AuthSettings = _section(AuthSettings, "authentication")
    record: RecordSettings = _section(RecordSettings, "recording to MCAP")
    live: LiveSettings = _section(LiveSettings, "the live view (Foxglove WebSocket)")
    view: ViewSettings = _section(ViewSettings, "the 3D view's arm geometry")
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
    for name in ("backoff_mm", "past_table_mm", "forward_mm", "search_step_mm", "creep_max_mm", "creep_margin_mm",
                 "bumper_backoff_mm"):
        at_most(f"controller.navigation.{name}", getattr(nav, name), "devices.base.max_move_mm", base.max_move_mm)
    for name in ("approach_step_mm", "training_backoff_mm"):
        at_most(f"controller.{name}", getattr(ctl, name), "devices.base.max_move_mm", base.max_move_mm)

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
    if ok("zenoh.listen", "zenoh.connect", "zenoh.allow_plain_remote", "zenoh.tls_certificate",
          "zenoh.tls_private_key"):
        for name, endpoints in (("listen", zenoh.listen), ("connect", zenoh.connect)):
            for index, endpoint in enumerate(endpoints):
                proto = endpoint.split("/", 1)[0]
                if proto != "tls" and not zenoh.allow_plain_remote and not is_loopback(_endpoint_host(endpoint)):
                    problems.add(f"zenoh.{name}[{index}]",
                                 f"{_shown(endpoint)} is not on loopback and not TLS: Zenoh would carry commands "
                                 "unencrypted across the network. Use tls/HOST:PORT with zenoh.tls_certificate "
                                 "and tls_private_key (and tls_root_ca on the side that connects), or set "
                                 "zenoh.allow_plain_remote = true")
                if proto == "tls" and name == "listen" and not (zenoh.tls_certificate and zenoh.tls_private_key):
                    problems.add(f"zenoh.{name}[{index}]", f"{_shown(endpoint)} needs zenoh.tls_certificate "
                                                          "and zenoh.tls_private_key")

    if ok("zenoh.user", "zenoh.password_file") and bool(zenoh.user) != bool(zenoh.password_file):
        problems.add("zenoh.password_file" if zenoh.user else "zenoh.user",
                     "zenoh.user and zenoh.password_file go together: give both, or neither")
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

    live = cfg.live
    if ok("live.enabled", "live.host", "auth.enabled") and live.enabled and auth.enabled \
            and not is_loopback(live.host):
        problems.add("live.host", f"{_shown(live.host)} is not a loopback address while auth.enabled is true: the "
                                  "Foxglove WebSocket protocol has no authentication, so anyone reaching the port "
                                  "would see the robot; bind loopback and tunnel (ssh -L)")

    if ok("sim.scene", "sim.seed") and cfg.sim.scene is not None and cfg.sim.seed is not None:
        problems.add("sim.seed", f"{cfg.sim.seed} is given together with sim.scene: give one "
                                 "(a scene file may hold its own seed)")
    return dataclasses.replace(cfg, zenoh=zenoh)


def _warn(cfg: Config) -> None:
    """Allowed but worth an operator's attention (DESIGN: traffic on loopback only)."""
    exposed = [e for e in cfg.zenoh.listen if not is_loopback(_endpoint_host(e))]
    for endpoint in exposed:
        log.warning("config key zenoh.listen: %s is not a loopback address: other machines can reach this "
                    "daemon%s%s", endpoint, "" if cfg.auth.enabled else ", and auth.enabled is false",
                    "" if endpoint.startswith("tls/") else ", UNENCRYPTED (zenoh.allow_plain_remote)")
    if cfg.live.enabled and not is_loopback(cfg.live.host):
        log.warning("config key live.host: %s is not a loopback address: whoever reaches port %d sees the robot "
                    "and may call its services", cfg.live.host, cfg.live.port)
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


def image_size(cfg: Config) -> tuple[int, int]:
    """The image size (columns, rows) the networks are built for: ``devices.cameras.width`` x
    ``height``. With ``height`` none (the camera's own: a stream sends its size, the rig's
    cameras 240 rows) the rows are ``noviced.nets.DEFAULT_IMAGE_SIZE``'s."""
    cams = cfg.devices.cameras
    return cams.width, cams.height if cams.height is not None else DEFAULT_IMAGE_SIZE[1]


def data_path(cfg: Config, environ: Mapping[str, str] | None = None) -> Path:
    """``data_dir`` resolved: ``~`` expanded; relative to $STATE_DIRECTORY (systemd) if set, else to the cwd."""
    return _state_path(cfg.data_dir, environ)


def recording_path(cfg: Config, environ: Mapping[str, str] | None = None) -> Path:
    """``record.directory`` resolved as ``data_dir`` is."""
    return _state_path(cfg.record.directory, environ)


def _state_path(value: str, environ: Mapping[str, str] | None) -> Path:
    env = os.environ if environ is None else environ
    path = Path(value).expanduser()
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
        password = _read_password(f"config key auth.users[{index}].password_file", user.password_file, env, problems)
        if password is not None:
            found.append(Credential(user.name, user.role, password))
    if problems:
        raise ConfigError(problems)
    return found


def read_router_login(cfg: Config, environ: Mapping[str, str] | None = None) -> tuple[str, str] | None:
    """``zenoh.user`` and the password in ``zenoh.password_file``: how this daemon logs in to
    the router it joins; None when no user is set. ConfigError as ``read_credentials``."""
    if not cfg.zenoh.user:
        return None
    problems: list[str] = []
    password = _read_password("config key zenoh.password_file", cfg.zenoh.password_file,
                              os.environ if environ is None else environ, problems)
    if password is None:
        raise ConfigError(problems)
    return cfg.zenoh.user, password


def _read_password(key: str, where: str, env: Mapping[str, str], problems: list[str]) -> str | None:
    """The one line of the password file ``where`` (``~``, ``$VAR`` expanded); None, with the
    reason added to ``problems``, when it cannot be had."""
    try:
        path = _expand(where, env)
    except KeyError as exc:
        problems.append(f"{key}: {where}: environment variable ${exc.args[0]} is not set")
        return None
    try:
        with open(path, encoding="utf-8") as fh:
            text = fh.read()
            mode = os.fstat(fh.fileno()).st_mode
    except (OSError, UnicodeDecodeError) as exc:
        reason = exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc)
        problems.append(f"{key}: cannot read {path}: {reason}")
        return None
    password = text.removesuffix("\n").removesuffix("\r")
    if not password:
        problems.append(f"{key}: {path} is empty")
        return None
    if "\n" in password or "\r" in password:
        problems.append(f"{key}: {path} holds more than one line (the password is the whole first line)")
        return None
    if mode & (stat.S_IRWXG | stat.S_IRWXO):
        log.warning("%s: %s is readable by group or others (chmod 600 it)", key, path)
    return password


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
