"""The virtual arm: five joints and a gripper that go where they are commanded, at once.

``VirtualArm`` owns the commanded joint angles (RAPL-II order, starting in the CRS Plus's
ready pose), the gripper opening, the speed setting, and a latched collision stop
(``fault_stop``) that refuses motion with :class:`drivers.ArmCollision` until
``clear_faults``, as the controller does. Its encoders read exactly what was commanded.
Limits and the protective stop are :class:`drivers.interfaces.Arm`'s.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable

from drivers import ArmCollision, Disconnected
from drivers.interfaces import JOINT_NAMES, Arm, ArmStatus, JointLimits, LinkStats

log = logging.getLogger(__name__)

DEVICE = "virtual arm"
COLLISION_STOP = 25  # the CRS Plus's code (025-COLLISION STOP.), so callers read both alike
READY_DEG = (0.0, 90.0, 0.0, 0.0, 0.0)


class VirtualArm(Arm):
    """An arm without hardware; every motion completes before its call returns."""

    def __init__(self, limits: JointLimits | None = None, speed_pct: int = 100) -> None:
        super().__init__(limits)
        self._lock = threading.Lock()
        self._joints = list(READY_DEG)
        self._gripper_mm = self.limits.gripper_mm[1]
        self._speed = int(speed_pct)
        self._fault: str | None = None
        self._closed = False
        self._commands = 0
        self.halts = 0

    @property
    def gripper_mm(self) -> float:
        """The gripper's opening now (mm)."""
        with self._lock:
            return self._gripper_mm

    def fault_stop(self, fault: str = "collision") -> None:
        """Latch a collision stop (what the controller does when a link touches something):
        every motion is refused with :class:`drivers.ArmCollision` until ``clear_faults``."""
        with self._lock:
            self._fault = fault

    def known_posture(self) -> list[float] | None:
        with self._lock:
            return list(self._joints)

    def known_faults(self) -> tuple[str, ...]:
        with self._lock:
            return ("collision",) if self._fault else ()

    # -- Arm hooks ------------------------------------------------------------------------------
    def _move_absolute(self, joints_deg: list[float]) -> None:
        self._command(lambda: joints_deg)

    def _move_incremental(self, deltas_deg: list[float]) -> None:
        self._command(lambda: [a + d for a, d in zip(self._joints, deltas_deg)])

    def _move_joint(self, joint: int, delta_deg: float) -> None:
        self._command(lambda: [a + (delta_deg if i == joint - 1 else 0.0) for i, a in enumerate(self._joints)])

    def _ready(self) -> None:
        self._command(lambda: list(READY_DEG))

    def _grip(self, width_mm: float) -> None:
        self._gripper(width_mm)

    def _open(self) -> None:
        self._gripper(self.limits.gripper_mm[1])

    def _close(self) -> None:
        self._gripper(self.limits.gripper_mm[0])

    def _set_speed(self, percent: int) -> None:
        with self._lock:
            self._usable()
            self._speed = percent

    def _read_commanded(self) -> list[float]:
        with self._lock:
            self._usable()
            return list(self._joints)

    def _read_actual(self) -> list[float]:
        return self._read_commanded()

    def _halt(self) -> None:
        with self._lock:
            self._usable()
            self.halts += 1  # nothing is ever left moving: every motion ended before its call returned

    def _read_status(self) -> ArmStatus:
        with self._lock:
            self._usable()
            joints = len(JOINT_NAMES)
            return ArmStatus(last_error=COLLISION_STOP if self._fault else 0, speed_pct=self._speed, homed=True,
                             done=(True,) * joints, limp=(False,) * joints)

    def _clear_faults(self) -> None:
        with self._lock:
            self._usable()
            self._fault = None

    def link_stats(self) -> LinkStats:
        return LinkStats(frames_sent=self._commands, frames_received=self._commands)

    def close(self) -> None:
        with self._lock:
            self._closed = True

    # -- the model ------------------------------------------------------------------------------
    def _command(self, target: Callable[[], list[float]]) -> None:
        with self._lock:
            self._usable()
            self._refuse_latched()
            self._commands += 1
            self._joints = [float(a) for a in target()]

    def _gripper(self, width_mm: float) -> None:
        with self._lock:
            self._usable()
            self._refuse_latched()
            self._commands += 1
            self._gripper_mm = float(width_mm)

    def _refuse_latched(self) -> None:
        if self._fault:
            raise ArmCollision(DEVICE, COLLISION_STOP, f"COLLISION STOP ({self._fault}; clear_faults to go on)",
                               faults=("collision",))

    def _usable(self) -> None:
        if self._closed:
            raise Disconnected(f"{DEVICE}: closed")


__all__ = ["VirtualArm"]
