"""The ``Arm`` contract, run over every arm backend the registry opens.

Each test gets an arm opened by ``drivers.open_arm`` from a plain section with joint
limits narrower than the CRS Plus's own: the virtual backend, and the CRS Plus driver on
the rig's controller emulator over a PTY (no PyBullet); with ``--robot=CONFIG``, also the
arm that configuration names (its limits narrowed to these: keep the space above the
platform clear). Only public behaviour is
asserted: limits and the protective stop refuse a command before any motion, the
commanded and encoder postures and the gripper follow the motions, ``halt``, ``status``
and ``set_speed`` work, a collision stop blocks motion until ``clear_faults``. The CRS
driver's diagnostics line (``write_unpaced``) obeying the hold is tests/test_crsplus_hil.py's.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
from conftest import ROBOT_BACKEND, contract_backends, on_hardware_skip, robot_section

import drivers
from drivers import ArmCollision, LimitViolation, MotionInhibited
from drivers.interfaces import Arm

pytestmark = [pytest.mark.hil, pytest.mark.hardware_safe]

SECTION = {"gripper_mm": [5.0, 70.0], "joint_limits_deg": {"waist": [-60.0, 60.0], "shoulder": [0.0, 110.0]}}
TIME_SCALE = 50.0
COMMANDED_TOL_DEG = 0.01  # W0 prints hundredths
ENCODER_TOL_DEG = 0.25  # the rig's backlash and encoder noise (tests/test_crsplus_hil.py)
POSTURE = [10.0, 80.0, -20.0, -30.0, 5.0]


@dataclass
class Robot:
    arm: Arm
    collide: Callable[[], None] | None  # what a link touching the table does to the controller (None: cannot)


def _virtual(tmp_path: Path) -> Iterator[Robot]:
    arm = drivers.open_arm({"interface": "virtual", **SECTION})
    try:
        yield Robot(arm, arm.fault_stop)  # type: ignore[attr-defined]
    finally:
        arm.close()


def _crsplus_rig(tmp_path: Path) -> Iterator[Robot]:
    from simrig.clock import SimClock
    from simrig.crsplus_emu import CrsPlusEmulator
    from simrig.models import ArmModel
    from simrig.pty_link import PtyLink

    link = PtyLink(str(tmp_path / "crsplus"), 9600, seed=1)
    clock = SimClock(time_scale=TIME_SCALE)
    model = ArmModel(clock, seed=1)
    emulator = CrsPlusEmulator(link, model, clock)
    emulator.start()
    try:
        arm = drivers.open_arm({"interface": "crsplus", "port": link.link_path, **SECTION})
        try:
            arm.set_speed(100)
            yield Robot(arm, lambda: model.fault_stop("collision"))
        finally:
            arm.close()
    finally:
        emulator.close()
        link.close()


def _robot(config: pytest.Config) -> Iterator[Robot]:
    section = robot_section(config, "arm")
    limits = {**section.get("joint_limits_deg", {}), **SECTION["joint_limits_deg"]}  # type: ignore[dict-item]
    arm = drivers.open_arm({**section, **SECTION, "joint_limits_deg": limits})
    try:
        arm.set_speed(100)
        yield Robot(arm, None)
    finally:
        try:
            arm.halt()
        except drivers.DriverError:
            pass  # closed by the test itself
        arm.close()


BACKENDS: dict[str, Callable[[Path], Iterator[Robot]]] = {"virtual": _virtual, "crsplus-rig": _crsplus_rig}


def pytest_generate_tests(metafunc: pytest.Metafunc) -> None:
    if "robot" in metafunc.fixturenames:
        metafunc.parametrize("robot", contract_backends(metafunc.config, BACKENDS), indirect=True)


@pytest.fixture
def robot(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[Robot]:
    if request.param == ROBOT_BACKEND:
        yield from _robot(request.config)
    else:
        yield from BACKENDS[request.param](tmp_path)


def close_to(actual: list[float], expected: list[float], tol: float) -> bool:
    return all(abs(a - e) <= tol for a, e in zip(actual, expected, strict=True))


def test_it_is_an_arm_with_the_sections_limits(robot: Robot) -> None:
    assert isinstance(robot.arm, Arm)
    assert robot.arm.limits.bounds_deg[:2] == ((-60.0, 60.0), (0.0, 110.0))
    assert robot.arm.limits.gripper_mm == (5.0, 70.0)


@pytest.mark.parametrize("command", [
    lambda a: a.move_to([61.0, 90.0, 0.0, 0.0, 0.0]), lambda a: a.move_to([0.0, -1.0, 0.0, 0.0, 0.0]),
    lambda a: a.move_to([0.0, 90.0, 0.0]), lambda a: a.move_to([float("nan"), 90.0, 0.0, 0.0, 0.0]),
    lambda a: a.move_by([70.0, 0.0, 0.0, 0.0, 0.0]), lambda a: a.move_joint(2, 25.0), lambda a: a.move_joint(6, 1.0),
    lambda a: a.grip(71.0), lambda a: a.grip(4.0), lambda a: a.set_speed(0), lambda a: a.set_speed(101),
], ids=["waist", "shoulder", "short", "nan", "by", "joint", "joint-number", "wide", "narrow", "slow", "fast"])
def test_limits_are_refused_before_any_motion(robot: Robot, command: Callable[[Arm], Any]) -> None:
    arm = robot.arm
    arm.move_to([0.0, 90.0, 0.0, 0.0, 0.0])
    with pytest.raises(LimitViolation):
        command(arm)
    assert close_to(arm.commanded(), [0.0, 90.0, 0.0, 0.0, 0.0], COMMANDED_TOL_DEG)


# Every public method of an arm driver, by what it does while the arm is held. Each one
# that can move the arm or its gripper is tried, by every way it has (a raw line of each
# motion verb), and must be refused. The rest read, stop, configure or diagnose. A method a
# driver gains fails the test below until it is put on one list or the other: no bypass.
HELD_MOTIONS: list[tuple[str, Callable[[Any], Any]]] = [
    ("move_to", lambda a: a.move_to([0.0, 90.0, 0.0, 0.0, 0.0])), ("move_by", lambda a: a.move_by([1.0, 0, 0, 0, 0])),
    ("move_joint", lambda a: a.move_joint(1, 1.0)), ("grip", lambda a: a.grip(30.0)),
    ("open_gripper", lambda a: a.open_gripper()), ("close_gripper", lambda a: a.close_gripper()),
    ("ready", lambda a: a.ready()),
    *[(method, lambda a, method=method, line=line: getattr(a, method)(line))
      for method in ("command", "write_unpaced")
      for line in ("MA 0,90,0,0,0", "MI 1,0,0,0,0", "JOINT 1,1", "READY", "OPEN", "CLOSE", "GRIP 30")],
]
NOT_MOTIONS = {"actual", "clear_faults", "close", "commanded", "halt", "inhibit", "known_faults", "known_posture",
               "link_stats", "release", "set_speed", "settled_since", "status",
               "open", "reconnect", "home", "limp", "nolimp", "speed", "position",  # the CRS driver's own
               "fault_stop"}  # the virtual arm's stand-in for a collision


def test_a_held_arm_refuses_every_motion_and_still_reads_halts_and_clears(robot: Robot) -> None:
    arm = robot.arm
    public = {name for name in dir(type(arm)) if not name.startswith("_") and callable(getattr(type(arm), name))}
    unsorted = public - NOT_MOTIONS - {name for name, _ in HELD_MOTIONS}
    assert not unsorted, f"{type(arm).__name__}'s public methods on neither list: {sorted(unsorted)}"
    arm.move_to(POSTURE)
    gripper = arm.gripper_command_mm
    arm.inhibit("a lost platform")
    tried = set()
    for name, command in HELD_MOTIONS:
        if name in public:
            with pytest.raises(MotionInhibited, match="a lost platform"):
                command(arm)
            tried.add(name)
    assert tried == public - NOT_MOTIONS
    assert arm.gripper_command_mm == gripper
    arm.halt()
    arm.clear_faults()
    assert arm.status().homed
    assert close_to(arm.commanded(), POSTURE, COMMANDED_TOL_DEG)
    arm.release()
    arm.move_joint(1, -10.0)
    assert arm.commanded()[0] == pytest.approx(0.0, abs=COMMANDED_TOL_DEG)


def test_commanded_and_actual_follow_the_motions(robot: Robot) -> None:
    arm = robot.arm
    arm.move_to(POSTURE)
    assert close_to(arm.commanded(), POSTURE, COMMANDED_TOL_DEG)
    assert close_to(arm.actual(), POSTURE, ENCODER_TOL_DEG)
    arm.move_by([-5.0, 2.0, 0.0, 0.0, -5.0])
    expected = [5.0, 82.0, -20.0, -30.0, 0.0]
    assert close_to(arm.commanded(), expected, COMMANDED_TOL_DEG)
    arm.move_joint(3, 15.0)
    expected[2] = -5.0
    assert close_to(arm.commanded(), expected, COMMANDED_TOL_DEG)
    assert close_to(arm.actual(), expected, ENCODER_TOL_DEG)
    known = arm.known_posture()
    assert known is None or close_to(known, expected, COMMANDED_TOL_DEG)
    arm.ready()
    assert close_to(arm.commanded(), [0.0, 90.0, 0.0, 0.0, 0.0], COMMANDED_TOL_DEG)


def test_the_gripper_follows_its_commands(robot: Robot) -> None:
    arm = robot.arm
    arm.grip(30.0)
    assert arm.gripper_command_mm == 30.0
    arm.close_gripper()
    assert arm.gripper_command_mm == 5.0
    arm.open_gripper()
    assert arm.gripper_command_mm == 70.0


def test_halt_status_and_speed(robot: Robot) -> None:
    arm = robot.arm
    arm.set_speed(37)
    status = arm.status()
    assert status.speed_pct == 37 and status.homed and status.last_error == 0
    assert len(status.done) == len(status.limp) == 5 and all(status.done)
    arm.halt()  # idle: harmless, and the arm moves again afterwards
    arm.move_joint(1, 5.0)
    assert arm.commanded()[0] == pytest.approx(5.0, abs=COMMANDED_TOL_DEG)
    assert arm.settled_since() <= time.monotonic()


def test_a_collision_stop_blocks_motion_until_clear_faults(robot: Robot) -> None:
    if robot.collide is None:
        on_hardware_skip("it latches a collision stop by the rig's model (bump a link by hand to check it)")
    arm = robot.arm
    arm.move_to(POSTURE)
    robot.collide()
    with pytest.raises(ArmCollision) as stopped:
        arm.move_joint(1, 5.0)
    assert stopped.value.faults == ("collision",)
    assert arm.known_faults() == ("collision",)
    with pytest.raises(ArmCollision):
        arm.grip(20.0)
    assert close_to(arm.commanded(), POSTURE, COMMANDED_TOL_DEG)
    arm.clear_faults()
    assert arm.known_faults() == () and arm.status().last_error == 0
    arm.move_joint(1, 5.0)
    assert arm.commanded()[0] == pytest.approx(POSTURE[0] + 5.0, abs=COMMANDED_TOL_DEG)


def test_link_stats_and_close(robot: Robot) -> None:
    arm = robot.arm
    arm.move_joint(1, 1.0)
    assert arm.link_stats().frames_sent >= 1
    arm.close()
    with pytest.raises(drivers.DriverError):
        arm.move_joint(1, 1.0)
