"""The daemon's devices under supervision: opening the platform, the arm and the stereo
cameras from their configuration sections through the backend registry (``drivers.registry``:
the section's ``interface`` picks the driver, a virtual one included), retrying with
exponential backoff until each answers; two
supervisor threads, one per serial line (the platform's, with the cameras; the arm's), so
that an exchange stuck on one line never delays the other's: they keep the platform's
odometry and status and the arm's encoder joints fresh (the serial round trips happen
here, never on the control loop), notice a device that stops answering, stop the other one
(the robot never moves half-controlled), report it down with the reason and the next
retry, and bring it back by probing with backoff — the drivers reopen their port on the
next call. The arm's encoders are read only between jobs: at 9600 baud a W2 read takes
~0.1 s of the line a job needs. During a job that leaves the arm alone (a platform move),
a short STATUS probe whenever its line has been quiet for ``ARM_QUIET_S`` finds an arm
unplugged within a second, not at the job's end.
"""

from __future__ import annotations

import concurrent.futures
import functools
import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from drivers import DeviceError, DriverError, LimitViolation, registry
from drivers.interfaces import Arm, BaseStatus, MobileBase, Odometry, StereoPair
from noviced import config as configuration

log = logging.getLogger(__name__)

BACKOFF_FIRST_S = 0.5
BACKOFF_MAX_S = 30.0
STATUS_EVERY_S = 1.0  # the platform's status (faults, battery) between odometry reads
ARM_ACTUAL_EVERY_S = 1.0  # the arm's encoders, between jobs
ARM_QUIET_S = 0.5  # during a job, the arm's line this long without a prompt or a motion: probe it
ARM_TICK_S = 0.1  # the arm's supervisor looks this often


def backoff_s(failures: int, first_s: float = BACKOFF_FIRST_S, max_s: float = BACKOFF_MAX_S) -> float:
    """The wait before retry number ``failures`` (1, 2, ...): doubling from ``first_s`` up to ``max_s``."""
    return min(max_s, first_s * 2.0 ** max(0, failures - 1))


def answered(exc: DriverError) -> bool:
    """Whether a failed call still heard from the device: an error reply (a bumper fault,
    a RAPL-II error) or a refusal before the wire is not a lost device."""
    return isinstance(exc, (DeviceError, LimitViolation))


@dataclass
class DeviceState:
    """One device's health as the daemon sees it."""

    name: str
    up: bool = False
    error: str | None = "not opened yet"
    since: float = field(default_factory=time.time)  # wall time of the last change
    failures: int = 0  # consecutive failed attempts
    next_retry: float = 0.0  # monotonic time of the next attempt while down

    def went_up(self) -> bool:
        """Mark it answering; True if it was not."""
        changed = not self.up
        self.up, self.error, self.failures = True, None, 0
        if changed:
            self.since = time.time()
        return changed

    def went_down(self, error: str) -> None:
        """One more failed attempt: down, with the next retry on the backoff."""
        if self.up:
            self.since = time.time()
        self.up, self.error = False, error
        self.failures += 1
        self.next_retry = time.monotonic() + backoff_s(self.failures)

    def as_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {"state": "up" if self.up else "down", "since": self.since}
        if not self.up:
            out.update(error=self.error, failures=self.failures,
                       retry_in_s=max(0.0, self.next_retry - time.monotonic()))
        return out


class Devices:
    """The three devices, opened and supervised. ``base``, ``arm`` and ``cameras`` are the
    drivers (one object each for the daemon's life; a lost device is reopened inside it)."""

    def __init__(self, cfg: configuration.Config) -> None:
        self.cfg = cfg
        self.base: MobileBase | None = None
        self.arm: Arm | None = None
        self.cameras: StereoPair | None = None
        self.states = {name: DeviceState(name) for name in ("base", "arm", "cameras")}
        self.odometry: Odometry | None = None
        self.odometry_time: float | None = None
        self.base_status: BaseStatus | None = None
        self.arm_actual_deg: list[float] | None = None
        self.arm_actual_time: float | None = None
        self._holds: list[str] = []  # why both devices' motion is held (``hold``), oldest first
        # Held while the cameras are reported down and while the vision feed publishes (``VisionFeed.guard``).
        self.camera_report_lock = threading.Lock()
        self._lock = threading.Lock()
        self._wake = threading.Event()
        self._threads: list[threading.Thread] = []
        self._stop_pool: concurrent.futures.ThreadPoolExecutor | None = None  # started with the supervisor
        self._closed = threading.Event()
        self.losses = 0  # devices that went down, ever (a job that saw this change lost one)

    # -- opening ----------------------------------------------------------------------------
    def open(self, stop: threading.Event, say: Callable[[str], None] = lambda _: None) -> bool:
        """Open every device, retrying each with backoff until all answer; False if ``stop``
        is set first. ``say`` gets, at least once a second while waiting, a line naming what
        is awaited and why (for STATUS=)."""
        openers: dict[str, Callable[[], Any]] = {
            "base": self._open_base, "arm": self._open_arm, "cameras": self._open_cameras}
        while not stop.is_set():
            waiting = []
            for name, opener in openers.items():
                state = self.states[name]
                if state.up or time.monotonic() < state.next_retry:
                    if not state.up:
                        waiting.append(name)
                    continue
                try:
                    opener()
                    state.went_up()
                    log.info("%s answers", name)
                except DriverError as exc:
                    state.went_down(str(exc))
                    waiting.append(name)
                    log.warning("%s did not answer (retry in %.1f s): %s", name,
                                state.next_retry - time.monotonic(), exc)
            if not waiting:
                return True
            say("waiting for " + "; ".join(f"{n}: {self.states[n].error}" for n in waiting))
            soonest = min(self.states[n].next_retry for n in waiting)
            # At least once a second, so ``say`` can keep a watchdog fed while the wait lasts.
            stop.wait(min(1.0, max(0.05, soonest - time.monotonic())))
        return False

    def _open_base(self) -> None:
        base = registry.open_base(self.cfg.devices.base)
        self.base = self._prepared(base, base.stop)

    def _open_arm(self) -> None:
        arm = registry.open_arm(self.cfg.devices.arm)
        self.arm = self._prepared(arm, arm.halt, lambda: arm.set_speed(self.cfg.devices.arm.speed_pct))

    def _prepared(self, device: Any, *steps: Callable[[], None]) -> Any:
        """A device just opened, after ``steps`` (stopping it first: whatever an earlier run,
        killed say, left moving), closed again if one fails; held if motion is held."""
        try:
            for step in steps:
                step()
        except BaseException:
            device.close()
            raise
        if self.held is not None:
            device.inhibit(self.held)
        return device

    @property
    def held(self) -> str | None:
        """Why motion is held, or None."""
        with self._lock:
            return "; ".join(self._holds) or None

    def hold(self, reason: str) -> None:
        """Latch a protective stop for ``reason``: every motion command to either device is
        refused before its wire (``MotionInhibited``) until each reason is released, across
        reconnections too."""
        with self._lock:
            if reason not in self._holds:
                self._holds.append(reason)
        self._apply_holds()

    def release(self, reason: str) -> None:
        with self._lock:
            if reason in self._holds:
                self._holds.remove(reason)
        self._apply_holds()

    def _apply_holds(self) -> None:
        held = self.held
        for device in (self.base, self.arm):
            if device is not None:
                if held is None:
                    device.release()
                else:
                    device.inhibit(held)

    def _open_cameras(self) -> None:
        self.cameras = registry.open_cameras(self.cfg.devices.cameras)

    def close(self) -> None:
        self._closed.set()
        self._wake.set()
        for thread in self._threads:
            thread.join(10.0)
        pool, self._stop_pool = self._stop_pool, None
        if pool is not None:
            pool.shutdown(wait=True)
        for device in (self.cameras, self.arm, self.base):
            if device is None:
                continue
            try:
                device.close()
            except Exception as exc:  # noqa: BLE001 - closing everything matters more
                log.warning("closing %s: %s", type(device).__name__, exc)

    # -- supervision --------------------------------------------------------------------------
    def start(self, idle: Callable[[], bool], period_s: float) -> None:
        """Start the supervisor threads; ``idle()`` says no job is running (the arm's encoders
        are read only then)."""
        self._threads = [
            threading.Thread(target=self._supervise, args=(period_s,), name="noviced-devices", daemon=True),
            threading.Thread(target=self._supervise_arm, args=(idle,), name="noviced-arm-watch", daemon=True)]
        for thread in self._threads:
            thread.start()
        self._stop_pool = concurrent.futures.ThreadPoolExecutor(max_workers=2, thread_name_prefix="noviced-stop")
        self._stop_pool.submit(lambda: None).result()  # its first thread started now, not at an e-stop

    def check_soon(self) -> None:
        """Probe now (a job just failed on a device: find out which, and whether it is back)."""
        with self._lock:
            for state in self.states.values():
                if not state.up:
                    state.next_retry = 0.0
        self._wake.set()

    def down(self) -> list[str]:
        with self._lock:
            return [name for name, state in self.states.items() if not state.up]

    def as_dict(self) -> dict[str, Any]:
        with self._lock:
            return {name: state.as_dict() for name, state in self.states.items()}

    def _supervise(self, period_s: float) -> None:
        status_due = 0.0
        while not self._closed.is_set():
            now = time.monotonic()
            self._probe("base", self._read_base_odometry)
            if now >= status_due:
                status_due = now + STATUS_EVERY_S
                self._probe("base", self._read_base_status)
            self._watch_cameras()
            self._wake.wait(period_s)
            self._wake.clear()

    def _supervise_arm(self, idle: Callable[[], bool]) -> None:
        actual_due = 0.0
        was_idle = False
        prompts, heard = -1, time.monotonic()  # the line's prompt count, and when it last grew
        while not self._closed.is_set():
            now = time.monotonic()
            is_idle = idle()
            if not self.states["arm"].up or (is_idle and (now >= actual_due or not was_idle)):
                # Right after a job, then every second while idle; a down arm on its backoff.
                actual_due = now + ARM_ACTUAL_EVERY_S
                self._probe("arm", self._read_arm_actual)
            elif not is_idle and self.arm is not None:
                count = self.arm.link_stats().frames_received
                if count != prompts:
                    prompts, heard = count, now
                # A motion under way has no prompt until it ends: its own wait watches the line.
                elif now - max(heard, self.arm.settled_since()) >= ARM_QUIET_S:
                    self._probe("arm", self._read_arm_status)
                    heard = time.monotonic()
            was_idle = is_idle
            self._closed.wait(ARM_TICK_S)

    def _due(self, name: str) -> bool:
        state = self.states[name]
        return state.up or time.monotonic() >= state.next_retry

    def _probe(self, name: str, read: Callable[[], None]) -> None:
        if not self._due(name):
            return
        try:
            read()
        except DriverError as exc:
            if answered(exc):
                self._mark_up(name)
            else:
                self._mark_down(name, str(exc))
            return
        self._mark_up(name)

    def _read_base_odometry(self) -> None:
        assert self.base is not None
        odometry = self.base.odometry()
        self.odometry, self.odometry_time = odometry, time.time()

    def _read_base_status(self) -> None:
        assert self.base is not None
        self.base_status = self.base.status()

    def _read_arm_actual(self) -> None:
        assert self.arm is not None
        actual = self.arm.actual()
        self.arm_actual_deg, self.arm_actual_time = actual, time.time()

    def _read_arm_status(self) -> None:
        assert self.arm is not None
        self.arm.status()

    def _watch_cameras(self) -> None:
        if self.cameras is None:
            return
        # Under the vision feed's publishing lock: once the cameras read as down here, the feed's
        # last check of a pair it is about to publish sees the same stalled link, so nothing
        # grabbed before the stall is published after it is reported.
        with self.camera_report_lock:
            links = {side: stats.get("link") for side, stats in self.cameras.stats().items()}
            bad = {side: link for side, link in links.items() if link != "up"}
            if bad:
                self._mark_down("cameras", ", ".join(f"{side} camera link {link}" for side, link in bad.items()),
                                stop_others=False)
        if not bad:
            self._mark_up("cameras")

    def _mark_up(self, name: str) -> None:
        with self._lock:
            if self.states[name].up:
                return
        # Back: its hold goes before it reads as up, so no one sees it up with the other device
        # still held for it (test_a_lost_base_halts_the_arm saw that, 1 make test in 4).
        self.release(_lost(name))
        with self._lock:
            changed = self.states[name].went_up()
        if changed:
            log.warning("%s is back", name)

    def _mark_down(self, name: str, error: str, stop_others: bool = True) -> None:
        with self._lock:
            state = self.states[name]
            first = state.up
            if first:
                self.losses += 1
            if state.up or time.monotonic() >= state.next_retry:
                state.went_down(error)
            retry = state.next_retry - time.monotonic()
        if not first:
            return
        log.error("%s is down (retrying with backoff, next in %.1f s): %s", name, retry, error)
        if stop_others:
            # The job that was using it must not go on moving the other device either.
            self.hold(_lost(name))
            self.stop_all(except_=name)

    def stop_all(self, except_: str | None = None) -> list[str]:
        """Stop the platform and halt the arm at once, each on its own line (best effort);
        the errors, one line each."""
        errors: list[str] = []
        stops = [(name, stop) for name, stop in (("base", self.base.stop if self.base else None),
                                                 ("arm", self.arm.halt if self.arm else None))
                 if name != except_ and stop is not None]

        def run(name: str, stop: Callable[[], None]) -> None:
            try:
                stop()
            except DriverError as exc:
                errors.append(f"{name}: {exc}")

        waits = [self._beside(name, functools.partial(run, name, stop)) for name, stop in stops[1:]]
        if stops:
            run(*stops[0])
        for wait in waits:
            wait()
        return errors

    def _beside(self, name: str, work: Callable[[], None]) -> Callable[[], object]:
        """Run ``work`` on another thread; the call that waits for it. A started supervisor
        keeps a thread ready: starting one waits for it to run (measured under a junk flood:
        p90 3.1 ms, at most 8 ms), and the platform's STOP frame would wait with it."""
        pool = self._stop_pool
        if pool is not None:
            try:
                return pool.submit(work).result
            except RuntimeError:  # close() shut it down meanwhile
                pass
        thread = threading.Thread(target=work, name=f"noviced-stop-{name}")
        thread.start()
        return thread.join


def _lost(name: str) -> str:
    """The hold a lost device puts on motion."""
    return f"the {name} being down"
