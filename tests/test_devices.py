"""The daemon's device supervision (noviced.devices) with fake devices: a device that stops
answering is reported down with its error and the other one stopped, it is probed back on
an exponential backoff, and an error reply from a device that answered is not a lost device."""

from __future__ import annotations

import math
import threading
import time
from typing import Any

import pytest

from drivers import DeviceError, Disconnected
from drivers.interfaces import ArmStatus, BaseStatus, LinkStats, Odometry
from noviced import config as configuration
from noviced.devices import ARM_QUIET_S, BACKOFF_MAX_S, Devices, DeviceState, answered, backoff_s


class Holdable:
    """The drivers' protective-stop latch (drivers.interfaces), recorded."""

    inhibited: str | None = None

    def inhibit(self, reason: str) -> None:
        self.inhibited = reason

    def release(self) -> None:
        self.inhibited = None


class FakeBase(Holdable):
    def __init__(self) -> None:
        self.stops = 0
        self.lost = False

    def odometry(self) -> Odometry:
        if self.lost:
            raise Disconnected("labmate: line lost")
        return Odometry(1.0, 2.0, 0.0, 0.0)

    def status(self) -> BaseStatus:
        if self.lost:
            raise Disconnected("labmate: line lost")
        return BaseStatus(moving=False, faults=(), battery_v=24.0)

    def stop(self) -> None:
        self.stops += 1

    def close(self) -> None:
        pass


class FakeArm(Holdable):
    def __init__(self) -> None:
        self.halts = 0
        self.reads = 0
        self.status_probes = 0
        self.prompts = 0  # what a job's own exchanges with the arm add to its line's count
        self.failure: Exception | None = None

    def actual(self) -> list[float]:
        self.reads += 1
        if self.failure is not None:
            raise self.failure
        return [1.0, 90.0, 0.0, 0.0, 0.0]

    def status(self) -> ArmStatus:
        self.status_probes += 1
        if self.failure is not None:
            raise self.failure
        self.prompts += 1
        return ArmStatus(last_error=0, speed_pct=50, homed=True, done=(True,) * 5, limp=(False,) * 5)

    def link_stats(self) -> LinkStats:
        return LinkStats(frames_received=self.prompts)

    def settled_since(self) -> float:
        return -math.inf

    def halt(self) -> None:
        self.halts += 1

    def close(self) -> None:
        pass


class FakeCameras:
    def stats(self) -> dict[str, Any]:
        return {"left": {"link": "up"}, "right": {"link": "up"}}

    def close(self) -> None:
        pass


def _until(condition: Any, timeout_s: float = 5.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if condition():
            return True
        time.sleep(0.02)
    return False


@pytest.fixture
def supervised():
    devices = Devices(configuration.default())
    devices.base, devices.arm, devices.cameras = FakeBase(), FakeArm(), FakeCameras()  # type: ignore[assignment]
    for state in devices.states.values():
        state.went_up()
    idle = threading.Event()
    idle.set()
    devices.start(idle=idle.is_set, period_s=0.02)
    try:
        yield devices, idle
    finally:
        devices.close()


def test_backoff_doubles_up_to_its_cap():
    assert [backoff_s(n) for n in (1, 2, 3, 4)] == [0.5, 1.0, 2.0, 4.0]
    assert backoff_s(50) == BACKOFF_MAX_S


def test_a_device_state_counts_failures_and_clears_on_answer():
    state = DeviceState("arm")
    state.went_down("gone")
    state.went_down("still gone")
    shown = state.as_dict()
    assert shown["state"] == "down" and shown["failures"] == 2 and shown["error"] == "still gone"
    assert 0 < shown["retry_in_s"] <= backoff_s(2)
    assert state.went_up() is True and state.went_up() is False
    assert state.as_dict() == {"state": "up", "since": state.since}


def test_an_error_reply_is_not_a_lost_device():
    assert answered(DeviceError("labmate", 7, "bumper pressed"))
    assert not answered(Disconnected("gone"))


def test_a_lost_arm_stops_the_platform_and_comes_back_on_the_backoff(supervised):
    devices, _idle = supervised
    arm, base = devices.arm, devices.base
    assert _until(lambda: devices.arm_actual_deg == [1.0, 90.0, 0.0, 0.0, 0.0])
    assert devices.odometry is not None and devices.odometry.x_mm == 1.0
    arm.failure = Disconnected("crsplus: port gone")
    assert _until(lambda: devices.down() == ["arm"])
    assert devices.as_dict()["arm"]["error"] == "crsplus: port gone"
    assert _until(lambda: base.stops == 1) and arm.halts == 0
    reads = arm.reads
    time.sleep(1.2)  # backoff 0.5 s then 1 s: two probes at most, not one per 20 ms tick
    assert arm.reads - reads <= 2
    arm.failure = None
    devices.check_soon()
    assert _until(lambda: devices.down() == [])
    assert base.stops == 1  # a device coming back stops nothing


def test_an_arm_error_reply_keeps_it_up_and_encoders_are_read_only_between_jobs(supervised):
    devices, idle = supervised
    arm = devices.arm
    arm.failure = DeviceError("crsplus", 12, "JOINT LIMIT")
    time.sleep(0.3)
    assert devices.down() == []
    arm.failure = None
    idle.clear()  # a job runs: the line is the job's
    time.sleep(0.1)
    reads = arm.reads
    time.sleep(0.5)
    assert arm.reads == reads
    idle.set()
    assert _until(lambda: arm.reads > reads, 2.0)  # right after the job


def test_during_a_job_a_quiet_arm_line_is_probed_and_a_busy_one_left_alone(supervised):
    devices, idle = supervised
    arm = devices.arm
    idle.clear()
    time.sleep(2 * ARM_QUIET_S)
    assert arm.status_probes >= 1  # the job leaves the arm alone: a STATUS now and then
    stop = threading.Event()

    def job_using_the_arm() -> None:
        while not stop.wait(ARM_QUIET_S / 5):
            arm.prompts += 1

    user = threading.Thread(target=job_using_the_arm)
    user.start()
    try:
        time.sleep(0.2)
        probes = arm.status_probes
        time.sleep(3 * ARM_QUIET_S)
        assert arm.status_probes == probes  # its prompts say it answers: not one probe more
    finally:
        stop.set()
        user.join()
    idle.set()


def test_an_arm_lost_during_a_job_that_leaves_it_alone_is_noticed_and_stops_the_platform(supervised):
    devices, idle = supervised
    arm, base = devices.arm, devices.base
    idle.clear()  # a platform job runs: no encoder reads
    time.sleep(2 * ARM_QUIET_S)
    assert devices.down() == [] and arm.reads <= 1
    losses = devices.losses
    arm.failure = Disconnected("crsplus: port gone")
    assert _until(lambda: devices.down() == ["arm"], 4 * ARM_QUIET_S)
    assert devices.losses == losses + 1
    assert _until(lambda: base.stops == 1) and base.inhibited == "the arm being down"
    idle.set()


def test_a_lost_base_halts_the_arm(supervised):
    devices, _idle = supervised
    devices.base.lost = True
    assert _until(lambda: devices.down() == ["base"])
    assert _until(lambda: devices.arm.halts == 1)
    assert devices.arm.inhibited == "the base being down" == devices.held  # the job may not go on moving it
    devices.base.lost = False
    assert _until(lambda: devices.down() == [], timeout_s=10)
    assert devices.arm.inhibited is None and devices.held is None


def test_an_e_stop_starts_no_thread_and_the_arms_halt_runs_beside_the_platforms_stop(supervised, monkeypatch):
    """Starting a thread waits for it to run (under a junk flood, p90 3.1 ms and up to 8 ms
    measured), and the platform's STOP frame waited with it: the supervisor keeps one ready."""
    devices, _idle = supervised
    halted_on: list[threading.Thread] = []
    halted = threading.Event()

    def stop() -> None:  # returns only once the halt ran: the two run at once
        assert halted.wait(2.0), "the arm's halt waited for the platform's stop"

    def halt() -> None:
        halted_on.append(threading.current_thread())
        halted.set()

    monkeypatch.setattr(devices.base, "stop", stop)
    monkeypatch.setattr(devices.arm, "halt", halt)
    started: list[str] = []
    start = threading.Thread.start

    def recorded_start(thread: threading.Thread) -> None:
        started.append(thread.name)
        start(thread)

    running = set(threading.enumerate())
    monkeypatch.setattr(threading.Thread, "start", recorded_start)
    for _ in range(3):
        halted.clear()
        assert devices.stop_all() == []
    assert started == [], started
    assert len(set(halted_on)) == 1 and halted_on[0] in running, halted_on


def test_without_a_supervisor_an_e_stop_still_stops_both_devices():
    devices = Devices(configuration.default())
    devices.base, devices.arm = FakeBase(), FakeArm()  # type: ignore[assignment]
    try:
        assert devices.stop_all() == []
        assert (devices.base.stops, devices.arm.halts) == (1, 1)  # type: ignore[union-attr]
    finally:
        devices.close()
