"""Device drivers for NOVICE: the abstract interface of each device kind, the one
exception root every driver raises from, the serial link helpers shared by the
serial drivers (``drivers.line_quality``: a line's measured quality and the retry budgets it
gives), one subpackage per device (``labmate``, ``crsplus``, ``camera``), the
kinematic ``virtual`` backend of every interface, and the backend registry
(``drivers.registry``: ``open_base``, ``open_arm``, ``open_cameras`` open a device from its
configuration section, whose ``interface`` key names the backend). Serial devices are
opened by pyserial URL or path, so a real port, a PTY of the rig or ``spy://`` for a wire
trace all work unchanged.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any


class DriverError(Exception):
    """Root of every error a driver raises. Its message names the device and what failed."""


class ProtocolError(DriverError):
    """Bytes from the device could not be understood (bad frame, bad checksum, bad reply)."""


class DriverTimeout(DriverError):
    """The device did not answer within the allowed time."""


class DeviceError(DriverError):
    """The device answered with an error of its own.

    ``code`` is the device's numeric error code and ``text`` its message; ``faults`` names
    the latched faults that ended a motion (the platform's ``bumper``, ``estop``, ...), if any.
    """

    def __init__(self, device: str, code: int, text: str, faults: tuple[str, ...] = ()) -> None:
        super().__init__(f"{device}: device error {code:03d}: {text}")
        self.device = device
        self.code = code
        self.text = text
        self.faults = tuple(faults)


class ArmCollision(DeviceError):
    """The arm stopped on a collision (a link touched the table, the platform or the arm
    itself). The controller holds every further motion until ``Arm.clear_faults()``;
    where the arm stopped is read back with ``Arm.commanded()``."""


class LimitViolation(DriverError):
    """A command was refused before reaching the wire because it exceeds a configured limit."""


class Disconnected(DriverError):
    """The device's link is gone (unplugged, port closed, stream ended)."""


class MotionInhibited(DriverError):
    """A motion was refused before reaching the wire: the device is held by a protective
    stop (``inhibit``) until it is released."""


class SectionError(DriverError, ValueError):
    """A device's configuration section is invalid (an unknown key, a wrong type, a value out
    of range, an unknown ``interface``); ``problems`` lists each one, naming its dotted key."""

    def __init__(self, problems: Sequence[str]) -> None:
        self.problems = list(problems)
        super().__init__("\n".join(self.problems))


_REGISTRY_NAMES = ("open_base", "open_arm", "open_cameras", "parse_base", "parse_arm", "parse_cameras")


def __getattr__(name: str) -> Any:
    # The registry imports every driver (OpenCV, pyserial): only when it is asked for.
    if name in _REGISTRY_NAMES:
        from drivers import registry

        return getattr(registry, name)
    raise AttributeError(f"module 'drivers' has no attribute {name!r}")


__all__ = [
    "ArmCollision",
    "DeviceError",
    "Disconnected",
    "DriverError",
    "DriverTimeout",
    "LimitViolation",
    "MotionInhibited",
    "ProtocolError",
    "SectionError",
    "open_arm",
    "open_base",
    "open_cameras",
    "parse_arm",
    "parse_base",
    "parse_cameras",
]
