"""The rig's simulation clock: robot time runs ``time_scale`` times faster than wall time,
except while the physics holds it back to catch up (``hold`` / ``release``)."""

from __future__ import annotations

import bisect
import threading
import time

# Segments of the clock's history kept for mapping old frame stamps (a hold starts one);
# beyond this the oldest are dropped and older times are mapped from the oldest kept.
MAX_SEGMENTS = 4096


class SimClock:
    """Robot (simulated) seconds since the rig started.

    Every device model reads time from here, so a time scale of 10 makes a
    2-second arm motion take 0.2 wall seconds while still reporting 2 s of
    robot time. The line rate of the serial emulators is not scaled: bytes on
    a wire take the time they take.

    A host too slow for the physics does not make the world skip: the physics holds the
    clock (``hold``) while it catches up and then lets it run on (``release``), so robot
    time runs slower than ``time_scale`` for a while (``held_wall_s`` says how much) and
    every device sees the same, consistent time. The clock's history is kept as segments
    (wall and robot time at each start of running), so ``to_monotonic`` and
    ``from_monotonic`` map times across holds.
    """

    def __init__(self, time_scale: float = 1.0) -> None:
        if not time_scale > 0:
            raise ValueError(f"time_scale must be > 0, got {time_scale!r}")
        self.time_scale = float(time_scale)
        self._wall_start = time.monotonic()
        self._lock = threading.Lock()
        self._seg_wall: list[float] = [self._wall_start]
        self._seg_robot: list[float] = [0.0]
        self._held: tuple[float, float] | None = None  # (wall, robot) when the hold began
        self.holds = 0
        self.held_wall_s = 0.0

    def now(self) -> float:
        # Under the lock: a reading taken as a hold begins must not come out later than the
        # held time (robot time never runs backwards).
        with self._lock:
            held = self._held
            if held is not None:
                return held[1]
            return self._seg_robot[-1] + (time.monotonic() - self._seg_wall[-1]) * self.time_scale

    @property
    def held(self) -> bool:
        return self._held is not None

    def hold(self) -> None:
        """Stop robot time where it is until ``release`` (a no-op while held)."""
        with self._lock:
            if self._held is None:
                wall = time.monotonic()
                self._held = (wall, self._seg_robot[-1] + (wall - self._seg_wall[-1]) * self.time_scale)
                self.holds += 1

    def release(self) -> None:
        """Let robot time run on from where the hold stopped it (a no-op unless held)."""
        with self._lock:
            if self._held is None:
                return
            wall = time.monotonic()
            self.held_wall_s += wall - self._held[0]
            self._seg_wall.append(wall)
            self._seg_robot.append(self._held[1])
            self._held = None
            if len(self._seg_wall) > MAX_SEGMENTS:
                del self._seg_wall[: -MAX_SEGMENTS // 2]
                del self._seg_robot[: -MAX_SEGMENTS // 2]

    def sleep(self, sim_seconds: float) -> None:
        if sim_seconds > 0:
            time.sleep(sim_seconds / self.time_scale)

    def wait(self, event: threading.Event, sim_seconds: float) -> bool:
        """Wait on ``event`` for at most ``sim_seconds`` of robot time (at the nominal rate)."""
        return event.wait(max(0.0, sim_seconds) / self.time_scale)

    def to_wall(self, sim_seconds: float) -> float:
        return sim_seconds / self.time_scale

    def to_monotonic(self, robot_time: float) -> float:
        """The host ``time.monotonic()`` at which the clock reads (or read) ``robot_time``;
        a time still to come is mapped at the nominal rate. A time the clock was held at maps
        to the end of that hold (what was exposed then could not be seen before)."""
        with self._lock:
            i = max(0, bisect.bisect_right(self._seg_robot, robot_time) - 1)
            return self._seg_wall[i] + (robot_time - self._seg_robot[i]) / self.time_scale

    def from_monotonic(self, monotonic: float) -> float:
        """The robot time at host ``time.monotonic()`` reading ``monotonic``."""
        with self._lock:
            held = self._held
            if held is not None and monotonic >= held[0]:
                return held[1]
            i = max(0, bisect.bisect_right(self._seg_wall, monotonic) - 1)
            robot = self._seg_robot[i] + (monotonic - self._seg_wall[i]) * self.time_scale
            if i + 1 < len(self._seg_robot):
                robot = min(robot, self._seg_robot[i + 1])  # inside a hold that has ended
            return robot
