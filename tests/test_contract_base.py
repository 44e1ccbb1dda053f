"""The ``MobileBase`` contract, run over every platform backend the registry opens.

Each test gets a platform opened by ``drivers.open_base`` from a plain section: the
virtual backend (``interface = "virtual"``, its moves modelled over a short duration so a
stop can land mid-move), and the Labmate driver on the rig's emulator over a PTY
(``interface = "labmate"``; no PyBullet); with ``--robot=CONFIG``, also the platform that
configuration names (its limits narrowed to these; give it room: it drives up to ~1.5 m
ahead and turns). Only public behaviour is asserted, in the frame of the platform's pose at
the start of each test (a real platform's odometry runs on across tests): limits and
the protective stop refuse a command before any motion, odometry follows the motions,
``stop`` ends one, a latched fault blocks motion until ``clear_faults``. What each
backend does on its wire is its own HIL suite's business (tests/test_labmate_hil.py).
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
from conftest import ROBOT_BACKEND, contract_backends, on_hardware_skip, robot_section

import drivers
from drivers import DeviceError, LimitViolation, MotionInhibited
from drivers.interfaces import MobileBase

pytestmark = [pytest.mark.hil, pytest.mark.hardware_safe]

# Narrower than the defaults, so a refusal shows the section's limits were applied.
LIMITS = {"max_speed_mm_s": 300.0, "max_turn_speed_deg_s": 60.0, "max_move_mm": 2500.0, "max_turn_deg": 180.0,
          "speed_mm_s": 200.0, "turn_speed_deg_s": 45.0}
TIME_SCALE = 20.0  # the rig's robot seconds per wall second; the virtual model's durations match it
ODOMETRY_TOL_MM = 3.0
HEADING_TOL_RAD = math.radians(1.0)


@dataclass
class Platform:
    base: MobileBase
    fault_stop: Callable[[str], None] | None  # what a bumper switch does to the hardware (None: cannot inject)


def _virtual(tmp_path: Path) -> Iterator[Platform]:
    base = drivers.open_base({"interface": "virtual", "duration_scale": 1.0 / TIME_SCALE, **LIMITS})
    try:
        yield Platform(base, base.fault_stop)  # type: ignore[attr-defined]
    finally:
        base.close()


def _labmate_rig(tmp_path: Path) -> Iterator[Platform]:
    from simrig.clock import SimClock
    from simrig.labmate_emu import LabmateEmulator
    from simrig.models import BaseModel
    from simrig.pty_link import PtyLink

    link = PtyLink(str(tmp_path / "labmate"), 9600, seed=1)
    clock = SimClock(TIME_SCALE)
    model = BaseModel(clock, seed=1)
    emulator = LabmateEmulator(link, model, clock)
    emulator.start()
    try:
        base = drivers.open_base({"interface": "labmate", "port": link.link_path, **LIMITS})
        try:
            yield Platform(base, model.fault_stop)
        finally:
            base.close()
    finally:
        emulator.close()
        link.close()


def _robot(config: pytest.Config) -> Iterator[Platform]:
    base = drivers.open_base({**robot_section(config, "base"), **LIMITS})
    try:
        yield Platform(base, None)
    finally:
        try:
            base.stop()  # whatever a failed test left under way
        except drivers.DriverError:
            pass  # closed by the test itself
        base.close()


BACKENDS: dict[str, Callable[[Path], Iterator[Platform]]] = {"virtual": _virtual, "labmate-rig": _labmate_rig}


def pytest_generate_tests(metafunc: pytest.Metafunc) -> None:
    if "platform" in metafunc.fixturenames:
        metafunc.parametrize("platform", contract_backends(metafunc.config, BACKENDS), indirect=True)


@pytest.fixture
def platform(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[Platform]:
    if request.param == ROBOT_BACKEND:
        yield from _robot(request.config)
    else:
        yield from BACKENDS[request.param](tmp_path)


def until(condition: Callable[[], bool], timeout_s: float = 5.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if condition():
            return True
        time.sleep(0.01)
    return condition()


def pose(base: MobileBase) -> tuple[float, float, float]:
    odo = base.odometry()
    return odo.x_mm, odo.y_mm, odo.heading_rad


def moved(base: MobileBase, start: tuple[float, float, float]) -> tuple[float, float, float]:
    """Ahead, to the left (mm) and turned (rad) since ``start``, in the frame of its heading."""
    x, y, heading = pose(base)
    c, s = math.cos(start[2]), math.sin(start[2])
    dx, dy = x - start[0], y - start[1]
    return dx * c + dy * s, -dx * s + dy * c, heading - start[2]


def still(base: MobileBase, before: tuple[float, float, float]) -> None:
    x, y, heading = pose(base)
    assert abs(x - before[0]) < 0.5 and abs(y - before[1]) < 0.5 and abs(heading - before[2]) < 1e-3
    assert not base.status().moving


def test_it_is_a_mobile_base_with_the_sections_limits(platform: Platform) -> None:
    assert isinstance(platform.base, MobileBase)
    limits = platform.base.limits
    assert (limits.max_linear_mm_s, limits.max_angular_deg_s, limits.max_distance_mm, limits.max_turn_deg) == \
        (300.0, 60.0, 2500.0, 180.0)


@pytest.mark.parametrize("command", [
    lambda b: b.move(2600.0), lambda b: b.move(-2600.0), lambda b: b.move(100.0, speed_mm_s=301.0),
    lambda b: b.move(float("nan")), lambda b: b.turn(181.0), lambda b: b.turn(10.0, speed_deg_s=61.0),
    lambda b: b.set_velocity(301.0, 0.0), lambda b: b.set_velocity(0.0, -61.0),
], ids=["far", "far-back", "fast", "nan", "wide-turn", "fast-turn", "fast-velocity", "fast-spin"])
def test_limits_are_refused_before_any_motion(platform: Platform, command: Callable[[MobileBase], Any]) -> None:
    before = pose(platform.base)
    with pytest.raises(LimitViolation, match="limit"):
        command(platform.base)
    still(platform.base, before)


# Every public method of a platform driver, by what it does while the platform is held:
# each that can move it is tried, by every way it has, and must be refused; the rest read,
# stop or configure. A method a driver gains fails the test below until it is put on one
# list or the other: no bypass.
HELD_MOTIONS: list[tuple[str, Callable[[MobileBase], Any]]] = [
    ("move", lambda b: b.move(50.0)), ("move", lambda b: b.move(50.0, wait=False)), ("turn", lambda b: b.turn(10.0)),
    ("turn", lambda b: b.turn(-10.0, wait=False)), ("set_velocity", lambda b: b.set_velocity(50.0, 0.0)),
    ("set_velocity", lambda b: b.set_velocity(0.0, 5.0)),
]
NOT_MOTIONS = {"clear_faults", "close", "inhibit", "link_stats", "odometry", "release", "settled_since", "status",
               "stop", "open", "reconnect",  # the Labmate driver's own
               "fault_stop"}  # the virtual platform's stand-in for a bumper fault


def test_a_held_platform_refuses_every_motion_and_still_stops_and_reads(platform: Platform) -> None:
    base = platform.base
    public = {name for name in dir(type(base)) if not name.startswith("_") and callable(getattr(type(base), name))}
    unsorted = public - NOT_MOTIONS - {name for name, _ in HELD_MOTIONS}
    assert not unsorted, f"{type(base).__name__}'s public methods on neither list: {sorted(unsorted)}"
    before = pose(base)
    base.inhibit("the e-stop button")
    for _, command in HELD_MOTIONS:
        with pytest.raises(MotionInhibited, match="the e-stop button"):
            command(base)
    base.set_velocity(0.0, 0.0)  # a zero velocity stops: allowed while held
    base.stop()
    base.clear_faults()
    assert base.status().faults == ()
    still(base, before)
    base.release()
    base.move(50.0)
    assert moved(base, before)[0] == pytest.approx(50.0, abs=ODOMETRY_TOL_MM)


def test_odometry_follows_moves_and_turns(platform: Platform) -> None:
    base = platform.base
    start = pose(base)
    base.move(200.0)
    ahead, left, _ = moved(base, start)
    assert (ahead, left) == (pytest.approx(200.0, abs=ODOMETRY_TOL_MM), pytest.approx(0.0, abs=ODOMETRY_TOL_MM))
    base.turn(90.0, speed_deg_s=60.0)
    assert moved(base, start)[2] == pytest.approx(math.pi / 2, abs=HEADING_TOL_RAD)
    base.move(-100.0, speed_mm_s=300.0)  # backwards, now facing left of the start
    ahead, left, _ = moved(base, start)
    assert (ahead, left) == (pytest.approx(200.0, abs=ODOMETRY_TOL_MM), pytest.approx(-100.0, abs=ODOMETRY_TOL_MM))
    assert not base.status().moving
    assert base.odometry().timestamp_s >= 0.0


def test_stop_ends_a_move_part_way(platform: Platform) -> None:
    base = platform.base
    start = pose(base)
    base.move(2000.0, speed_mm_s=100.0, wait=False)  # 20 s of robot time, 1 s of wall time
    assert until(lambda: moved(base, start)[0] > 5.0), "the platform starts moving"
    base.stop()
    assert until(lambda: not base.status().moving), "stopped"
    stopped = moved(base, start)[0]
    assert 5.0 < stopped < 1000.0
    time.sleep(0.1)
    assert moved(base, start)[0] == pytest.approx(stopped, abs=0.5)


def test_stop_from_another_thread_ends_a_waiting_move_normally(platform: Platform) -> None:
    base = platform.base
    start = pose(base)
    errors: list[BaseException] = []

    def run() -> None:
        try:
            base.move(2000.0, speed_mm_s=100.0)
        except BaseException as exc:  # noqa: BLE001 - reported below
            errors.append(exc)

    mover = threading.Thread(target=run, name="contract-mover")
    mover.start()
    try:
        assert until(lambda: base.status().moving), "the move starts"
        base.stop()
    finally:
        mover.join(10.0)
    assert not mover.is_alive() and errors == []
    assert moved(base, start)[0] < 1000.0


def test_a_velocity_moves_until_stopped(platform: Platform) -> None:
    base = platform.base
    start = pose(base)
    base.set_velocity(100.0, 0.0)
    assert until(lambda: moved(base, start)[0] > 2.0), "the platform moves at the velocity"
    base.set_velocity(0.0, 0.0)
    assert until(lambda: not base.status().moving), "a zero velocity stops it"


def test_a_latched_fault_blocks_motion_until_clear_faults(platform: Platform) -> None:
    if platform.fault_stop is None:
        on_hardware_skip("it latches a bumper fault by the rig's model (press the bumper by hand to check it)")
    base = platform.base
    base.move(20.0)
    platform.fault_stop("bumper")
    assert until(lambda: "bumper" in base.status().faults)
    before = pose(base)
    with pytest.raises(DeviceError) as refused:
        base.move(20.0)
    assert refused.value.faults == ("bumper",) and "bumper" in str(refused.value)
    still(base, before)
    base.clear_faults()
    assert base.status().faults == ()
    base.move(20.0)
    assert moved(base, before)[0] == pytest.approx(20.0, abs=ODOMETRY_TOL_MM)


def test_link_stats_and_close(platform: Platform) -> None:
    base = platform.base
    base.move(10.0)
    stats = base.link_stats()
    assert stats.frames_sent >= 1 and stats.frames_received >= 1
    base.close()
    with pytest.raises(drivers.DriverError):
        base.move(10.0)
