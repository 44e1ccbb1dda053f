"""The configuration keys every backend of one device kind shares, and the shape of a section.

Whatever its ``interface``, a platform's section has the motion limits and default speeds
(``max_speed_mm_s`` ... ``speed_mm_s``), an arm's the joint limits, gripper range and
speed (``joint_limits_deg``, ``gripper_mm``, ``speed_pct``), the cameras' the image size
(``width``, ``height``): the daemon and the controller read those keys without knowing the
backend. This module owns their declarations (each backend's section class lists them
through the factories here, in its own key order), the checks among them, their mapping
onto the interfaces' ``BaseLimits``/``JointLimits``, and the typing protocols
:class:`BaseSection`, :class:`ArmSection`, :class:`CameraSection` the registry returns.
It also holds the serial-port key the two serial drivers share.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Protocol

from drivers.interfaces import JOINT_NAMES, BaseLimits, JointLimits
from drivers.spec import (
    OrNone,
    Pair,
    Problems,
    Str,
    integer,
    join,
    key,
    num,
    number,
    section,
)

if TYPE_CHECKING:
    from drivers.interfaces import Arm, MobileBase, StereoPair

log = logging.getLogger(__name__)

# pyserial's URL handlers (serial.serial_for_url): any other scheme is a typo, not a port.
SERIAL_URL_SCHEMES = ("spy://", "socket://", "rfc2217://", "loop://", "hwgrep://", "alt://", "cp2110://")
PHYSICAL = JointLimits()  # the CRS Plus's own joint and gripper bounds: nothing configured may exceed them
_LIMITS = BaseLimits()


def serial_port_problem(port: str) -> str | None:
    if port.startswith("/") or port.lower().startswith(SERIAL_URL_SCHEMES):
        return None
    return f"is neither a device path (/dev/ttyS0) nor a pyserial URL ({', '.join(SERIAL_URL_SCHEMES)})"


PORT = Str(serial_port_problem, "device path or pyserial URL")


# -- the platform ---------------------------------------------------------------------------
def speed_mm_s() -> Any:
    return key(200.0, number(0.0, 1500.0, lo_open=True), "speed of a move that names none; at most max_speed_mm_s",
               "mm/s")


def turn_speed_deg_s() -> Any:
    return key(45.0, number(0.0, 360.0, lo_open=True),
               "speed of a turn that names none; at most max_turn_speed_deg_s", "deg/s")


def max_speed_mm_s() -> Any:
    return key(_LIMITS.max_linear_mm_s, number(0.0, 1500.0, lo_open=True),
               "fastest linear speed the driver lets through", "mm/s")


def max_turn_speed_deg_s() -> Any:
    return key(_LIMITS.max_angular_deg_s, number(0.0, 360.0, lo_open=True),
               "fastest turn rate the driver lets through", "deg/s")


def max_move_mm() -> Any:
    return key(_LIMITS.max_distance_mm, number(0.0, 20000.0, lo_open=True),
               "longest single straight move the driver lets through", "mm")


def max_turn_deg() -> Any:
    return key(_LIMITS.max_turn_deg, number(0.0, 720.0, lo_open=True), "largest single turn the driver lets through",
               "deg")


class BaseSection(Protocol):
    """What every platform section has (``devices.base``), whatever its backend."""

    @property
    def interface(self) -> str: ...
    @property
    def speed_mm_s(self) -> float: ...
    @property
    def turn_speed_deg_s(self) -> float: ...
    @property
    def max_speed_mm_s(self) -> float: ...
    @property
    def max_turn_speed_deg_s(self) -> float: ...
    @property
    def max_move_mm(self) -> float: ...
    @property
    def max_turn_deg(self) -> float: ...

    def limits(self) -> BaseLimits: ...

    def open(self) -> MobileBase: ...


def base_limits(section: BaseSection) -> BaseLimits:
    """The section's ``max_*`` keys as the interface's limits."""
    return BaseLimits(max_linear_mm_s=section.max_speed_mm_s, max_angular_deg_s=section.max_turn_speed_deg_s,
                      max_distance_mm=section.max_move_mm, max_turn_deg=section.max_turn_deg)


def validate_base(section: BaseSection, prefix: str, problems: Problems) -> None:
    """The default speeds are at most their limits (each checked only when both keys parsed)."""
    for name, limit in (("speed_mm_s", "max_speed_mm_s"), ("turn_speed_deg_s", "max_turn_speed_deg_s")):
        value, maximum = getattr(section, name), getattr(section, limit)
        if problems.usable(join(prefix, name), join(prefix, limit)) and value > maximum:
            problems.add(join(prefix, name), f"{num(value)} is above {join(prefix, limit)} ({num(maximum)})")


# -- the arm --------------------------------------------------------------------------------
def _joint(index: int) -> Any:
    low, high = PHYSICAL.bounds_deg[index]
    return key((low, high), Pair(low, high),
               f"joint {index + 1} ({JOINT_NAMES[index]}) [low, high]; within the CRS Plus's own bounds", "deg")


@dataclass(frozen=True)
class JointLimitsDeg:
    """Per-joint [low, high] in degrees, RAPL-II joint order; the arm refuses anything outside."""

    waist: tuple[float, float] = _joint(0)
    shoulder: tuple[float, float] = _joint(1)
    elbow: tuple[float, float] = _joint(2)
    wrist_pitch: tuple[float, float] = _joint(3)
    wrist_roll: tuple[float, float] = _joint(4)

    def bounds(self) -> tuple[tuple[float, float], ...]:
        return tuple(getattr(self, name) for name in JOINT_NAMES)


def gripper_mm() -> Any:
    return key(PHYSICAL.gripper_mm, Pair(*PHYSICAL.gripper_mm), "gripper opening [low, high]", "mm")


def speed_pct(doc: str = "RAPL-II SPEED set after connecting") -> Any:
    return key(100, integer(1, 100), doc, "%")


def joint_limits_deg() -> Any:
    """Declared last in a section: in TOML a sub-table ends its parent's keys."""
    return section(JointLimitsDeg, "joint limits")


class ArmSection(Protocol):
    """What every arm section has (``devices.arm``), whatever its backend."""

    @property
    def interface(self) -> str: ...
    @property
    def gripper_mm(self) -> tuple[float, float]: ...
    @property
    def speed_pct(self) -> int: ...
    @property
    def joint_limits_deg(self) -> JointLimitsDeg: ...

    def limits(self) -> JointLimits: ...

    def open(self) -> Arm: ...


def arm_limits(section: ArmSection) -> JointLimits:
    """The section's joint limits and gripper range as the interface's limits."""
    return JointLimits(bounds_deg=section.joint_limits_deg.bounds(), gripper_mm=section.gripper_mm)


# -- the cameras ----------------------------------------------------------------------------
def width() -> Any:
    return key(256, integer(16, 4096), "image width requested, and the networks' image width", "px")


def height(doc: str = "image height requested, and the networks' (none: 3/4 of the width requested, a stream "
                      "sends its own; the networks assume the rig's 240)") -> Any:
    return key(None, OrNone(integer(16, 4096)), doc, "px")


def image_size(width_px: int, height_px: int | None) -> tuple[int, int]:
    """(width, height) with the default height: 3/4 of the width."""
    return width_px, height_px if height_px is not None else width_px * 3 // 4


class CameraSection(Protocol):
    """What every cameras section has (``devices.cameras``), whatever its backend."""

    @property
    def interface(self) -> str: ...
    @property
    def width(self) -> int: ...
    @property
    def height(self) -> int | None: ...

    def open(self) -> StereoPair: ...


__all__ = [
    "PHYSICAL",
    "PORT",
    "SERIAL_URL_SCHEMES",
    "ArmSection",
    "BaseSection",
    "CameraSection",
    "JointLimitsDeg",
    "arm_limits",
    "base_limits",
    "gripper_mm",
    "height",
    "image_size",
    "joint_limits_deg",
    "max_move_mm",
    "max_speed_mm_s",
    "max_turn_deg",
    "max_turn_speed_deg_s",
    "serial_port_problem",
    "speed_mm_s",
    "speed_pct",
    "turn_speed_deg_s",
    "validate_base",
    "width",
]
