"""The virtual platform: a differential-drive base whose odometry is its own kinematics.

``VirtualBase`` owns a pose integrated from the commands it takes — a move or a turn is a
motion segment that ends at once (``duration_scale`` 0) or after its length at its speed
times ``duration_scale`` wall seconds, a velocity runs until it is stopped, replaced or its
watchdog runs out — together with the latched faults a real platform would report. Limits
and the protective stop are :class:`drivers.interfaces.MobileBase`'s.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from dataclasses import dataclass

from drivers import DeviceError, Disconnected
from drivers.interfaces import BaseLimits, BaseStatus, LinkStats, MobileBase, Odometry

log = logging.getLogger(__name__)

DEVICE = "virtual base"
FAULT_ACTIVE = 4  # the Labmate's code for "a latched fault blocks motion", so callers read both alike
BATTERY_V = 24.0


@dataclass(frozen=True)
class _Segment:
    """One motion from pose (x, y, heading) at host time t0: linear and angular rates for
    ``duration_s`` (infinite for a velocity until it is stopped)."""

    x: float
    y: float
    heading: float
    t0: float
    linear_mm_s: float
    angular_rad_s: float
    duration_s: float
    velocity: bool = False  # a velocity command (ends by its watchdog), not a move or a turn

    def pose_at(self, t: float) -> tuple[float, float, float]:
        dt = min(max(0.0, t - self.t0), self.duration_s)
        v, w = self.linear_mm_s, self.angular_rad_s
        heading = self.heading + w * dt
        if abs(w) < 1e-12:
            return self.x + v * dt * math.cos(self.heading), self.y + v * dt * math.sin(self.heading), heading
        radius = v / w
        return (self.x + radius * (math.sin(heading) - math.sin(self.heading)),
                self.y - radius * (math.cos(heading) - math.cos(self.heading)), heading)

    def end(self) -> float:
        return self.t0 + self.duration_s


class VirtualBase(MobileBase):
    """A platform without hardware. ``duration_scale``: wall seconds a move or turn lasts per
    second of its length at its speed (0: it ends at once); ``watchdog_s``: a velocity not
    renewed within this stops, as the Labmate's does."""

    def __init__(self, limits: BaseLimits | None = None, default_speed_mm_s: float = 200.0,
                 default_turn_deg_s: float = 45.0, watchdog_s: float = 0.5, duration_scale: float = 0.0) -> None:
        super().__init__(limits)
        for name, value in (("default_speed_mm_s", default_speed_mm_s), ("default_turn_deg_s", default_turn_deg_s),
                            ("watchdog_s", watchdog_s)):
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{DEVICE}: {name} must be > 0, got {value!r}")
        if not (math.isfinite(duration_scale) and duration_scale >= 0):
            raise ValueError(f"{DEVICE}: duration_scale must be >= 0, got {duration_scale!r}")
        self.default_speed_mm_s = float(default_speed_mm_s)
        self.default_turn_deg_s = float(default_turn_deg_s)
        self.watchdog_s = float(watchdog_s)
        self.duration_scale = float(duration_scale)
        self._opened = time.monotonic()
        self._cond = threading.Condition()
        self._segment = _Segment(0.0, 0.0, 0.0, self._opened, 0.0, 0.0, 0.0)
        self._faults: set[str] = set()
        self._watchdog_tripped = False
        self._closed = False
        self._commands = 0

    # -- fault injection (what a bumper switch or an e-stop button does to the hardware) ------
    def fault_stop(self, fault: str) -> None:
        """Stop where the platform is now and latch ``fault`` (``bumper``, ``estop`` ...) until
        ``clear_faults``; a motion waiting for its end raises :class:`drivers.DeviceError`."""
        with self._cond:
            self._faults.add(fault)
            self._freeze(time.monotonic())
            self._cond.notify_all()

    # -- MobileBase hooks ---------------------------------------------------------------------
    def _move(self, distance_mm: float, speed_mm_s: float | None, wait: bool) -> None:
        speed = self.default_speed_mm_s if speed_mm_s is None else abs(float(speed_mm_s))
        self._run(math.copysign(speed, distance_mm) if speed else 0.0, 0.0,
                  abs(distance_mm) / speed if speed else 0.0, wait)

    def _turn(self, angle_deg: float, speed_deg_s: float | None, wait: bool) -> None:
        rate = math.radians(self.default_turn_deg_s if speed_deg_s is None else abs(float(speed_deg_s)))
        self._run(0.0, math.copysign(rate, angle_deg) if rate else 0.0,
                  abs(math.radians(angle_deg)) / rate if rate else 0.0, wait)

    def _set_velocity(self, linear_mm_s: float, angular_deg_s: float) -> None:
        with self._cond:
            self._usable()
            now = time.monotonic()
            if not (linear_mm_s or angular_deg_s):
                self._freeze(now)
                return
            self._refuse_latched()
            x, y, heading = self._segment.pose_at(now)
            self._begin(_Segment(x, y, heading, now, float(linear_mm_s), math.radians(angular_deg_s), self.watchdog_s,
                                 velocity=True))

    def _stop(self) -> None:
        with self._cond:
            self._usable()
            self._freeze(time.monotonic())
            self._cond.notify_all()

    def _read_odometry(self) -> Odometry:
        with self._cond:
            self._usable()
            now = time.monotonic()
            x, y, heading = self._segment.pose_at(now)
            return Odometry(x, y, heading, now - self._opened)

    def _read_status(self) -> BaseStatus:
        with self._cond:
            self._usable()
            now = time.monotonic()
            self._note_watchdog(now)
            faults = tuple(sorted(self._faults | ({"watchdog"} if self._watchdog_tripped else set())))
            return BaseStatus(moving=now < self._segment.end(), faults=faults, battery_v=BATTERY_V,
                              watchdog_tripped=self._watchdog_tripped)

    def _clear_faults(self) -> None:
        with self._cond:
            self._usable()
            self._faults.clear()
            self._watchdog_tripped = False

    def link_stats(self) -> LinkStats:
        return LinkStats(frames_sent=self._commands, frames_received=self._commands)

    def close(self) -> None:
        with self._cond:
            if not self._closed:
                self._freeze(time.monotonic())
                self._closed = True
                self._cond.notify_all()

    # -- the model ------------------------------------------------------------------------------
    def _run(self, linear_mm_s: float, angular_rad_s: float, length_s: float, wait: bool) -> None:
        """A move or turn at these rates for ``length_s`` robot seconds, lasting ``length_s *
        duration_scale`` wall seconds (ending at once for 0)."""
        with self._cond:
            self._usable()
            self._refuse_latched()
            now = time.monotonic()
            x, y, heading = self._segment.pose_at(now)
            if self.duration_scale == 0.0:
                x, y, heading = _Segment(x, y, heading, 0.0, linear_mm_s, angular_rad_s, length_s).pose_at(length_s)
                segment = _Segment(x, y, heading, now, 0.0, 0.0, 0.0)
            else:
                scale = self.duration_scale
                segment = _Segment(x, y, heading, now, linear_mm_s / scale, angular_rad_s / scale, length_s * scale)
            self._begin(segment)
            if not wait:
                return
            while self._segment is segment and time.monotonic() < segment.end() and not self._closed:
                self._cond.wait(max(0.001, segment.end() - time.monotonic()))
            if self._faults:
                faults = tuple(sorted(self._faults))
                raise DeviceError(DEVICE, FAULT_ACTIVE, f"motion ended by a fault (latched: {', '.join(faults)})",
                                  faults=faults)

    def _begin(self, segment: _Segment) -> None:
        self._commands += 1
        self._watchdog_tripped = False
        self._segment = segment
        self._cond.notify_all()

    def _freeze(self, now: float) -> None:
        self._note_watchdog(now)
        x, y, heading = self._segment.pose_at(now)
        self._segment = _Segment(x, y, heading, now, 0.0, 0.0, 0.0)

    def _note_watchdog(self, now: float) -> None:
        if self._segment.velocity and now >= self._segment.end():
            self._watchdog_tripped = True

    def _refuse_latched(self) -> None:
        if self._faults:
            faults = tuple(sorted(self._faults))
            raise DeviceError(DEVICE, FAULT_ACTIVE, f"a latched fault blocks motion (latched: {', '.join(faults)})",
                              faults=faults)

    def _usable(self) -> None:
        if self._closed:
            raise Disconnected(f"{DEVICE}: closed")


__all__ = ["VirtualBase"]
