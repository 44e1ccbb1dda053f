"""The ``interface = "virtual"`` sections of ``devices.base``, ``devices.arm`` and ``devices.cameras``.

This module owns the virtual backends' configuration keys: the keys every backend of the
kind shares (limits, default speeds, joint limits, image size; ``drivers.sections``) and
the few of the model itself (a platform's modelled motion duration and watchdog, the
cameras' frame rate), their validation, and opening each backend from its section.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

from drivers import sections
from drivers.interfaces import BaseLimits, JointLimits
from drivers.spec import Problems, interface_key, key, number
from drivers.virtual.arm import VirtualArm
from drivers.virtual.base import VirtualBase
from drivers.virtual.cameras import VirtualCameras

log = logging.getLogger(__name__)

INTERFACE = "virtual"


@dataclass(frozen=True)
class VirtualBaseSection:
    """A kinematic platform without hardware (``drivers.virtual.VirtualBase``)."""

    interface: str = interface_key(INTERFACE, "the platform's backend")
    duration_scale: float = key(0.0, number(0.0, 10.0),
                                "wall seconds a move or turn lasts per second of it at its speed; 0: at once", "x")
    watchdog_s: float = key(0.5, number(0.1, 60.0), "a velocity not renewed within this stops", "s")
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

    def open(self) -> VirtualBase:
        log.info("virtual base: opening (duration scale %g)", self.duration_scale)
        return VirtualBase(self.limits(), default_speed_mm_s=self.speed_mm_s,
                           default_turn_deg_s=self.turn_speed_deg_s, watchdog_s=self.watchdog_s,
                           duration_scale=self.duration_scale)


@dataclass(frozen=True)
class VirtualArmSection:
    """A kinematic arm without hardware (``drivers.virtual.VirtualArm``)."""

    interface: str = interface_key(INTERFACE, "the arm's backend")
    gripper_mm: tuple[float, float] = sections.gripper_mm()
    speed_pct: int = sections.speed_pct("speed set after opening (the arm's status reports it)")
    joint_limits_deg: sections.JointLimitsDeg = sections.joint_limits_deg()

    def limits(self) -> JointLimits:
        return sections.arm_limits(self)

    def open(self) -> VirtualArm:
        log.info("virtual arm: opening")
        return VirtualArm(self.limits(), speed_pct=self.speed_pct)


@dataclass(frozen=True)
class VirtualCameraSection:
    """Two synthetic cameras on one frame clock (``drivers.virtual.VirtualCameras``)."""

    interface: str = interface_key(INTERFACE, "the cameras' backend")
    width: int = sections.width()
    height: int | None = sections.height("image height, and the networks' (none: 3/4 of the width; the networks "
                                         "assume 240)")
    frame_rate_hz: float = key(30.0, number(1.0, 240.0), "frames per second of each camera", "Hz")

    def open(self) -> VirtualCameras:
        log.info("virtual cameras: opening (%d px wide, %g Hz)", self.width, self.frame_rate_hz)
        return VirtualCameras(self.width, self.height, self.frame_rate_hz)


__all__ = ["INTERFACE", "VirtualArmSection", "VirtualBaseSection", "VirtualCameraSection"]
