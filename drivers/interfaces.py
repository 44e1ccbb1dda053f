"""One abstract interface per device kind: mobile base, arm, frame grabber, stereo pair.

Each public method validates its arguments, then calls a private backend hook
(``_move``, ``_read_odometry`` ...) that a concrete driver implements, in the
style of python-can's ``BusABC``: limits are checked here, once, for every
backend, so an out-of-limit command never reaches any wire. The same goes for a
protective stop: ``inhibit(reason)`` latches, and every motion command raises
``MotionInhibited`` before the wire until ``release()`` (stop, halt and reads
still work).
"""

from __future__ import annotations

import abc
import contextlib
import math
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any, Self

import numpy as np

from drivers import LimitViolation, MotionInhibited

JOINT_NAMES = ("waist", "shoulder", "elbow", "wrist_pitch", "wrist_roll")


@dataclass(frozen=True)
class LinkStats:
    """Counters of one serial link, kept by its driver."""

    frames_sent: int = 0
    frames_received: int = 0
    retransmits: int = 0
    crc_errors: int = 0
    timeouts: int = 0
    echo_errors: int = 0
    duplicates: int = 0
    reconnects: int = 0
    rtt_last_s: float = 0.0
    rtt_mean_s: float = 0.0
    rtt_max_s: float = 0.0
    # The line as the driver measures it (drivers.line_quality): the fraction of its recent
    # trials (Labmate: attempts of an exchange; CRS: typed characters' echoes) that crossed
    # intact, and the most attempts one exchange or typed line has needed.
    quality: float = 1.0
    most_attempts: int = 0


@dataclass(frozen=True)
class Odometry:
    """Platform pose from its wheel encoders: millimetres, radians (CCW positive), device seconds."""

    x_mm: float
    y_mm: float
    heading_rad: float
    timestamp_s: float


@dataclass(frozen=True)
class BaseStatus:
    moving: bool
    faults: tuple[str, ...]
    battery_v: float
    watchdog_tripped: bool = False


@dataclass(frozen=True)
class BaseLimits:
    max_linear_mm_s: float = 500.0
    max_angular_deg_s: float = 90.0
    max_distance_mm: float = 5000.0
    max_turn_deg: float = 360.0


@dataclass(frozen=True)
class ArmStatus:
    last_error: int
    speed_pct: int
    homed: bool
    done: tuple[bool, ...]
    limp: tuple[bool, ...]


@dataclass(frozen=True)
class JointLimits:
    """Per-joint (min, max) in degrees, joints 1..5 in RAPL-II order."""

    bounds_deg: tuple[tuple[float, float], ...] = (
        (-175.0, 175.0),
        (-90.0, 110.0),
        (-125.0, 125.0),
        (-110.0, 110.0),
        (-180.0, 180.0),
    )
    gripper_mm: tuple[float, float] = (0.0, 75.0)

    def check(self, joints_deg: Sequence[float]) -> None:
        if len(joints_deg) != len(self.bounds_deg):
            raise LimitViolation(f"expected {len(self.bounds_deg)} joint angles, got {len(joints_deg)}")
        for index, (angle, (low, high)) in enumerate(zip(joints_deg, self.bounds_deg)):
            if not math.isfinite(angle) or not low <= angle <= high:
                raise LimitViolation(
                    f"joint {index + 1} ({JOINT_NAMES[index]}) {angle!r} deg outside [{low}, {high}]"
                )


@dataclass(frozen=True)
class Frame:
    """One image (H x W x 3, BGR uint8) and the host monotonic time it was exposed
    (``capture_time``: the camera's own timestamp where it gives one, see ``drivers.camera``)."""

    image: np.ndarray
    capture_time: float
    sequence: int


@dataclass(frozen=True)
class StereoFrame:
    left: Frame
    right: Frame

    @property
    def skew_s(self) -> float:
        return abs(self.left.capture_time - self.right.capture_time)


class _MotionClock:
    """When a device's last motion ended, as the host saw it (``time.monotonic()``).

    ``ended`` is stamped when the driver has received the completion (the arm's
    prompt, the platform's "not moving" status) or the command failed; a motion
    started without waiting for it stays open until then.
    """

    def __init__(self) -> None:
        self.started = -math.inf
        self.ended = -math.inf

    def start(self) -> None:
        self.started = time.monotonic()

    def end(self) -> None:
        self.ended = time.monotonic()

    def settled_since(self) -> float:
        """The host time the last motion ended; now while one may still be going on."""
        return self.ended if self.ended >= self.started else time.monotonic()

    @contextlib.contextmanager
    def waited(self) -> Iterator[None]:
        self.start()
        try:
            yield
        finally:
            self.end()


def _motion_clock(device: object) -> _MotionClock:
    # Created on first use, so a subclass that skips the base __init__ still has one.
    clock = device.__dict__.get("_motion_clock")
    if clock is None:
        clock = device.__dict__["_motion_clock"] = _MotionClock()
    return clock


class MobileBase(abc.ABC):
    """A differential-drive platform."""

    def __init__(self, limits: BaseLimits | None = None) -> None:
        self.limits = limits or BaseLimits()
        self.inhibited: str | None = None  # why motion is held (protective stop), or None

    @property
    def _motion_times(self) -> _MotionClock:
        return _motion_clock(self)

    def settled_since(self) -> float:
        """Host ``time.monotonic()`` at which the driver received the end of the last motion
        (now while a motion started without waiting may still be going on): a camera frame
        exposed after it shows the platform where it stopped."""
        return self._motion_times.settled_since()

    def inhibit(self, reason: str) -> None:
        """Refuse every motion command from now on, until ``release()``."""
        self.inhibited = reason

    def release(self) -> None:
        self.inhibited = None

    def move(self, distance_mm: float, speed_mm_s: float | None = None, wait: bool = True) -> None:
        """Drive straight ``distance_mm`` (negative is backwards)."""
        _check_held("platform", self.inhibited)
        _check_magnitude("distance", distance_mm, self.limits.max_distance_mm, "mm")
        if speed_mm_s is not None:
            _check_magnitude("speed", speed_mm_s, self.limits.max_linear_mm_s, "mm/s")
        self._timed(wait, lambda: self._move(distance_mm, speed_mm_s, wait))

    def turn(self, angle_deg: float, speed_deg_s: float | None = None, wait: bool = True) -> None:
        """Turn in place by ``angle_deg`` (counter-clockwise positive)."""
        _check_held("platform", self.inhibited)
        _check_magnitude("turn angle", angle_deg, self.limits.max_turn_deg, "deg")
        if speed_deg_s is not None:
            _check_magnitude("turn speed", speed_deg_s, self.limits.max_angular_deg_s, "deg/s")
        self._timed(wait, lambda: self._turn(angle_deg, speed_deg_s, wait))

    def set_velocity(self, linear_mm_s: float, angular_deg_s: float) -> None:
        if linear_mm_s or angular_deg_s:  # a zero velocity stops: allowed while held
            _check_held("platform", self.inhibited)
        _check_magnitude("linear velocity", linear_mm_s, self.limits.max_linear_mm_s, "mm/s")
        _check_magnitude("angular velocity", angular_deg_s, self.limits.max_angular_deg_s, "deg/s")
        self._motion_times.start()  # a zero velocity stops, and the platform is still until a status says so
        self._set_velocity(linear_mm_s, angular_deg_s)

    def stop(self) -> None:
        self._motion_times.start()  # the platform may coast until a status says it is still
        self._stop()

    def clear_faults(self) -> None:
        """Clear the device's latched faults (a bumper stop ...); one whose cause persists
        latches again. Not a motion: allowed while held."""
        self._clear_faults()

    def odometry(self) -> Odometry:
        return self._read_odometry()

    def status(self) -> BaseStatus:
        status = self._read_status()
        if not status.moving and self._motion_times.ended < self._motion_times.started:
            self._motion_times.end()
        return status

    def _timed(self, wait: bool, command: Callable[[], None]) -> None:
        if wait:
            with self._motion_times.waited():
                command()
        else:
            self._motion_times.start()
            command()

    @abc.abstractmethod
    def _move(self, distance_mm: float, speed_mm_s: float | None, wait: bool) -> None: ...

    @abc.abstractmethod
    def _turn(self, angle_deg: float, speed_deg_s: float | None, wait: bool) -> None: ...

    @abc.abstractmethod
    def _set_velocity(self, linear_mm_s: float, angular_deg_s: float) -> None: ...

    @abc.abstractmethod
    def _stop(self) -> None: ...

    @abc.abstractmethod
    def _read_odometry(self) -> Odometry: ...

    @abc.abstractmethod
    def _read_status(self) -> BaseStatus: ...

    @abc.abstractmethod
    def _clear_faults(self) -> None: ...

    @abc.abstractmethod
    def link_stats(self) -> LinkStats: ...

    @abc.abstractmethod
    def close(self) -> None: ...

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class Arm(abc.ABC):
    """A five-joint arm with a parallel gripper; angles in degrees, RAPL-II joint order."""

    def __init__(self, limits: JointLimits | None = None) -> None:
        self.limits = limits or JointLimits()
        self.gripper_command_mm: float | None = None  # the last opening commanded, None until one is
        self.inhibited: str | None = None  # why motion is held (protective stop), or None

    @property
    def _motion_times(self) -> _MotionClock:
        return _motion_clock(self)

    def settled_since(self) -> float:
        """Host ``time.monotonic()`` at which the driver received the last motion's completion
        (the controller's prompt; the gripper's too): a camera frame exposed after it shows
        the arm where it stopped."""
        return self._motion_times.settled_since()

    def inhibit(self, reason: str) -> None:
        """Refuse every motion command (the gripper's too) from now on, until ``release()``."""
        self.inhibited = reason

    def release(self) -> None:
        self.inhibited = None

    def known_posture(self) -> list[float] | None:
        """The commanded posture as the driver last knew it, without a round trip to the arm
        (None when it does not know: after a halt, before the first command or read)."""
        return None

    def known_faults(self) -> tuple[str, ...]:
        """The latched faults (``collision``) the driver knows of, without a round trip; ()
        when none (or the driver does not track them)."""
        return ()

    def move_to(self, joints_deg: Sequence[float]) -> None:
        """Absolute move of all joints; returns once motion has stopped."""
        _check_held("arm", self.inhibited)
        target = [float(a) for a in joints_deg]
        self.limits.check(target)
        with self._motion_times.waited():
            self._move_absolute(target)

    def move_by(self, deltas_deg: Sequence[float]) -> None:
        """Incremental move of all joints; the resulting posture is checked against the limits."""
        _check_held("arm", self.inhibited)
        deltas = [float(a) for a in deltas_deg]
        current = self.commanded()
        if len(deltas) != len(current):
            raise LimitViolation(f"expected {len(current)} joint increments, got {len(deltas)}")
        self.limits.check([c + d for c, d in zip(current, deltas)])
        with self._motion_times.waited():
            self._move_incremental(deltas)

    def move_joint(self, joint: int, delta_deg: float) -> None:
        """Relative move of one joint (1..5)."""
        _check_held("arm", self.inhibited)
        if not 1 <= joint <= len(self.limits.bounds_deg):
            raise LimitViolation(f"joint number {joint} outside 1..{len(self.limits.bounds_deg)}")
        target = self.commanded()
        target[joint - 1] += float(delta_deg)
        self.limits.check(target)
        with self._motion_times.waited():
            self._move_joint(joint, float(delta_deg))

    def grip(self, width_mm: float) -> None:
        _check_held("arm", self.inhibited)
        low, high = self.limits.gripper_mm
        if not math.isfinite(width_mm) or not low <= width_mm <= high:
            raise LimitViolation(f"gripper width {width_mm!r} mm outside [{low}, {high}]")
        with self._motion_times.waited():
            self._grip(float(width_mm))
        self.gripper_command_mm = float(width_mm)

    def set_speed(self, percent: int) -> None:
        if not isinstance(percent, int) or not 1 <= percent <= 100:
            raise LimitViolation(f"speed {percent!r} % outside 1..100")
        self._set_speed(percent)

    def commanded(self) -> list[float]:
        """Commanded joint angles (RAPL-II ``W0``)."""
        return self._read_commanded()

    def actual(self) -> list[float]:
        """Actual joint angles from the encoders (RAPL-II ``W2``)."""
        return self._read_actual()

    def open_gripper(self) -> None:
        _check_held("arm", self.inhibited)
        with self._motion_times.waited():
            self._open()
        self.gripper_command_mm = self.limits.gripper_mm[1]

    def close_gripper(self) -> None:
        _check_held("arm", self.inhibited)
        with self._motion_times.waited():
            self._close()
        self.gripper_command_mm = self.limits.gripper_mm[0]

    def ready(self) -> None:
        _check_held("arm", self.inhibited)
        with self._motion_times.waited():
            self._ready()

    def halt(self) -> None:
        """Stop all motion now; safe to call from another thread while a move is in progress."""
        try:
            self._halt()
        finally:
            self._motion_times.end()

    def status(self) -> ArmStatus:
        return self._read_status()

    def clear_faults(self) -> None:
        """Acknowledge a latched fault (a collision stop: ``drivers.ArmCollision``) so the arm
        takes motion again. Not a motion itself: allowed while held; harmless without a fault."""
        self._clear_faults()

    @abc.abstractmethod
    def _move_absolute(self, joints_deg: list[float]) -> None: ...

    @abc.abstractmethod
    def _move_incremental(self, deltas_deg: list[float]) -> None: ...

    @abc.abstractmethod
    def _move_joint(self, joint: int, delta_deg: float) -> None: ...

    @abc.abstractmethod
    def _grip(self, width_mm: float) -> None: ...

    @abc.abstractmethod
    def _set_speed(self, percent: int) -> None: ...

    @abc.abstractmethod
    def _read_commanded(self) -> list[float]: ...

    @abc.abstractmethod
    def _read_actual(self) -> list[float]: ...

    @abc.abstractmethod
    def _open(self) -> None: ...

    @abc.abstractmethod
    def _close(self) -> None: ...

    @abc.abstractmethod
    def _ready(self) -> None: ...

    @abc.abstractmethod
    def _halt(self) -> None: ...

    @abc.abstractmethod
    def _read_status(self) -> ArmStatus: ...

    @abc.abstractmethod
    def _clear_faults(self) -> None: ...

    @abc.abstractmethod
    def link_stats(self) -> LinkStats: ...

    @abc.abstractmethod
    def close(self) -> None: ...

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class FrameGrabber(abc.ABC):
    """One camera. A background reader keeps only the newest frame."""

    @abc.abstractmethod
    def grab(self, after: float | None = None, timeout: float = 2.0) -> Frame:
        """The newest frame, or, with ``after``, the first frame captured after that host time."""

    def check_current(self, frame: Frame) -> None:
        """Raise a :class:`drivers.DriverError` if ``frame``, handed out by a plain ``grab()``
        earlier, would no longer be handed out as current now (its camera has since stalled,
        or the frame has grown older than the freshness limit). A grabber without such a
        limit accepts every frame."""

    def fresh_for(self, frame: Frame) -> float:
        """Seconds until ``frame`` stops being current (0: it is not); without a limit, for ever."""
        return math.inf

    def stats(self) -> dict[str, Any]:
        """The grabber's counters; ``link`` ("up", "stalled", "down") where it tracks one."""
        return {}

    @property
    @abc.abstractmethod
    def size(self) -> tuple[int, int]:
        """(width, height) as read back from the device."""

    @abc.abstractmethod
    def close(self) -> None: ...


class StereoPair(abc.ABC):
    @abc.abstractmethod
    def grab(self, after: float | None = None, timeout: float = 2.0) -> StereoFrame: ...

    def check_current(self, pair: StereoFrame) -> None:
        """Raise a :class:`drivers.DriverError` naming the camera if either frame of ``pair``
        (from a plain ``grab()``) is no longer current (see :meth:`FrameGrabber.check_current`)."""

    def stats(self) -> dict[str, Any]:
        """Each camera's counters by side (``{"left": {...}, "right": {...}}``), where it has any."""
        return {}

    @abc.abstractmethod
    def close(self) -> None: ...


def _check_held(device: str, reason: str | None) -> None:
    if reason is not None:
        raise MotionInhibited(f"{device}: motion refused, held by {reason} (reset to release)")


def _check_magnitude(what: str, value: float, limit: float, unit: str) -> None:
    if not math.isfinite(value) or abs(value) > limit:
        raise LimitViolation(f"{what} {value!r} {unit} exceeds the configured limit of {limit} {unit}")


__all__ = [
    "JOINT_NAMES",
    "Arm",
    "ArmStatus",
    "BaseLimits",
    "BaseStatus",
    "Frame",
    "FrameGrabber",
    "JointLimits",
    "LinkStats",
    "MobileBase",
    "Odometry",
    "StereoFrame",
    "StereoPair",
]
