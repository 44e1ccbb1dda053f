"""Hardware-in-the-loop tests of the CRS Plus driver against the rig's controller emulator.

Each test builds the rig without PyBullet: a PtyLink (the serial line on a
PTY behind a stable symlink), a SimClock running faster than wall time, the
ArmModel (ground-truth joint physics) and the CrsPlusEmulator, then opens the
real driver on the symlink. Assertions use the model and the emulator's
counters as ground truth. Tolerances: the links lag the motors by half the
0.2 deg backlash, so link angles are checked to 0.15 deg; encoder readings
(W2) carry 0.02 deg of noise and are checked to 0.1 deg.
"""

from __future__ import annotations

import math
import random
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest
import serial

from drivers import DeviceError, Disconnected, LimitViolation
from drivers.crsplus import CrsPlusArm, rapl
from drivers.interfaces import JointLimits
from simrig.clock import SimClock
from simrig.crsplus_emu import CrsPlusEmulator
from simrig.models import ArmModel
from simrig.pty_link import PtyLink

pytestmark = pytest.mark.hil

LINK_TOL_DEG = 0.15  # half the 0.2 deg backlash plus margin
ENCODER_TOL_DEG = 0.1  # five sigma of the 0.02 deg encoder noise
READY = [0.0, 90.0, 0.0, 0.0, 0.0]


@dataclass
class Rig:
    path: str
    link: PtyLink
    clock: SimClock
    model: ArmModel
    emu: CrsPlusEmulator
    arms: list[CrsPlusArm] = field(default_factory=list)

    def open(self, url: str | None = None, **options: Any) -> CrsPlusArm:
        arm = CrsPlusArm.open(url or self.path, **options)
        self.arms.append(arm)
        return arm


def _build_rig(tmp_path: Path, time_scale: float, seed: int = 1) -> Rig:
    path = str(tmp_path / "crsplus")
    link = PtyLink(path, 9600, seed=seed)
    clock = SimClock(time_scale=time_scale)
    model = ArmModel(clock, seed=seed)
    emu = CrsPlusEmulator(link, model, clock)
    emu.start()
    return Rig(path, link, clock, model, emu)


def _teardown(rig: Rig) -> None:
    for arm in rig.arms:
        arm.close()
    rig.emu.close()
    rig.link.close()


@pytest.fixture
def rig(tmp_path: Path):
    rig = _build_rig(tmp_path, time_scale=20)
    yield rig
    _teardown(rig)


@pytest.fixture
def fast_rig(tmp_path: Path):
    rig = _build_rig(tmp_path, time_scale=50, seed=7)
    yield rig
    _teardown(rig)


@pytest.fixture
def arm(rig: Rig) -> CrsPlusArm:
    return rig.open()


def _close_to(actual: list[float], expected: list[float], tol: float) -> bool:
    return all(abs(a - e) <= tol for a, e in zip(actual, expected, strict=True))


# ---------------------------------------------------------------------------------------------
# Connecting
# ---------------------------------------------------------------------------------------------
def test_open_sends_nohelp_and_homes_once(rig: Rig, arm: CrsPlusArm) -> None:
    assert rig.model.homed
    assert not rig.emu.help_mode
    assert rig.emu.commands_executed["NOHELP"] == 1
    assert rig.emu.commands_executed["HOME"] == 1
    assert rig.emu.chars_dropped_overrun == 0
    status = arm.status()
    assert status.homed and status.speed_pct == 50 and status.last_error == 0
    assert status.done == (True,) * 5 and status.limp == (False,) * 5


def test_second_open_does_not_home_again(rig: Rig, arm: CrsPlusArm) -> None:
    arm.close()
    rig.open()
    assert rig.emu.commands_executed["HOME"] == 1
    assert rig.emu.commands_executed["NOHELP"] == 2


def test_motion_before_home_is_refused(rig: Rig) -> None:
    arm = rig.open(home=False)
    assert not arm.status().homed
    with pytest.raises(DeviceError) as refused:
        arm.move_to([10, 90, 0, 0, 0])
    assert (refused.value.device, refused.value.code, refused.value.text) == ("crsplus", 21, "NOT HOMED")
    assert rig.emu.motions_started == 0
    assert arm.status().last_error == 21
    arm.home()
    assert rig.model.homed
    with pytest.raises(DeviceError) as again:
        arm.home()
    assert again.value.code == 24
    arm.move_to([10, 90, 0, 0, 0])
    assert rig.model.commanded_deg() == [10, 90, 0, 0, 0]


# ---------------------------------------------------------------------------------------------
# Motion
# ---------------------------------------------------------------------------------------------
def test_move_to_moves_the_arm_and_reads_back(rig: Rig, arm: CrsPlusArm) -> None:
    target = [30.0, 45.0, -45.0, -20.0, 10.0]
    arm.move_to(target)
    assert rig.model.settled()
    assert rig.model.commanded_deg() == target
    assert _close_to(rig.model.link_deg(), target, LINK_TOL_DEG)
    assert arm.commanded() == target
    assert _close_to(arm.actual(), target, ENCODER_TOL_DEG)

    report = arm.position()  # W0: all three rows
    assert report.pulses == (10920, 16380, -16380, -5080, 2270)  # 364, 364, 364, 254, 227 per degree
    assert list(report.joints_deg) == target
    # Forward kinematics by hand from the document's conventions.
    reach = 254 * math.cos(math.radians(45)) + 254 * math.cos(0) + 160 * math.cos(math.radians(-20))
    height = 254 * math.sin(math.radians(45)) + 0.0 + 160 * math.sin(math.radians(-20))
    world = report.world
    assert world is not None
    assert world.x_mm == pytest.approx(reach * math.cos(math.radians(30)), abs=0.006)
    assert world.y_mm == pytest.approx(reach * math.sin(math.radians(30)), abs=0.006)
    assert world.z_mm == pytest.approx(height, abs=0.006)
    assert (world.pitch_deg, world.roll_deg) == (-20.0, 10.0)

    actual = arm.position(actual=True)  # W2
    assert _close_to(list(actual.joints_deg), target, ENCODER_TOL_DEG)
    ppd = (364, 364, 364, 254, 227)
    assert all(abs(j * k - p) <= 0.005 * k + 0.5 for j, p, k in zip(actual.joints_deg, actual.pulses, ppd))


def test_incremental_and_single_joint_moves(rig: Rig, arm: CrsPlusArm) -> None:
    arm.move_to([0, 60, 30, 0, 0])
    arm.move_by([1.25, -0.5, 0.75, 2.0, -3.0])
    expected = [1.25, 59.5, 30.75, 2.0, -3.0]
    assert _close_to(rig.model.commanded_deg(), expected, 1e-9)
    assert _close_to(rig.model.link_deg(), expected, LINK_TOL_DEG)
    arm.move_joint(3, -10.5)
    expected[2] -= 10.5
    assert _close_to(rig.model.commanded_deg(), expected, 1e-9)
    assert _close_to(rig.model.link_deg(), expected, LINK_TOL_DEG)
    assert _close_to(arm.commanded(), expected, 1e-9)
    assert rig.emu.commands_executed["MI"] == 1 and rig.emu.commands_executed["JOINT"] == 1
    assert rig.emu.motions_started == 3
    assert rig.emu.chars_dropped_overrun == 0  # an echo-paced host never overruns the receiver


def test_small_increments_do_not_accumulate_rounding(rig: Rig, arm: CrsPlusArm) -> None:
    arm.move_to([0.004, 60, 30, 0, 0])  # the wire carries 0.01 deg: 0.00 here
    for _ in range(5):
        arm.move_by([0.004, 0, 0, 0, 0])
        arm.move_joint(2, 0.0031)
    # Each step alone would round to 0.00; the cumulative targets are 0.024 and 60.0155.
    assert rig.model.commanded_deg()[0] == pytest.approx(0.02, abs=1e-9)
    assert rig.model.commanded_deg()[1] == pytest.approx(60.02, abs=1e-9)
    assert rig.emu.commands_executed["MI"] == 5 and rig.emu.commands_executed["JOINT"] == 5


def test_ready_pose(rig: Rig, arm: CrsPlusArm) -> None:
    arm.move_to([20, 30, 40, 50, 60])
    arm.ready()
    assert rig.model.commanded_deg() == READY
    assert _close_to(rig.model.link_deg(), READY, LINK_TOL_DEG)
    assert arm.commanded() == READY


def test_speed(rig: Rig, arm: CrsPlusArm) -> None:
    arm.set_speed(80)
    assert rig.model.speed_pct == 80
    assert arm.speed() == 80
    assert arm.status().speed_pct == 80
    arm.set_speed(1)
    assert arm.speed() == 1
    assert arm.command("SPEED") == ["SPEED 001"]


def test_gripper(rig: Rig, arm: CrsPlusArm) -> None:
    arm.grip(30)
    assert rig.model.gripper_command_mm() == 30.0 and rig.model.gripper_time_to_settle() == 0.0
    arm.close_gripper()
    assert rig.model.gripper_command_mm() == 0.0 and rig.model.gripper_time_to_settle() == 0.0
    arm.open_gripper()
    assert rig.model.gripper_command_mm() == 75.0
    assert rig.emu.commands_executed["GRIP"] == 1
    assert rig.emu.commands_executed["CLOSE"] == 1 and rig.emu.commands_executed["OPEN"] == 1


def test_limp_refuses_motion_until_nolimp(rig: Rig, arm: CrsPlusArm) -> None:
    arm.limp()
    assert rig.model.limp == [True] * 5
    assert arm.status().limp == (True,) * 5
    with pytest.raises(DeviceError) as refused:
        arm.move_joint(1, 5)
    assert refused.value.code == 22 and refused.value.text == "AXIS LIMP"
    arm.nolimp()
    arm.limp(2)
    assert arm.status().limp == (False, True, False, False, False)
    arm.nolimp(2)
    arm.move_joint(1, 5)
    assert rig.model.commanded_deg()[0] == 5.0


def test_halt_when_idle_sends_halt(rig: Rig, arm: CrsPlusArm) -> None:
    arm.halt()
    assert rig.emu.commands_executed["HALT"] == 1
    assert rig.model.commanded_deg() == READY


def test_an_idle_halt_goes_out_ahead_of_the_exchange_on_the_line(rig: Rig, arm: CrsPlusArm) -> None:
    """Issue 15: a halt does not wait for the read another thread has on the line (W2, about
    0.1 s at 9600 baud): its Ctrl-C goes out at once (the controller, busy printing, acts on
    it as soon as the print ends, doc 2.1; a motion it would have halted at once), the read
    still succeeds, and the HALT line follows once the line is free. Before, the halt waited
    for the line and sent only the HALT line."""
    spans: list[tuple[float, float]] = []
    reading = threading.Event()

    def reads() -> None:
        while not reading.is_set():
            started = time.monotonic()
            arm.position(actual=True)
            spans.append((started, time.monotonic()))

    reader = threading.Thread(target=reads, name="test-reads")
    reader.start()
    try:
        time.sleep(0.35)  # a few reads in, one in flight
        called = time.monotonic()
        arm.halt()
    finally:
        reading.set()
        reader.join(10)
    receipts = [(t, how) for t, how in rig.emu.halt_receipts if t >= called]
    assert receipts and receipts[0][1] == "ctrl-c idle", receipts
    assert any(start < called < end for start, end in spans), "a read was in flight"
    assert rig.emu.commands_executed["HALT"] == 1  # the controller's word, after the read
    assert _close_to(arm.actual(), READY, 0.25)


def test_a_halt_while_a_motion_is_typed_or_starting_leaves_the_arm_still(rig: Rig, arm: CrsPlusArm) -> None:
    """The halt's Ctrl-C may land while the driver types a motion line: the line is then
    discarded and never typed again (no CR goes out after the halt), or the motion has
    started and is halted at once. Either way the motion ends in 023 and the arm stands."""
    arm.set_speed(20)
    for offset_s in (0.0, 0.004, 0.008, 0.015, 0.03, 0.06):
        outcome: dict[str, BaseException | None] = {}

        def move(outcome: dict[str, BaseException | None] = outcome) -> None:
            try:
                arm.move_to([60.0, 80.0, -10.0, 0.0, 0.0])
                outcome["error"] = None
            except BaseException as exc:  # noqa: BLE001 - handed to the test thread
                outcome["error"] = exc

        started = rig.emu.motions_started
        mover = threading.Thread(target=move, name="test-move")
        mover.start()
        time.sleep(offset_s)
        arm.halt()
        mover.join(10)
        error = outcome["error"]
        assert isinstance(error, DeviceError) and error.code == 23, (offset_s, error)
        assert rig.emu.motions_started - started <= 1, offset_s
        time.sleep(0.1)
        assert not rig.model.moving(), offset_s
        assert rig.model.link_deg()[0] < 30.0, (offset_s, rig.model.link_deg())  # well short of 60
        arm.move_to(READY)


def test_halt_from_another_thread_stops_a_long_move(rig: Rig, arm: CrsPlusArm) -> None:
    arm.set_speed(10)  # 170 deg of waist at 9 deg/s: 28 s of robot time, 1.4 s of wall time
    outcome: dict[str, BaseException | None] = {}

    def long_move() -> None:
        try:
            arm.move_to([170, 90, 0, 0, 0])
            outcome["error"] = None
        except BaseException as exc:  # noqa: BLE001 - handed to the test thread
            outcome["error"] = exc

    mover = threading.Thread(target=long_move, name="test-long-move")
    mover.start()
    deadline = time.monotonic() + 5
    while not rig.model.moving() and time.monotonic() < deadline:
        time.sleep(0.005)
    assert rig.model.moving()
    time.sleep(0.1)
    arm.halt()
    mover.join(timeout=10)
    assert not mover.is_alive()
    error = outcome["error"]
    assert isinstance(error, DeviceError) and error.code == 23 and error.text == "MOTION HALTED"
    assert not rig.model.moving()
    waist = rig.model.link_deg()[0]
    assert waist < 120, f"halted at {waist} deg: not well short of 170"
    assert rig.emu.halts == 1
    # The arm is usable at once and knows where it stopped.
    halted_at = rig.model.commanded_deg()
    assert _close_to(arm.commanded(), halted_at, 0.006)
    arm.set_speed(100)
    arm.move_joint(1, -5)
    assert rig.model.commanded_deg() == pytest.approx([halted_at[0] - 5] + halted_at[1:], abs=1e-9)


# ---------------------------------------------------------------------------------------------
# Errors and limits
# ---------------------------------------------------------------------------------------------
def test_an_error_line_raises_its_code_and_an_unknown_verb_never_reaches_the_wire(rig: Rig, arm: CrsPlusArm) -> None:
    with pytest.raises(DeviceError) as bad_argument:
        arm.command("LIMP 1,2")
    assert (bad_argument.value.code, bad_argument.value.text) == (13, "ARGUMENT ERROR")
    assert "013" in str(bad_argument.value)
    assert arm.status().last_error == 13
    # Verbs of the firmware's the driver does not know may move (DEPART, JOG...), past the
    # limits and the hold: refused before a byte goes out, held or not.
    received = rig.emu.chars_received
    for line in ("FOO", "DEPART 100", "JOG 1,10", "", "MOVE A"):
        with pytest.raises(LimitViolation, match="not a verb this driver knows"):
            arm.command(line)
        with pytest.raises(LimitViolation, match="not a verb this driver knows"):
            arm.write_unpaced(line)
    assert rig.emu.chars_received == received


def test_the_controller_answers_an_unknown_verb_with_its_012_error_line(rig: Rig) -> None:
    """The driver no longer sends a verb it does not know (above), so the controller's answer
    to one is checked as a person at a terminal meets it: the 012 error line, which the
    driver's reply parser turns into DeviceError 12, and STATUS's last error 012."""
    term = Terminal(rig.path)
    try:
        assert term.type("\x15NOHELP\r").endswith(b">>")
        reply = term.type("FOO\r")
        assert reply == b"FOO\r\n012-COMMAND ERROR.\r\n>>", reply
        with pytest.raises(DeviceError) as unknown:
            CrsPlusArm._raise_device_error(rapl.parse_reply(reply[len(b"FOO"):]).error)
        assert (unknown.value.code, unknown.value.text) == (12, "COMMAND ERROR")
        assert "012" in str(unknown.value)
        assert term.type("STATUS\r").split(b"\r\n")[1].startswith(b"ERROR 012"), "last error 012"
    finally:
        term.close()


def test_raw_command_lines(rig: Rig, arm: CrsPlusArm) -> None:
    rows = arm.command("w0")
    assert rows == ["PULSES 0 32760 0 0 0", "JOINTS 0.00 90.00 0.00 0.00 0.00", "WORLD 0.00 0.00 668.00 90.00 0.00"]
    assert "MA" in arm.command("HELP")
    assert arm.command("STATUS")[0].startswith("ERROR 000 SPEED 050 HOMED Y")
    assert arm.command("JOINT 2,-1.5") == []  # a move goes through the typed, limit-checked path
    assert rig.model.commanded_deg()[1] == 88.5
    with pytest.raises(LimitViolation):
        arm.command("W1")  # continuous print never ends: refused
    with pytest.raises(LimitViolation):
        arm.command("MA 500,0,0,0,0")


def test_out_of_limit_commands_never_reach_the_wire(rig: Rig, arm: CrsPlusArm) -> None:
    received = rig.emu.chars_received
    for refused in (
        lambda: arm.move_to([180, 90, 0, 0, 0]),
        lambda: arm.move_to([0, 90, 0, math.nan, 0]),
        lambda: arm.move_to([0, 90, 0, 0]),
        lambda: arm.grip(-1),
        lambda: arm.grip(math.inf),
        lambda: arm.set_speed(0),
        lambda: arm.set_speed(50.0),  # type: ignore[arg-type]
        lambda: arm.move_joint(6, 1),
        lambda: arm.command("MA 1,2,3"),
        lambda: arm.command("SPEED 101"),
    ):
        with pytest.raises(LimitViolation):
            refused()
    assert rig.emu.chars_received == received  # not one byte
    # Relative moves read the commanded position first (W0); the move itself is never sent.
    with pytest.raises(LimitViolation):
        arm.move_by([0, 30, 0, 0, 0])
    with pytest.raises(LimitViolation):
        arm.move_joint(1, -200)
    assert set(rig.emu.commands_executed) == {"NOHELP", "STATUS", "HOME", "W0"}
    assert rig.emu.motions_started == 0


def test_firmware_limit_error(rig: Rig) -> None:
    wide = JointLimits(bounds_deg=((-175, 175), (-90, 110), (-130, 130), (-110, 110), (-180, 180)))
    arm = rig.open(limits=wide)
    with pytest.raises(DeviceError) as refused:
        arm.move_to([0, 0, 128, 0, 0])  # the controller's elbow limit is 125
    assert (refused.value.code, refused.value.text) == (20, "JOINT LIMIT")
    assert rig.emu.motions_started == 0
    arm.move_to([0, 0, 124, 0, 0])
    assert rig.model.commanded_deg()[2] == 124


def test_burst_line_overruns_the_receiver(rig: Rig, arm: CrsPlusArm) -> None:
    commanded = rig.model.commanded_deg()
    before = rig.emu.chars_dropped_overrun
    echoed = arm.write_unpaced("JOINT 1,10.0")
    assert rig.emu.chars_dropped_overrun > before
    assert rig.emu.motions_started == 0 and rig.emu.commands_executed["JOINT"] == 0
    assert rig.model.commanded_deg() == commanded
    assert echoed != b"JOINT 1,10.0\r\n>>"
    # The driver resynchronises and carries on; paced, the same line works.
    arm.move_joint(1, 10.0)
    assert rig.model.commanded_deg()[0] == 10.0
    assert rig.emu.motions_started == 1


def test_an_unpaced_line_moves_nothing_while_the_arm_is_held(rig: Rig, arm: CrsPlusArm) -> None:
    """The diagnostics path obeys the protective stop like every motion method: a move or a
    gripper command is refused before a byte is written; a query still goes out."""
    from drivers import MotionInhibited

    commanded = rig.model.commanded_deg()
    arm.inhibit("e-stop")
    try:
        for line in ("JOINT 1,10.0", "MA 0.00,90.00,0.00,0.00,0.00", "OPEN", "GRIP 30.00", "READY"):
            before = rig.emu.chars_received
            with pytest.raises(MotionInhibited, match="e-stop"):
                arm.write_unpaced(line)
            assert rig.emu.chars_received == before, line
        assert rig.emu.motions_started == 0 and rig.model.commanded_deg() == commanded
        arm.write_unpaced("W0")  # not a motion: diagnostics still work during the stop
    finally:
        arm.release()


# ---------------------------------------------------------------------------------------------
# Line noise
# ---------------------------------------------------------------------------------------------
NOISY_COMMANDS = 100  # test_rig_hil runs the 500 over both lines; this covers every verb


@pytest.mark.slow
def test_a_controller_whose_answers_come_back_damaged_is_not_taken_for_a_silent_one(fast_rig: Rig) -> None:
    """20 % of the bytes coming back corrupted (the controller hears every byte intact): an answer
    to Ctrl-U (6 bytes) arrives intact about one time in four, so the resync's fixed wait (2 s,
    its probes spaced ever wider) ran out about one time in five: "Ctrl-U unanswered" from a
    controller that kept answering. It now goes on probing while answers come, and the typing
    budget follows the measured echoes (a line of 8 characters types cleanly one time in eight)."""
    rig = fast_rig
    arm = rig.open(echo_timeout_s=0.05)
    rig.link.set_faults(corrupt=0.2, direction="tx")
    for percent in (37, 64):
        arm.set_speed(percent)
        assert rig.model.speed_pct == percent
    rig.link.set_faults(corrupt=0.0)
    stats = arm.link_stats()
    assert stats.quality < 0.9 and stats.echo_errors > 10


@pytest.mark.slow
def test_line_noise_commands_no_wrong_motion(fast_rig: Rig) -> None:
    """1 % corruption and 1 % loss per byte, both ways: 2 % of bytes damaged each way.

    The driver runs with its default retry budget (a 30-character MI line
    types cleanly only about one time in four at this rate); only the echo
    timeout is shortened, to keep the run time down. Ground truth after every
    motion: the model's commanded position is exactly what the driver was
    asked for (never a damaged number, never a motion run twice).
    """
    rig = fast_rig
    arm = rig.open(echo_timeout_s=0.05)
    start = [0.0, 60.0, 30.0, 0.0, 0.0]
    arm.move_to(start)
    rig.link.set_faults(corrupt=0.01, drop=0.01, direction="both")
    rng = random.Random(2024)
    expected = list(start)
    counts: dict[str, int] = {}
    motions_before = rig.emu.motions_started
    for _ in range(NOISY_COMMANDS):
        op = rng.choices(["MI", "JOINT", "MA", "W0", "W2", "STATUS", "SPEED"], [10, 15, 10, 15, 10, 15, 25])[0]
        counts[op] = counts.get(op, 0) + 1
        if op == "MI":
            deltas = [rng.choice((-1, 1)) * rng.randrange(1, 50) / 100 for _ in range(5)]
            arm.move_by(deltas)
            expected = [e + d for e, d in zip(expected, deltas)]
        elif op == "JOINT":
            joint, delta = rng.randrange(1, 6), rng.choice((-1, 1)) * rng.randrange(1, 100) / 100
            arm.move_joint(joint, delta)
            expected[joint - 1] += delta
        elif op == "MA":
            expected = [round(s + rng.uniform(-3, 3), 2) for s in start]
            arm.move_to(expected)
        elif op == "W0":
            assert _close_to(arm.commanded(), expected, 0.006)
        elif op == "W2":
            assert _close_to(arm.actual(), expected, ENCODER_TOL_DEG)
        elif op == "STATUS":
            status = arm.status()
            assert status.homed and status.limp == (False,) * 5 and status.speed_pct == rig.model.speed_pct
        else:
            percent = rng.randrange(30, 101)
            arm.set_speed(percent)
            assert rig.model.speed_pct == percent
        if op in ("MI", "JOINT", "MA"):
            assert _close_to(rig.model.commanded_deg(), expected, 1e-6), (op, rig.model.commanded_deg(), expected)
            assert _close_to(rig.model.link_deg(), expected, LINK_TOL_DEG)
    rig.link.set_faults(corrupt=0.0, drop=0.0)
    motions = counts["MI"] + counts["JOINT"] + counts["MA"]
    faults = rig.link.faults
    stats = arm.link_stats()
    print(f"\n{NOISY_COMMANDS} commands {counts}; link faults {faults}; driver {stats}; "
          f"motions started {rig.emu.motions_started - motions_before} for {motions} moves")
    injected_rx = faults.rx_corrupted + faults.rx_dropped
    injected_tx = faults.tx_corrupted + faults.tx_dropped
    assert injected_rx > 15 and injected_tx > 150  # the noise really was there
    # The driver saw and recovered from it: every damaged typed character costs an
    # echo error, so there are at least as many as half the host->device faults, and
    # no more than all faults together (each needs one).
    assert injected_rx / 2 <= stats.echo_errors <= injected_rx + injected_tx
    assert 0 < stats.crc_errors <= injected_tx
    assert stats.retransmits > 0 and stats.timeouts > 0
    # Pacing on the echo keeps the receiver from overrunning, recovery included; only a
    # scheduling stall of the emulator longer than the echo timeout (a busy test
    # machine) can bunch a late character with the Ctrl-U that followed it.
    assert rig.emu.chars_dropped_overrun <= 3
    # Motions are never repeated; the only extra ones finish a damaged line's motion.
    assert rig.emu.motions_started - motions_before <= motions + 5
    assert arm.commanded() == pytest.approx(expected, abs=0.006)


def test_on_a_bad_line_a_move_is_typed_short_and_w0_is_read_only_when_a_piece_could_have_moved(
        fast_rig: Rig, monkeypatch: pytest.MonkeyPatch) -> None:
    """5 % of bytes corrupted and 5 % lost, both ways (the reliability bench's 5 %): a typed
    character survives the round trip about 85 % of the time, and half the recoveries (Ctrl-U)
    are answered damaged, which reads as "a piece of the line may have run". The driver used
    to read W0 after each of those, some 20 tries of its own at this rate, and one MA took
    minutes. Now it reads W0 only when the piece the controller held could have been a motion
    (rapl.motion_completion), and types a move as the shortest of MA, MI and JOINT. Ground
    truth after every move: the controller's commanded position is exactly the target, and no
    motion ran that was not asked for."""
    rig = fast_rig
    arm = rig.open(echo_timeout_s=0.05)
    reads = []
    read_w0 = CrsPlusArm._read_w0

    def counted(self: CrsPlusArm, *args: Any, **kwargs: Any) -> Any:
        reads.append(args)
        return read_w0(self, *args, **kwargs)

    monkeypatch.setattr(CrsPlusArm, "_read_w0", counted)
    start = [0.63, 40.39, -23.57, -106.82, 0.63]
    arm.move_to(start)
    targets = [[0.63, 34.39, -17.57, -106.82, 0.63], [0.63, 28.39, -11.57, -106.82, 0.63],
               [0.63, 40.39, -11.57, -106.82, 0.63], [0.63, 40.39, -23.57, -106.82, 0.63]]
    reads.clear()
    motions_before = rig.emu.motions_started
    typings_before = arm.link_stats().retransmits
    rig.link.set_faults(corrupt=0.05, drop=0.05, direction="both")
    try:
        for target in targets:
            arm.move_to(target)
            assert _close_to(rig.model.commanded_deg(), target, 1e-6), (rig.model.commanded_deg(), target)
    finally:
        rig.link.set_faults(corrupt=0.0, drop=0.0)
    retyped = arm.link_stats().retransmits - typings_before
    print(f"\n{len(targets)} moves: {retyped} retypings, {len(reads)} W0 reads, "
          f"{rig.emu.motions_started - motions_before} motions started; {rig.link.faults}")
    assert retyped >= 8  # the line really was bad
    assert len(reads) <= len(targets)  # one for a move whose CR or its echo was damaged, at most
    assert rig.emu.motions_started - motions_before <= len(targets) + 1  # + a damaged line's finish
    assert rig.emu.commands_executed["MI"] + rig.emu.commands_executed["JOINT"] >= len(targets)


# ---------------------------------------------------------------------------------------------
# The link itself
# ---------------------------------------------------------------------------------------------
def test_unplug_raises_disconnected_and_replug_reconnects(rig: Rig, arm: CrsPlusArm) -> None:
    arm.move_to([5, 80, 10, 0, 0])
    rig.link.unplug()
    with pytest.raises(Disconnected):
        arm.commanded()
    with pytest.raises(Disconnected):  # still unplugged: the one reopen attempt fails
        arm.status()
    rig.link.replug()
    assert arm.commanded() == [5, 80, 10, 0, 0]  # reopened the symlink, handshake redone
    assert arm.link_stats().reconnects == 1
    assert rig.emu.commands_executed["NOHELP"] == 2
    assert rig.emu.commands_executed["HOME"] == 1  # the controller stayed homed
    arm.move_joint(1, 1)
    assert rig.model.commanded_deg()[0] == 6


def test_reconnect_waits_for_the_device(rig: Rig, arm: CrsPlusArm) -> None:
    rig.link.unplug()
    with pytest.raises(Disconnected):
        arm.status()
    with pytest.raises(Disconnected):
        arm.reconnect(timeout_s=0.3)
    replugger = threading.Timer(0.3, rig.link.replug)
    replugger.start()
    try:
        arm.reconnect(timeout_s=10)
    finally:
        replugger.join()
    assert arm.link_stats().reconnects == 1
    assert arm.status().homed


def test_spy_url_traces_the_wire(rig: Rig, tmp_path: Path) -> None:
    trace = tmp_path / "trace.txt"
    arm = rig.open(f"spy://{rig.path}?file={trace}")
    assert arm.commanded() == READY
    arm.close()
    text = trace.read_text()
    assert "TX" in text and "RX" in text and "57" in text  # 0x57 = "W", typed and echoed


def test_link_stats_count_lines_and_round_trips(rig: Rig, arm: CrsPlusArm) -> None:
    before = arm.link_stats()
    arm.commanded()
    arm.set_speed(60)
    after = arm.link_stats()
    assert after.frames_sent == before.frames_sent + 2
    assert after.frames_received == before.frames_received + 2
    assert after.retransmits == after.echo_errors == after.timeouts == 0
    assert 0 < after.rtt_last_s <= after.rtt_max_s
    sent, received = arm.wire_bytes
    assert sent > 0 and received > sent


# ---------------------------------------------------------------------------------------------
# A person at a terminal
# ---------------------------------------------------------------------------------------------
class Terminal:
    """What miniterm does, scripted: keys typed one at a time, replies read back.

    Like a person watching the screen, it types the next key only once the
    previous one has been answered: its echo (or 50 ms of nothing, for a key
    that does not echo), or, after a CR, the prompt.
    """

    def __init__(self, path: str) -> None:
        self.port = serial.serial_for_url(path, baudrate=9600, timeout=0.01)

    def type(self, keys: str | bytes, wait_s: float = 1.0, echo_s: float = 0.05) -> bytes:
        """``echo_s``: how long to wait for a key's echo before typing the next (a person
        glancing at the screen; longer for a script that must not overrun a loaded host)."""
        data = keys.encode("latin-1") if isinstance(keys, str) else keys
        seen = bytearray()
        for key in data:
            self.port.write(bytes([key]))
            seen += self.until_prompt(wait_s) if key == 0x0D else self.until_quiet(echo_s)
        return bytes(seen)

    def until_quiet(self, first_s: float = 0.05, quiet_s: float = 0.01) -> bytes:
        seen = bytearray()
        deadline = time.monotonic() + first_s
        while time.monotonic() < deadline:
            chunk = self.port.read(self.port.in_waiting or 1)
            if chunk:
                seen += chunk
                deadline = time.monotonic() + quiet_s
        return bytes(seen)

    def until_prompt(self, timeout: float = 2.0) -> bytes:
        seen = bytearray()
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline and not seen.endswith(b">>"):
            seen += self.port.read(self.port.in_waiting or 1)
        return bytes(seen)

    def close(self) -> None:
        self.port.close()


def test_scripted_terminal_session(rig: Rig) -> None:
    term = Terminal(rig.path)
    try:
        assert term.type("\x15") == b"^U\r\n>>"
        assert term.type("FOO\r") == b"FOO\r\n012-COMMAND ERROR.\r\nTYPE HELP FOR A LIST OF COMMANDS.\r\n>>"
        assert term.type("nohelp\r\n") == b"nohelp\r\n>>"  # lower case accepted, LF after CR ignored
        assert term.type("FOO\r") == b"FOO\r\n012-COMMAND ERROR.\r\n>>"
        assert term.type("SPEEX\bD\r") == b"SPEEX\b \bD\r\nSPEED 050\r\n>>"  # backspace edits
        assert term.type("W2\x15") == b"W2^U\r\n>>"  # Ctrl-U kills the line
        assert term.type("\x01\r") == b"\x07\r\n>>"  # other control characters: BEL
        assert term.type("MA 10,80,0,0,0\r") == b"MA 10,80,0,0,0\r\n021-NOT HOMED.\r\n>>"
        assert term.type("HOME\r") == b"HOME\r\n>>"
        moving = term.type("MA 10,80,0,0,0\r", wait_s=5)
        assert moving == b"MA 10,80,0,0,0\r\n>>"  # the prompt came only after the motion
        assert rig.model.settled() and rig.model.commanded_deg() == [10, 80, 0, 0, 0]
        assert term.type("W0\r") == (
            b"W0\r\nPULSES 3640 29120 0 0 0\r\nJOINTS 10.00 80.00 0.00 0.00 0.00\r\n"
            b"WORLD " + " ".join(f"{v:.2f}" for v in _fk([10, 80, 0, 0, 0])).encode() + b"\r\n>>"
        )
        assert term.type("STATUS\r") == b"STATUS\r\nERROR 000 SPEED 050 HOMED Y DONE YYYYY LIMP NNNNN\r\n>>"
        listing = term.type("W1\r", wait_s=0.3) + term.until_prompt(0.3)
        assert listing.startswith(b"W1\r\nJOINTS 10.00 80.00 0.00 0.00 0.00\r\nJOINTS 10.00 80.00")
        assert term.type(" ").endswith(b">>")  # any key ends the continuous print
        assert term.type("JOINT 9,1\r") == b"JOINT 9,1\r\n014-VALUE OUT OF RANGE.\r\n>>"
        assert term.type("SPEED 50.5\r") == b"SPEED 50.5\r\n013-ARGUMENT ERROR.\r\n>>"
        assert rig.emu.chars_dropped_overrun == 0
    finally:
        term.close()


def _fk(joints: list[float]) -> list[float]:
    """Forward kinematics written out from the document, independently of both implementations."""
    waist, shoulder, elbow, pitch, roll = joints
    a1, a2, a3 = (math.radians(a) for a in (shoulder, shoulder + elbow, shoulder + elbow + pitch))
    reach = 254 * math.cos(a1) + 254 * math.cos(a2) + 160 * math.cos(a3)
    z = 254 * math.sin(a1) + 254 * math.sin(a2) + 160 * math.sin(a3)
    return [reach * math.cos(math.radians(waist)), reach * math.sin(math.radians(waist)), z,
            shoulder + elbow + pitch, roll]


def test_halt_line_typed_blind_during_motion(rig: Rig) -> None:
    term = Terminal(rig.path)
    try:
        assert term.type("\x15NOHELP\rHOME\rSPEED 10\r") == b"^U\r\n>>NOHELP\r\n>>HOME\r\n>>SPEED 10\r\n>>"
        assert term.type("MA 170,90,0,0,0\r", wait_s=0.05) == b"MA 170,90,0,0,0\r\n"  # no prompt yet
        deadline = time.monotonic() + 5
        while not rig.model.moving() and time.monotonic() < deadline:
            time.sleep(0.005)
        reply = term.type("HALT\r")  # not echoed while moving, but obeyed
        assert reply == b"023-MOTION HALTED.\r\n>>"
        assert rig.model.link_deg()[0] < 120 and not rig.model.moving()
    finally:
        term.close()


def _collide_when_moving(model: ArmModel, after_s: float) -> threading.Thread:
    """Stand in for the rig's collision checker: fault-stop the arm ``after_s`` robot seconds
    into its next motion (where the probe would have found a contact)."""
    def run() -> None:
        deadline = time.monotonic() + 5
        while not model.moving() and time.monotonic() < deadline:
            time.sleep(0.002)
        started = model.clock.now()
        while model.clock.now() < started + after_s and time.monotonic() < deadline:
            time.sleep(0.002)
        model.fault_stop("collision")

    thread = threading.Thread(target=run, name="test-collider")
    thread.start()
    return thread


def test_a_collision_stop_ends_the_motion_with_its_error_and_holds_until_clear(rig: Rig) -> None:
    term = Terminal(rig.path)
    try:
        assert term.type("\x15NOHELP\rHOME\rSPEED 10\r", echo_s=1.0) == b"^U\r\n>>NOHELP\r\n>>HOME\r\n>>SPEED 10\r\n>>"
        collider = _collide_when_moving(rig.model, 0.5)
        assert term.type("MA 60,90,0,0,0\r", wait_s=10, echo_s=1.0) == b"MA 60,90,0,0,0\r\n025-COLLISION STOP.\r\n>>"
        collider.join()
        stopped = rig.model.link_deg()[0]
        assert 0.0 < stopped < 30.0 and not rig.model.moving()
        # Held: motions and gripper motions are refused, as the ready pose is.
        for line in ("MA 0,90,0,0,0", "MI 1,0,0,0,0", "JOINT 1,-5", "READY", "OPEN", "CLOSE", "GRIP 30"):
            assert term.type(line + "\r", echo_s=1.0) == line.encode() + b"\r\n025-COLLISION STOP.\r\n>>"
        assert rig.model.link_deg()[0] == stopped
        # Reads, settings and HALT still work; STATUS shows the latched error whatever ran last.
        w0 = term.type("W0\r", echo_s=1.0)
        assert f"JOINTS {rig.model.commanded_deg()[0]:.2f} 90.00".encode() in w0
        assert term.type("HALT\r", echo_s=1.0) == b"HALT\r\n>>"
        assert term.type("STATUS\r", echo_s=1.0) == b"STATUS\r\nERROR 025 SPEED 010 HOMED Y DONE YYYYY LIMP NNNNN\r\n>>"
        assert term.type("CLEAR\r", echo_s=1.0) == b"CLEAR\r\n>>"
        assert term.type("STATUS\r", echo_s=1.0) == b"STATUS\r\nERROR 000 SPEED 010 HOMED Y DONE YYYYY LIMP NNNNN\r\n>>"
        assert term.type("SPEED 100\r", echo_s=1.0) == b"SPEED 100\r\n>>"
        assert term.type("MA 0,90,0,0,0\r", wait_s=10, echo_s=1.0) == b"MA 0,90,0,0,0\r\n>>"
        assert rig.model.link_deg()[0] == pytest.approx(0.0, abs=LINK_TOL_DEG)
    finally:
        term.close()


def test_the_prompt_waits_for_the_collision_checker_to_see_the_whole_motion(rig: Rig) -> None:
    """A checker running late (a loaded host) still ends the motion it found a contact in."""
    term = Terminal(rig.path)
    rig.model.collisions_checked_to = rig.clock.now()  # a checker that has not looked yet
    try:
        assert term.type("\x15NOHELP\rHOME\rSPEED 100\r", echo_s=1.0).endswith(b"SPEED 100\r\n>>")
        assert term.type("MA 10,90,0,0,0\r", wait_s=0.3, echo_s=1.0) == b"MA 10,90,0,0,0\r\n"  # moved, no prompt yet
        assert rig.model.settled() is False and not rig.model.moving()
        # The checker catches up and finds a contact 0.1 s before the motion's end.
        rig.model.fault_stop("collision", at=rig.model.motion_end_time() - 0.1)
        rig.model.collisions_checked_to = rig.clock.now()
        assert term.until_prompt(2.0) == b"025-COLLISION STOP.\r\n>>"
        assert rig.model.link_deg()[0] < 10.0 - LINK_TOL_DEG  # frozen where it touched
    finally:
        rig.model.collisions_checked_to = None
        term.close()
