"""The ``devices.arm`` section of the CRS Plus driver (``interface = "crsplus"``).

This module owns the CRS Plus's configuration keys (port, echo pacing, retries, motion
timeout, homing, and the joint limits, gripper range and speed every arm shares), their
validation, and the mapping of a parsed section onto ``CrsPlusArm.open``. Opening sends no
SPEED: ``speed_pct`` is what the daemon sets once it has halted whatever an earlier run
left moving (``noviced.devices``).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Any

from drivers import sections
from drivers.crsplus.driver import CrsPlusArm
from drivers.interfaces import JointLimits
from drivers.spec import Bool, integer, interface_key, key, number

log = logging.getLogger(__name__)

INTERFACE = "crsplus"


@dataclass(frozen=True)
class CrsPlusSection:
    """The CRS Plus arm controller on a serial line (``drivers.crsplus.CrsPlusArm.open``)."""

    interface: str = interface_key(INTERFACE, "the arm's backend")
    port: str = key("/dev/ttyS1", sections.PORT, "serial port (9600 8N1): device path or pyserial URL")
    gripper_mm: tuple[float, float] = sections.gripper_mm()
    speed_pct: int = sections.speed_pct()
    echo_timeout_s: float = key(0.08, number(0.0, 2.0, lo_open=True),
                                "wait for each typed character's echo (the controller drops characters sent too fast)",
                                "s")
    max_retries: int = key(10, integer(0, 100), "re-sends after a damaged or ambiguous exchange")
    motion_timeout_s: float = key(60.0, number(0.0, 600.0, lo_open=True),
                                  "longest a motion may take before its prompt returns", "s")
    home_on_connect: bool = key(True, Bool(), "send HOME when the controller is not homed yet (once per power-up)")
    joint_limits_deg: sections.JointLimitsDeg = sections.joint_limits_deg()

    def limits(self) -> JointLimits:
        return sections.arm_limits(self)

    def options(self) -> dict[str, Any]:
        """Keyword options of ``CrsPlusArm.open(self.port, **options)``."""
        return {
            "limits": self.limits(),
            "echo_timeout_s": self.echo_timeout_s,
            "max_retries": self.max_retries,
            "home": self.home_on_connect,
            "motion_timeout_s": self.motion_timeout_s,
        }

    def open(self) -> CrsPlusArm:
        """Open the port and run the handshake (NOHELP, HOME if needed)."""
        log.info("crsplus: opening %s", self.port)
        return CrsPlusArm.open(self.port, **self.options())


__all__ = ["INTERFACE", "CrsPlusSection"]
