"""Hardware-in-the-loop tests of ``LabmateBase`` against the rig's Labmate emulator.

The real driver opens the emulated line by its PTY symlink (or a ``spy://`` URL),
at 9600 baud with the line timing modelled by ``PtyLink``; the emulator drives a
``BaseModel`` whose ground truth (true pose, executed-command counters, injected
faults) is what the assertions compare against. No PyBullet is needed.

Covered: the connect handshake and every command; moves and turns against the
true pose; the UMBmark 4 m square drifting as the model's geometry errors
predict; the device watchdog; limits refused before any byte is sent; firmware
NAKs and latched faults; exactly-once motion on a lossy line (500 commands);
retransmission without reply; unplug / replug / reconnect; spy:// tracing.
"""

from __future__ import annotations

import math
import random
import re
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import pytest
import serial

from drivers import DeviceError, Disconnected, DriverError, DriverTimeout, LimitViolation
from drivers.interfaces import BaseLimits
from drivers.labmate import LabmateBase, codec
from simrig.clock import SimClock
from simrig.labmate_emu import LabmateEmulator
from simrig.models import BaseModel, BaseParams
from simrig.pty_link import PtyLink
from simrig.scene import Realism

pytestmark = pytest.mark.hil

ERR_OUT_OF_RANGE = 3  # docs/protocols/labmate.md, "Error codes"
ERR_FAULT_ACTIVE = 4


@dataclass
class Rig:
    link: PtyLink
    clock: SimClock
    base: BaseModel
    emulator: LabmateEmulator

    @property
    def path(self) -> str:
        return self.link.link_path


class Lab:
    """Builds rigs and drivers for one test and closes all of them afterwards."""

    def __init__(self, directory: Path) -> None:
        self.directory = directory
        self.rigs: list[Rig] = []
        self.drivers: list[LabmateBase] = []

    def rig(self, time_scale: float = 20.0, seed: int = 1, realism: Realism | None = None) -> Rig:
        """A line and a platform built as a scene's ``[realism]`` builds it (default: all on)."""
        link = PtyLink(str(self.directory / f"labmate{len(self.rigs)}"), 9600, seed=seed)
        clock = SimClock(time_scale)
        base = BaseModel(clock, BaseParams.from_realism(realism or Realism()), seed=seed)
        emulator = LabmateEmulator(link, base, clock)
        emulator.start()
        rig = Rig(link, clock, base, emulator)
        self.rigs.append(rig)
        return rig

    def open(self, target: Rig | str, **options: object) -> LabmateBase:
        url = target.path if isinstance(target, Rig) else target
        driver = LabmateBase.open(url, **options)  # type: ignore[arg-type]
        self.drivers.append(driver)
        return driver

    def close(self) -> None:
        for driver in self.drivers:
            driver.close()
        for rig in self.rigs:
            rig.emulator.close()
            rig.link.close()


@pytest.fixture
def lab(tmp_path: Path):
    lab = Lab(tmp_path)
    yield lab
    lab.close()


@pytest.fixture
def rig(lab: Lab) -> Rig:
    return lab.rig()


class ManualClock:
    """A clock the test advances by hand: replays a command list through a fresh BaseModel."""

    def __init__(self) -> None:
        self.t = 0.0

    def now(self) -> float:
        return self.t


def replay(commands: list[tuple[str, float, float]], realism: Realism | None = None, seed: int = 1) -> BaseModel:
    """The model after running (kind, amount, rate) moves (mm, mm/s) / turns (deg, deg/s) to
    completion, built as ``Lab.rig(seed=seed, realism=realism)`` builds its platform (the same
    seed draws the same slip for the same commands)."""
    clock = ManualClock()
    model = BaseModel(clock, BaseParams.from_realism(realism or Realism()), seed=seed)  # type: ignore[arg-type]
    for kind, amount, rate in commands:
        if kind == "move":
            clock.t += model.move(amount, rate)
        else:
            clock.t += model.turn(math.radians(amount), math.radians(rate))
        clock.t += 0.01
    return model


def run_in_thread(action) -> tuple[threading.Thread, list[BaseException]]:
    errors: list[BaseException] = []

    def target() -> None:
        try:
            action()
        except BaseException as exc:  # noqa: BLE001 - handed to the test thread
            errors.append(exc)

    thread = threading.Thread(target=target, name="test-motion")
    thread.start()
    return thread, errors


def wait_for(condition, timeout_s: float = 5.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > deadline:
            raise AssertionError("condition not reached")
        time.sleep(0.005)


# -- handshake and every command -----------------------------------------------------------


def test_handshake_configures_the_firmware_and_every_command_works(lab: Lab, rig: Rig) -> None:
    # A generous reply slack: this test counts the exchanges of a clean line, and the emulator,
    # a thread of this process on a shared host, can answer later than the 80 ms default
    # (CI once saw one resend here, a late reply the device rightly took as a duplicate).
    base = lab.open(rig, ticks_per_mm=20.0, wheelbase_mm=338.5, watchdog_s=0.75, reply_timeout_s=1.0)
    assert base.firmware is not None and base.firmware.protocol_version == 1
    assert base.firmware.max_linear_mm_s == 600 and base.firmware.max_angular_deg_s == 120.0
    # SET_GEOMETRY reached BaseModel.configure, SET_WATCHDOG the firmware.
    assert rig.base.params.nominal_wheelbase_mm == 338.5 and rig.base.params.ticks_per_mm == 20.0
    assert rig.emulator.watchdog_s == 0.75

    status = base.status()
    assert not status.moving and status.faults == () and not status.watchdog_tripped
    assert status.battery_v == pytest.approx(25.2, abs=0.01)
    odometry = base.odometry()
    assert (odometry.x_mm, odometry.y_mm, odometry.heading_rad) == (0.0, 0.0, 0.0)
    assert odometry.timestamp_s == pytest.approx(rig.clock.now(), abs=1.0)

    base.move(100.0)
    base.turn(30.0)
    base.move(-50.0, speed_mm_s=100.0, wait=False)
    base.turn(-10.0, speed_deg_s=20.0, wait=False)
    base.set_velocity(50.0, 5.0)
    assert rig.base.in_velocity_mode() and base.status().moving
    base.stop()
    assert not base.status().moving and not rig.base.moving()
    base.clear_faults()

    executed = rig.emulator.counters().commands_executed
    for command in ("HELLO", "SET_GEOMETRY", "SET_WATCHDOG", "GET_STATUS", "GET_ODOMETRY", "MOVE", "TURN",
                    "SET_VELOCITY", "STOP", "CLEAR_FAULTS"):
        assert executed.get(command, 0) >= 1, command
    assert executed["MOVE"] == 2 and executed["TURN"] == 2
    stats = base.link_stats()
    assert stats.frames_sent == stats.frames_received and stats.retransmits == 0 and stats.crc_errors == 0
    assert 0 < stats.rtt_mean_s <= stats.rtt_max_s


NO_SLIP = Realism(wheel_slip=False)  # for the tests of the exact systematic (UMBmark) model


def test_move_and_turn_change_the_true_pose_as_commanded(lab: Lab) -> None:
    rig = lab.rig(realism=NO_SLIP)
    base = lab.open(rig)
    base.move(500.0, speed_mm_s=250.0)
    x, y, heading = rig.base.true_pose()
    # Straight moves: the mean wheel diameter is nominal, so the distance is exact;
    # the 1.00121 diameter ratio curves the path slightly (~0.45 mm over 500 mm).
    assert x == pytest.approx(500.0, abs=1.0) and abs(y) < 1.0 and abs(heading) < 0.005
    assert base.odometry().x_mm == pytest.approx(500.0, abs=0.1)

    base.turn(90.0, speed_deg_s=45.0)
    # Turns run by odometry with the nominal 340 mm wheelbase; the real one is 337.2 mm.
    expected_turn = math.radians(90.0) * 340.0 / 337.2
    assert rig.base.true_pose()[2] - heading == pytest.approx(expected_turn, abs=math.radians(0.05))
    assert base.odometry().heading_rad == pytest.approx(math.pi / 2, abs=2e-4)

    base.move(-200.0)
    base.turn(-45.0)
    commands = [("move", 500.0, 250.0), ("turn", 90.0, 45.0), ("move", -200.0, 200.0), ("turn", -45.0, 45.0)]
    expected = replay(commands, NO_SLIP).true_pose()
    assert rig.base.true_pose() == pytest.approx(expected, abs=0.5)  # mm, mm, rad: identical physics
    odometry = base.odometry()
    assert (odometry.x_mm, odometry.y_mm) == pytest.approx((500.0, -200.0), abs=0.2)
    assert odometry.heading_rad == pytest.approx(math.radians(45.0), abs=2e-4)


def test_umbmark_square_drifts_as_the_model_predicts(lab: Lab) -> None:
    """UMBmark (Borenstein & Feng): drive a 4 m x 4 m square by odometry, CW and CCW,
    and measure the return-position error (odometry vs ground truth).

    The expected error is computed by replaying the same commands through the
    model; the HIL run must match it within 2 mm (odometry quantisation 0.1 mm,
    identical closed-form physics). For the model's Labmate geometry errors
    (wheelbase 337.2 vs 340 mm, diameter ratio 1.00121) the worse direction
    errs by about 300 mm, Borenstein's ~310 mm.
    """
    errors = {}
    for direction, sign in (("cw", -1.0), ("ccw", 1.0)):
        rig = lab.rig(time_scale=100.0, realism=NO_SLIP)  # the systematic error alone
        base = lab.open(rig, limits=BaseLimits(max_linear_mm_s=500.0, max_angular_deg_s=90.0))
        commands = []
        for _ in range(4):
            base.move(4000.0, speed_mm_s=400.0)
            base.turn(sign * 90.0, speed_deg_s=90.0)
            commands += [("move", 4000.0, 400.0), ("turn", sign * 90.0, 90.0)]
        odometry = base.odometry()
        true_x, true_y, _ = rig.base.true_pose()
        measured = math.hypot(true_x - odometry.x_mm, true_y - odometry.y_mm)
        model = replay(commands, NO_SLIP)
        model_odometry, model_truth = model.odometry(), model.true_pose()
        expected = math.hypot(model_truth[0] - model_odometry[0], model_truth[1] - model_odometry[1])
        assert measured == pytest.approx(expected, abs=2.0), direction
        assert math.hypot(odometry.x_mm, odometry.y_mm) < 1.0  # odometry believes it came home
        errors[direction] = measured
    worse = max(errors.values())
    assert 250.0 < worse < 360.0, errors
    assert errors["ccw"] > errors["cw"]


# -- watchdog -------------------------------------------------------------------------------


def test_device_watchdog_stops_a_silent_host(lab: Lab, rig: Rig) -> None:
    base = lab.open(rig, watchdog_s=0.5)
    base.set_velocity(100.0, 0.0)
    # Any valid frame feeds the watchdog: keep talking for longer than its timeout.
    until = time.monotonic() + 1.0
    while time.monotonic() < until:
        status = base.status()
        assert status.moving and not status.watchdog_tripped
    # Now go silent (wall time: the watchdog guards the link, which the sim clock does not scale).
    time.sleep(1.5)
    status = base.status()
    assert not status.moving and status.watchdog_tripped and "watchdog" in status.faults
    assert rig.emulator.counters().watchdog_trips == 1
    frozen = rig.base.true_pose()
    time.sleep(0.05)
    assert rig.base.true_pose() == frozen
    # A WATCHDOG trip alone does not block motion: the next velocity command clears it.
    base.set_velocity(50.0, 0.0)
    status = base.status()
    assert status.moving and status.faults == ()
    base.stop()


def test_watchdog_can_be_disabled(lab: Lab, rig: Rig) -> None:
    lab.open(rig, watchdog_s=0.0)
    assert rig.emulator.watchdog_s == 0.0


# -- limits, NAKs, faults ------------------------------------------------------------------------


def test_out_of_limit_commands_raise_and_send_nothing(lab: Lab, rig: Rig) -> None:
    base = lab.open(rig)  # default BaseLimits: 5000 mm, 500 mm/s, 360 deg, 90 deg/s
    base.status()
    before_bytes = rig.emulator.counters().bytes_received
    before_sent = base.link_stats().frames_sent
    refused = [
        lambda: base.move(5000.5),
        lambda: base.move(-6000.0),
        lambda: base.move(100.0, speed_mm_s=501.0),
        lambda: base.move(100.0, speed_mm_s=0.0),
        lambda: base.move(100.0, speed_mm_s=-50.0),
        lambda: base.move(100.0, speed_mm_s=0.2),  # rounds to 0 mm/s on the wire
        lambda: base.move(math.nan),
        lambda: base.turn(361.0),
        lambda: base.turn(10.0, speed_deg_s=91.0),
        lambda: base.turn(10.0, speed_deg_s=0.0),
        lambda: base.set_velocity(501.0, 0.0),
        lambda: base.set_velocity(0.0, -90.5),
        lambda: base.set_velocity(math.inf, 0.0),
    ]
    for command in refused:
        with pytest.raises(LimitViolation):
            command()
    time.sleep(0.05)  # the emulator polls its line every 5 ms: any stray byte would have been counted
    assert rig.emulator.counters().bytes_received == before_bytes
    assert base.link_stats().frames_sent == before_sent
    # Limits wider than a wire field: the codec refuses (40000 centideg/s does not fit an int16).
    wide = lab.open(rig, limits=BaseLimits(max_angular_deg_s=1000.0))
    wide_sent = wide.link_stats().frames_sent
    before_bytes = rig.emulator.counters().bytes_received
    with pytest.raises(LimitViolation):
        wide.set_velocity(0.0, 400.0)
    # Bad configuration fails before the port is even opened.
    with pytest.raises(LimitViolation):
        LabmateBase.open(rig.path, watchdog_s=100.0)
    with pytest.raises(LimitViolation):
        LabmateBase.open(rig.path, default_speed_mm_s=900.0)
    time.sleep(0.05)  # the emulator polls its line every 5 ms: any stray byte would have been counted
    assert rig.emulator.counters().bytes_received == before_bytes
    assert base.link_stats().frames_sent == before_sent and wide.link_stats().frames_sent == wide_sent
    assert not rig.base.moving()


def test_firmware_limits_come_back_as_device_errors(lab: Lab, rig: Rig, caplog: pytest.LogCaptureFixture) -> None:
    # Host limits above the firmware's (600 mm/s): the driver warns at connect, the device NAKs.
    base = lab.open(rig, limits=BaseLimits(max_linear_mm_s=1000.0))
    assert "exceed the firmware" in caplog.text
    with pytest.raises(DeviceError) as refused:
        base.move(100.0, speed_mm_s=800.0)
    assert refused.value.device == "labmate" and refused.value.code == ERR_OUT_OF_RANGE
    assert "OUT_OF_RANGE" in refused.value.text and "speed" in refused.value.text
    counters = rig.emulator.counters()
    assert counters.naks_sent == {"OUT_OF_RANGE": 1} and "MOVE" not in counters.commands_executed
    assert rig.base.true_pose() == (0.0, 0.0, 0.0)


def test_a_fault_latched_after_a_motion_ended_is_named_when_the_next_is_refused(lab: Lab, rig: Rig) -> None:
    """A bumper switch can close as the platform comes to rest against the table, after its
    move was reported complete: the next motion's refusal says it was the bumper."""
    base = lab.open(rig)
    base.move(20.0)
    rig.base.fault_stop("bumper")
    with pytest.raises(DeviceError) as refused:
        base.turn(5.0)
    assert refused.value.faults == ("bumper",) and refused.value.code == ERR_FAULT_ACTIVE
    with pytest.raises(DeviceError) as refused:
        base.set_velocity(50.0, 0.0)
    assert refused.value.faults == ("bumper",)
    base.clear_faults()
    base.turn(5.0)


def test_latched_fault_blocks_motion_until_cleared(lab: Lab, rig: Rig) -> None:
    base = lab.open(rig)
    thread, errors = run_in_thread(lambda: base.move(2000.0, speed_mm_s=100.0))  # 20 s robot, 1 s wall
    wait_for(rig.base.moving)
    rig.base.fault_stop("bumper")
    thread.join(10.0)
    assert not thread.is_alive()
    assert len(errors) == 1 and isinstance(errors[0], DeviceError) and "bumper" in errors[0].text
    assert errors[0].faults == ("bumper",)
    assert base.status().faults == ("bumper",)
    with pytest.raises(DeviceError) as blocked:
        base.move(10.0)
    # The refusal names the latched fault, as a motion ended by it does.
    assert blocked.value.code == ERR_FAULT_ACTIVE and blocked.value.faults == ("bumper",)
    assert "latched: bumper" in blocked.value.text
    base.clear_faults()
    base.move(10.0)
    assert base.status().faults == ()


def test_stop_from_another_thread_ends_a_waiting_move(lab: Lab, rig: Rig) -> None:
    base = lab.open(rig)
    thread, errors = run_in_thread(lambda: base.move(2000.0, speed_mm_s=100.0))
    wait_for(rig.base.moving)
    base.stop()
    thread.join(10.0)
    assert not thread.is_alive() and errors == []
    assert not rig.base.moving() and 0.0 < rig.base.true_pose()[0] < 1900.0


def test_wire_level_duplicates_hello_and_naks(lab: Lab, rig: Rig) -> None:
    """Raw frames on the line (no driver): what the device answers, executes and ignores."""
    port = serial.serial_for_url(rig.path, baudrate=9600, timeout=0.01)
    decoder = codec.FrameDecoder()

    def send(frame: bytes, replies: int = 1) -> list[codec.Frame]:
        port.write(frame)
        received: list[codec.Frame] = []
        deadline = time.monotonic() + (0.5 if replies else 0.15)
        while time.monotonic() < deadline and len(received) < max(replies, 1):
            received += decoder.feed(port.read(64))
        return received

    try:
        move = codec.encode_request(5, codec.Move.from_units(10.0, 100.0))
        [first] = send(move)
        assert first.seq == 5 and first.command == codec.Command.MOVE | codec.REPLY_FLAG
        [repeat] = send(move)
        assert repeat == first  # the remembered reply, byte for byte
        assert rig.emulator.counters().commands_executed["MOVE"] == 1
        assert rig.emulator.counters().duplicates_suppressed == 1
        [hello] = send(codec.encode_request(6, codec.Hello()))
        assert codec.decode_reply(codec.Command.HELLO, hello).protocol_version == 1
        send(move)  # after HELLO the same frame is a new request
        assert rig.emulator.counters().commands_executed["MOVE"] == 2

        [unknown] = send(codec.encode_frame(7, 0x55))
        assert codec.decode_reply(0x55, unknown) == codec.Nak(0x55, codec.ErrorCode.UNKNOWN_COMMAND, 0)
        [short] = send(codec.encode_frame(8, codec.Command.MOVE, b"\x01\x02\x03"))
        assert codec.decode_reply(codec.Command.MOVE, short).code == codec.ErrorCode.BAD_LENGTH
        [too_fast] = send(codec.encode_request(9, codec.Turn(100, 20000)))  # 200 deg/s > 120 deg/s firmware max
        assert codec.decode_reply(codec.Command.TURN, too_fast) == codec.Nak(
            codec.Command.TURN, codec.ErrorCode.OUT_OF_RANGE, 2
        )
        damaged = bytearray(codec.encode_request(10, codec.GetStatus()))
        damaged[4] ^= 0x40
        assert send(bytes(damaged), replies=0) == []  # a bad CRC is never answered
        assert rig.emulator.counters().crc_errors == 1
        # A LEN promising more than was sent, then silence: the gap rule frees the receiver.
        port.write(b"\xfa\xfb\x22\x0b\x21")
        time.sleep(0.05)
        [status] = send(codec.encode_request(11, codec.GetStatus()))
        assert status.seq == 11 and rig.emulator.counters().framing_errors >= 1
    finally:
        port.close()


# -- lossy line ---------------------------------------------------------------------------------


def test_a_reply_that_never_comes_is_retransmitted_but_never_re_executed(lab: Lab, rig: Rig) -> None:
    base = lab.open(rig, max_retries=2, reply_timeout_s=0.03)
    rig.link.set_faults(drop=1.0, direction="tx")  # the device hears everything, the host hears nothing
    with pytest.raises(DriverTimeout, match="MOVE"):
        base.move(10.0, wait=False)
    rig.link.set_faults(drop=0.0)
    base.status()  # a clean exchange: the emulator has handled everything sent before it
    counters = rig.emulator.counters()
    assert counters.commands_executed["MOVE"] == 1
    stats = base.link_stats()
    # The MOVE was sent 3 times; on a loaded machine the clean status exchange, with only
    # 30 ms of slack, may need a retransmission of its own. Every retransmission the device
    # heard is a duplicate it answered from memory without executing it.
    assert counters.duplicates_suppressed == stats.retransmits >= 2
    assert stats.timeouts == stats.retransmits + 1
    assert base.odometry().x_mm == pytest.approx(10.0, abs=0.1)


@pytest.mark.slow
def test_500_commands_on_a_lossy_line_all_complete_and_move_exactly_once(lab: Lab) -> None:
    """1 % of bytes corrupted and 1 % dropped, both directions: about every other
    exchange loses a frame. Every command must complete, every MOVE/TURN must
    run exactly once (emulator counters), and the final pose must be the sum
    of the commands. Moves are small and mostly sent with wait=False: at time
    scale 40 each ends within ~12 ms of wall time (ramps included), while the next command cannot
    reach the device sooner than the ~20 ms the reply and the next request take
    on a 9600 baud line, so none pre-empts the previous one.
    """
    rig = lab.rig(time_scale=40.0, seed=11)
    # A short reply slack keeps the test quick; a generous retry budget makes a
    # DriverTimeout (~0.45^31 per exchange) practically impossible.
    base = lab.open(rig, reply_timeout_s=0.03, max_retries=30)
    rig.link.set_faults(corrupt=0.01, drop=0.01, direction="both")
    rng = random.Random(5)
    x = y = heading = 0.0
    motions: list[tuple[str, float, float]] = []
    moves = turns = 0
    for index in range(500):
        kind = rng.choices(("move", "turn", "odometry", "status"), weights=(3, 3, 2, 2))[0]
        wait = index % 5 == 0
        if kind == "move":
            distance = rng.choice((-1, 1)) * rng.randint(5, 20)
            base.move(float(distance), wait=wait)
            motions.append(("move", float(distance), base.default_speed_mm_s))
            x += distance * math.cos(heading)
            y += distance * math.sin(heading)
            moves += 1
        elif kind == "turn":
            angle = rng.choice((-1, 1)) * rng.randint(2, 10)
            base.turn(float(angle), wait=wait)
            motions.append(("turn", float(angle), base.default_turn_deg_s))
            heading += math.radians(angle)
            turns += 1
        elif kind == "odometry":
            base.odometry()
        else:
            base.status()
    rig.link.set_faults(corrupt=0.0, drop=0.0)
    base.move(0.0)  # waits: the last motion has finished
    odometry = base.odometry()
    counters = rig.emulator.counters()
    stats = base.link_stats()
    faults = rig.link.faults

    assert counters.commands_executed["MOVE"] == moves + 1
    assert counters.commands_executed["TURN"] == turns
    assert (odometry.x_mm, odometry.y_mm) == pytest.approx((x, y), abs=0.5)
    assert odometry.heading_rad == pytest.approx(heading, abs=2e-4)
    # Slip on: the same seed draws the same slip for the same motions, each executed once.
    assert rig.base.true_pose() == pytest.approx(replay(motions, seed=11).true_pose(), abs=0.5)

    # The line really was lossy, in both directions, and the driver saw it.
    assert faults.rx_corrupted + faults.rx_dropped > 0 and faults.tx_corrupted + faults.tx_dropped > 0
    assert counters.crc_errors + counters.framing_errors > 0  # requests the device had to discard
    assert stats.retransmits > 0 and stats.timeouts > 0 and stats.crc_errors > 0
    # A damaged reply costs at most two decoder errors (its own, and a false start inside it).
    assert stats.crc_errors <= 2 * (faults.tx_corrupted + faults.tx_dropped)
    # Lost replies made the host repeat executed requests; the device answered
    # them from memory (each such duplicate is one of the driver's retransmissions).
    assert 0 < counters.duplicates_suppressed <= stats.retransmits


def _moves_turns_and_statuses(base: LabmateBase, commands: int, period: int) -> tuple[int, int, float]:
    """``commands`` commands without waiting, in turn a 10 mm MOVE, a 3-degree TURN and, for the
    rest of each ``period``, GET_STATUS; the MOVEs and TURNs sent and the heading they add up to."""
    moves = turns = 0
    for index in range(commands):
        if index % period == 0:
            base.move(10.0, wait=False)
            moves += 1
        elif index % period == 1:
            base.turn(3.0, wait=False)
            turns += 1
        else:
            base.status()
    return moves, turns, math.radians(3.0) * turns


@pytest.mark.slow
def test_on_a_line_that_damages_most_frames_the_resends_grow_with_its_measured_quality(lab: Lab) -> None:
    """5 % of bytes corrupted and 5 % dropped, both directions: about nine exchanges in ten lose a
    frame, so the configured 16 resends fail an exchange about one time in nine and a job of
    exchanges could not finish. The driver measures the line and resends as often as it needs:
    every command completes, each motion runs exactly once. A silent device still counts as lost
    after the configured resends (test_a_reply_that_never_comes_is_retransmitted_but_never_re_executed)."""
    rig = lab.rig(time_scale=40.0, seed=12)
    base = lab.open(rig, reply_timeout_s=0.03)
    assert base.max_retries == 16
    rig.link.set_faults(corrupt=0.05, drop=0.05, direction="both")
    moves, turns, heading = _moves_turns_and_statuses(base, 24, period=4)
    rig.link.set_faults(corrupt=0.0, drop=0.0)
    base.move(0.0)  # waits: the last motion has finished
    counters = rig.emulator.counters()
    stats = base.link_stats()
    assert counters.commands_executed["MOVE"] == moves + 1
    assert counters.commands_executed["TURN"] == turns
    assert base.odometry().heading_rad == pytest.approx(heading, abs=2e-4)
    # Some exchange needed more than the configured 17 attempts: the budget grew.
    assert stats.retransmits > 24 * 3 and stats.crc_errors > 0
    assert stats.most_attempts > 17 and stats.quality < 0.5


@pytest.mark.slow
def test_a_device_whose_requests_the_line_damages_is_given_as_long_as_a_live_one_needs(lab: Lab) -> None:
    """7 % of the bytes to the device corrupted and 7 % dropped, the replies clean: the device
    answers only the requests it receives intact (a 14-byte MOVE one time in eight), so a live
    device is silent for 17 attempts in a row about once in eleven MOVEs, and the configured 16
    resends failed jobs at 5 % line noise. The driver gives a silent exchange as many attempts as
    a live device on this line needs to be heard: every command completes, each motion runs
    once. A device that is then lost still counts as lost, and its silence does not lengthen
    the wait for the next exchange."""
    rig = lab.rig(time_scale=40.0, seed=13)
    base = lab.open(rig, reply_timeout_s=0.03)
    assert base.max_retries == 16
    rig.link.set_faults(corrupt=0.07, drop=0.07, direction="rx")
    moves, turns, heading = _moves_turns_and_statuses(base, 48, period=3)
    stats = base.link_stats()
    # Replies were never damaged, so every attempt past the 17th was one of a silent run.
    assert stats.crc_errors == 0 and stats.most_attempts > 17

    rig.link.set_faults(drop=1.0, direction="tx")  # the device is lost to the host
    counts = []
    for _ in range(2):
        with pytest.raises(DriverTimeout, match="GET_STATUS") as lost:
            base.status()
        counts.append(int(re.search(r"after (\d+) attempts", str(lost.value)).group(1)))
    assert 17 < counts[0] == counts[1] <= 17 * 10

    rig.link.set_faults(corrupt=0.0, drop=0.0)
    base.move(0.0)  # waits: the last motion has finished
    counters = rig.emulator.counters()
    assert counters.commands_executed["MOVE"] == moves + 1
    assert counters.commands_executed["TURN"] == turns
    assert base.odometry().heading_rad == pytest.approx(heading, abs=2e-4)


# -- unplug, replug, spy --------------------------------------------------------------------------


def test_unplug_mid_session_then_replug_reconnects(lab: Lab, rig: Rig) -> None:
    base = lab.open(rig)
    thread, errors = run_in_thread(lambda: base.move(2000.0, speed_mm_s=100.0))
    wait_for(rig.base.moving)
    rig.link.unplug()
    thread.join(10.0)
    assert not thread.is_alive()
    assert len(errors) == 1 and isinstance(errors[0], Disconnected)
    with pytest.raises(Disconnected):
        base.status()  # the one reopen attempt fails: the symlink is gone
    rig.link.replug()
    base.stop()  # reopens, re-runs the handshake, then stops the still-running move
    assert not base.status().moving
    base.move(10.0)
    assert base.link_stats().reconnects == 1
    assert rig.emulator.counters().commands_executed["HELLO"] == 2


def test_reconnect_waits_for_the_device_to_come_back(lab: Lab, rig: Rig) -> None:
    base = lab.open(rig)
    rig.link.unplug()
    replug = threading.Timer(0.3, rig.link.replug)
    replug.start()
    try:
        base.reconnect(timeout_s=5.0)
    finally:
        replug.join()
    assert base.status().faults == ()
    assert base.link_stats().reconnects == 1
    rig.link.unplug()
    with pytest.raises(Disconnected):
        base.reconnect(timeout_s=0.2)
    rig.link.replug()
    base.reconnect(timeout_s=2.0)
    assert base.link_stats().reconnects == 2


def test_closed_driver_refuses_calls(lab: Lab, rig: Rig) -> None:
    base = lab.open(rig)
    base.close()
    with pytest.raises(Disconnected):
        base.status()
    with pytest.raises(DriverError):
        base.reconnect(timeout_s=0.1)


def test_spy_url_traces_the_wire(lab: Lab, rig: Rig, tmp_path: Path) -> None:
    trace = tmp_path / "labmate-trace.txt"
    base = lab.open(f"spy://{rig.path}?file={trace}")
    assert base.status().faults == ()
    base.close()
    text = trace.read_text().upper()
    assert "FA FB" in text and text.count("TX") >= 4 and text.count("RX") >= 4


# -- the stop ---------------------------------------------------------------------------------
def test_a_stop_goes_on_the_wire_while_another_exchange_holds_the_line(lab: Lab, rig: Rig) -> None:
    base = lab.open(rig, reply_timeout_s=0.2, max_retries=30)
    base.move(3000.0, speed_mm_s=100.0, wait=False)
    wait_for(rig.base.moving)
    rig.link.set_faults(drop=1.0, direction="tx")  # no reply reaches the host: the poll keeps the line
    poller, poll_errors = run_in_thread(base.status)
    time.sleep(0.3)
    stopper, stop_errors = run_in_thread(base.stop)
    wait_for(lambda: rig.emulator.wire_receipts()["stop"])
    # The STOP brakes at the stop deceleration (100 mm/s: 50 ms robot, 2.5 ms wall), no longer dead.
    assert rig.base.time_to_complete() <= 100.0 / rig.base.params.stop_decel_mm_s2 + 1e-9
    wait_for(lambda: not rig.base.moving(), timeout_s=1.0)
    assert poller.is_alive() and stopper.is_alive()  # the STOP went out while the poll held the line
    rig.link.set_faults()
    stopper.join(10.0)
    poller.join(10.0)
    assert not stop_errors and not poll_errors
    assert not base.status().moving and rig.emulator.counters().commands_executed["STOP"] >= 1


def test_a_motion_is_never_sent_again_after_a_stop(lab: Lab, rig: Rig) -> None:
    base = lab.open(rig, reply_timeout_s=0.2, max_retries=30)
    rig.link.set_faults(drop=1.0, direction="tx")  # the MOVE is executed, its acknowledgement lost
    mover, move_errors = run_in_thread(lambda: base.move(3000.0, speed_mm_s=100.0, wait=False))
    wait_for(rig.base.moving)
    stopper, stop_errors = run_in_thread(base.stop)
    wait_for(lambda: rig.emulator.wire_receipts()["stop"])
    rig.link.set_faults()
    mover.join(10.0)
    stopper.join(10.0)
    assert not stop_errors
    assert len(move_errors) == 1 and isinstance(move_errors[0], DriverTimeout), move_errors
    assert "before a STOP" in str(move_errors[0])
    time.sleep(0.2)
    assert not rig.base.moving() and rig.emulator.counters().commands_executed["MOVE"] == 1
