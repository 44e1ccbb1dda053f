"""The ``devices.base`` section of the TRC Labmate driver (``interface = "labmate"``).

This module owns the Labmate's configuration keys (port, encoder and wheelbase geometry,
link timing, watchdog, and the limits every platform shares), their validation, and the
mapping of a parsed section onto ``LabmateBase.open``.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Any

from drivers import sections
from drivers.interfaces import BaseLimits
from drivers.labmate.driver import LabmateBase
from drivers.spec import Problems, integer, interface_key, key, number

log = logging.getLogger(__name__)

INTERFACE = "labmate"


@dataclass(frozen=True)
class LabmateSection:
    """The TRC Labmate platform on a serial line (``drivers.labmate.LabmateBase.open``)."""

    interface: str = interface_key(INTERFACE, "the platform's backend")
    port: str = key("/dev/ttyS0", sections.PORT, "serial port: device path or pyserial URL (spy:// for a wire trace)")
    ticks_per_mm: float = key(20.0, number(0.1, 1000.0), "encoder ticks per mm of wheel travel", "ticks/mm")
    wheelbase_mm: float = key(340.0, number(50.0, 2000.0), "nominal wheelbase the firmware's odometry uses", "mm")
    reply_timeout_s: float = key(0.08, number(0.0, 10.0, lo_open=True),
                                 "slack for a reply beyond its line time; then the frame is resent", "s")
    max_retries: int = key(16, integer(0, 100), "resends of one request before the link counts as lost")
    watchdog_s: float = key(0.5, number(0.1, 60.0),
                            "velocity-mode watchdog: the platform stops if not renewed in time (never off)", "s")
    speed_mm_s: float = sections.speed_mm_s()
    turn_speed_deg_s: float = sections.turn_speed_deg_s()
    max_speed_mm_s: float = sections.max_speed_mm_s()
    max_turn_speed_deg_s: float = sections.max_turn_speed_deg_s()
    max_move_mm: float = sections.max_move_mm()
    max_turn_deg: float = sections.max_turn_deg()

    def validate(self, prefix: str, problems: Problems) -> None:
        sections.validate_base(self, prefix, problems)

    def limits(self) -> BaseLimits:
        return sections.base_limits(self)

    def options(self) -> dict[str, Any]:
        """Keyword options of ``LabmateBase.open(self.port, **options)``."""
        return {
            "ticks_per_mm": self.ticks_per_mm,
            "wheelbase_mm": self.wheelbase_mm,
            "limits": self.limits(),
            "watchdog_s": self.watchdog_s,
            "reply_timeout_s": self.reply_timeout_s,
            "max_retries": self.max_retries,
            "default_speed_mm_s": self.speed_mm_s,
            "default_turn_deg_s": self.turn_speed_deg_s,
        }

    def open(self) -> LabmateBase:
        """Open the line and run the connect handshake."""
        log.info("labmate: opening %s", self.port)
        return LabmateBase.open(self.port, **self.options())


__all__ = ["INTERFACE", "LabmateSection"]
