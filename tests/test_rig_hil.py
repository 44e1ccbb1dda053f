"""The whole rig through the real drivers: what a host sees matches the rig's ground truth.

Hardware-in-the-loop: the drivers talk over the rig's PTYs and read its MJPEG
streams exactly as they would talk to the robot.
"""

from __future__ import annotations

import json
import math
import os
import random
import select
import signal
import subprocess
import sys
import threading
import time
import urllib.request

import cv2
import numpy as np
import pytest

import drivers
from noviced.robot import open_robot, rig_sections
from simrig.rig import Rig
from simrig.scene import Scene

pytestmark = pytest.mark.hil

IN_VIEW = [0.0, 70.0, -60.0, -100.0, 0.0]  # gripper down, above the table, in both cameras' view


def blob(image: np.ndarray, colour: str) -> tuple[float, float] | None:
    hsv = cv2.cvtColor(image, cv2.COLOR_BGR2HSV)
    hue, sat, val = hsv[..., 0].astype(int), hsv[..., 1], hsv[..., 2]
    if colour == "red":
        mask = ((hue < 8) | (hue > 172)) & (sat > 120) & (val > 60)
    else:
        mask = (abs(hue - 60) < 15) & (sat > 120) & (val > 60)
    # Blobs of 20 pixels and more: not the mixed-colour pixels along a distractor's outline (the
    # teal book's rim against the table reads green, the crimson locker's red). The target is
    # the biggest red blob.
    _, labels, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
    keep = [k for k in range(1, len(stats)) if stats[k, 4] >= 20]
    if colour == "red" and keep:
        keep = [max(keep, key=lambda k: stats[k, 4])]
    ys, xs = np.nonzero(np.isin(labels, keep))
    return (float(xs.mean()), float(ys.mean())) if len(xs) > 20 else None


@pytest.fixture
def docked_rig(tmp_path, request):
    scene = Scene()
    scene.robot.x_mm = 950.0  # the platform's front 20 mm from the table's near edge
    for knob, value in getattr(request, "param", {}).items():  # realism overrides
        setattr(scene.realism, knob, value)
    rig = Rig(scene, time_scale=5.0, workdir=tmp_path / "rig")
    yield rig
    rig.close()


@pytest.fixture
def devices(docked_rig):
    with open_robot(docked_rig.info()) as robot:
        yield robot.base, robot.arm, robot.cameras


def test_frames_after_an_arm_motion_show_the_arm_where_it_stopped(docked_rig, devices):
    _, arm, cameras = devices
    arm.set_speed(100)
    arm.move_to(IN_VIEW)
    first = cameras.grab(after=time.monotonic())
    truth = docked_rig.truth()["image"]
    seen_before = {}
    for side, frame in (("left", first.left), ("right", first.right)):
        seen = blob(frame.image, "green")
        assert seen is not None, f"gripper marker not visible in the {side} image"
        # The finger pads' centroid sits within a few pixels of the true grasp point.
        assert math.dist(seen, truth[side]["gripper"]) < 5.0, (side, seen, truth[side]["gripper"])
        seen_before[side] = seen
    arm.move_joint(1, 6.0)
    second = cameras.grab(after=time.monotonic())
    truth = docked_rig.truth()["image"]
    for side, frame in (("left", second.left), ("right", second.right)):
        seen = blob(frame.image, "green")
        assert seen is not None
        assert math.dist(seen, truth[side]["gripper"]) < 5.0
        assert math.dist(seen, seen_before[side]) > 15.0  # the new pose, not the old frame


# The turn's size is checked against the systematic (UMBmark) model alone: slip off.
@pytest.mark.parametrize("docked_rig", [{"wheel_slip": False}], indirect=True)
def test_frames_after_a_platform_turn_show_the_new_heading(docked_rig, devices):
    base, _, cameras = devices
    base.move(-300.0)  # back off the table before turning
    before = cameras.grab(after=time.monotonic())
    u_before = blob(before.left.image, "red")[0]
    state_before = docked_rig.truth()
    truth_before = state_before["image"]["left"]["target"]
    base.turn(4.0)
    after = cameras.grab(after=time.monotonic())
    truth = docked_rig.truth()
    u_after, v_after = blob(after.left.image, "red")
    assert math.dist((u_after, v_after), truth["image"]["left"]["target"]) < 2.5
    # Turning left moves the scene right in the image (less than 4 deg's worth: the cameras
    # sit behind the turning centre, so they also slide sideways).
    true_shift = truth["image"]["left"]["target"][0] - truth_before[0]
    assert 15.0 < true_shift
    assert u_after - u_before == pytest.approx(true_shift, abs=1.5)
    # The real platform turns a little more than commanded: its effective wheelbase is 337.2 mm, not 340.
    turned = truth["platform"]["pose"]["heading_deg"] - state_before["platform"]["pose"]["heading_deg"]
    assert turned == pytest.approx(4.0 * 340 / 337.2, abs=0.01)


# Echo pacing makes a RAPL-II line slower than the Labmate's frames (0.6 s a command on
# this noisy line against 0.2 s): split the 500 so both finish together.
ARM_COMMANDS, BASE_COMMANDS = 100, 400  # the arm line (echo-paced at 9600 baud) sets the pace


@pytest.mark.slow
def test_commands_on_both_noisy_lines_never_make_a_wrong_motion(tmp_path):
    """1 % of bytes corrupted and 1 % dropped, both directions, both lines: 500 commands."""
    _commands_on_noisy_lines(tmp_path, {"corrupt": 0.01, "drop": 0.01}, ARM_COMMANDS, BASE_COMMANDS)


def test_commands_on_both_lines_in_bursts_of_damage_never_make_a_wrong_motion(tmp_path):
    """Issue 15: damage in bursts of 2 to 6 bytes (bits flipped, bytes dropped or delivered
    twice), a burst beginning at 0.5 % of bytes (about 2 % of bytes damaged, as above), both
    directions, both lines: 200 commands, each done exactly once, none wrong."""
    injected = _commands_on_noisy_lines(tmp_path, {"burst": 0.005, "burst_bytes": 6}, ARM_COMMANDS // 2,
                                        BASE_COMMANDS // 4)
    for name, faults in injected.items():
        assert faults.bursts > 5 and faults.rx_duplicated + faults.tx_duplicated > 0, (name, faults)


def _commands_on_noisy_lines(tmp_path, line_faults: dict[str, float], arm_commands: int, base_commands: int) -> dict:
    """Drive both lines of a rig with ``line_faults`` (``Rig.set_line_faults``) at once; assert no
    wrong or repeated motion; the faults injected, by line."""
    rig = Rig(Scene(), time_scale=20.0, workdir=tmp_path / "rig", frame_sync=False)
    try:
        info = rig.info()
        sections = rig_sections(info)
        base = drivers.open_base(sections["base"])
        arm = drivers.open_arm(sections["arm"])
        try:
            arm.set_speed(100)
            for device in ("labmate", "crsplus"):
                rig.set_line_faults(device, **line_faults)
            results: dict[str, object] = {}

            def drive_arm() -> None:
                rng = random.Random(1)
                expected = arm.commanded()
                for i in range(arm_commands):
                    kind = i % 5
                    # RAPL-II carries two decimals: the expected posture is what the wire can say.
                    if kind == 0:
                        expected = [round(v, 2) for v in
                                    (rng.uniform(-20, 20), rng.uniform(60, 100), rng.uniform(-40, 0), 0.0, 0.0)]
                        arm.move_to(expected)
                    elif kind == 1:
                        deltas = [round(rng.uniform(-2, 2), 2) for _ in range(5)]
                        arm.move_by(deltas)
                        expected = [round(e + d, 2) for e, d in zip(expected, deltas)]
                    elif kind == 2:
                        joint, delta = rng.randint(1, 5), round(rng.uniform(-3, 3), 2)
                        arm.move_joint(joint, delta)
                        expected[joint - 1] = round(expected[joint - 1] + delta, 2)
                    elif kind == 3:
                        assert arm.commanded() == pytest.approx(expected, abs=0.011)
                    else:
                        arm.status()
                    # The controller's own record of what it was told: never a corrupted number, never twice.
                    assert rig.arm.commanded_deg() == pytest.approx(expected, abs=0.011), i
                results["arm"] = arm.link_stats()

            def drive_base() -> None:
                rng = random.Random(2)
                distance = turned = 0.0
                for i in range(base_commands):
                    kind = i % 4
                    if kind == 0:
                        step = rng.choice((-1, 1)) * rng.uniform(5, 20)
                        base.move(step)
                        distance += step
                    elif kind == 1:
                        angle = rng.choice((-1, 1)) * rng.uniform(0.5, 3)
                        base.turn(angle)
                        turned += angle
                    elif kind == 2:
                        base.odometry()
                    else:
                        base.status()
                results["base"] = (base.link_stats(), distance, turned)

            threads = [threading.Thread(target=drive_arm), threading.Thread(target=drive_base)]
            errors: list[BaseException] = []
            for t in threads:
                t.run = _capturing(t.run, errors)  # type: ignore[method-assign]
                t.start()
            for t in threads:
                t.join(timeout=400)
            assert not errors, errors
            assert not any(t.is_alive() for t in threads)

            emulator = rig.emulators["labmate"]
            moves, turns = emulator.commands_executed["MOVE"], emulator.commands_executed["TURN"]
            # Each executed exactly once despite retransmissions.
            assert (moves, turns) == (len(range(0, base_commands, 4)), len(range(1, base_commands, 4)))
            base_stats, _distance, turned = results["base"]
            odo = base.odometry()
            assert math.degrees(odo.heading_rad) == pytest.approx(turned, abs=0.05)
            faults = {name: rig.links[name].faults for name in ("labmate", "crsplus")}
            for name, stats in (("labmate", base_stats), ("crsplus", results["arm"])):
                injected = faults[name]
                assert injected.rx_corrupted + injected.rx_dropped + injected.tx_corrupted + injected.tx_dropped > 50
                assert stats.retransmits > 0, name
            assert base_stats.crc_errors > 0 or base_stats.timeouts > 0
            assert results["arm"].echo_errors > 0
            return faults
        finally:
            arm.close()
            base.close()
    finally:
        rig.close()


def _capturing(run, errors):
    def wrapped() -> None:
        try:
            run()
        except BaseException as exc:  # noqa: BLE001 - reported by the test
            errors.append(exc)
    return wrapped


def test_novice_rig_prints_its_devices_serves_and_cleans_up(tmp_path):
    workdir = tmp_path / "rig"
    proc = subprocess.Popen([sys.executable, "-m", "simrig.cli", "--time-scale", "5", "--workdir", str(workdir)],
                            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    try:
        ready, _, _ = select.select([proc.stdout], [], [], 60)
        assert ready, "no JSON line from novice-rig"
        info = json.loads(proc.stdout.readline())
        assert set(info) >= {"labmate", "crsplus", "cameras", "control"}
        assert set(info["cameras"]) == {"left", "right"}
        for device in ("labmate", "crsplus"):
            assert os.path.realpath(info[device]).startswith("/dev/pts/")
        with urllib.request.urlopen(info["control"] + "/truth", timeout=10) as resp:
            truth = json.loads(resp.read())["result"]
        assert truth["platform"]["pose"]["x_mm"] == 0.0
        with urllib.request.urlopen(info["cameras"]["left"].rsplit("/", 1)[0] + "/", timeout=10) as resp:
            assert resp.status == 200
        with drivers.open_arm(rig_sections(info)["arm"]) as arm:
            assert arm.status().homed
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=20) == 0
        assert not os.path.lexists(info["labmate"]) and not os.path.lexists(info["crsplus"])
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        proc.stdout.close()


def test_the_control_interface_says_when_the_stop_and_the_halt_reached_the_emulators(tmp_path):
    """GET /wire: the emulators' receipt times (time.monotonic()) of the Labmate's STOP frames
    and of the CRS Plus halts (Ctrl-C during a motion, HALT when idle), for e-stop benchmarks."""
    from simrig.control import ControlClient, ControlServer

    rig = Rig(Scene(), time_scale=5.0, workdir=tmp_path / "rig", frame_sync=False)
    server = ControlServer(rig)
    server.start()
    try:
        control = ControlClient(server.url)
        empty = control.request("GET", "/wire")
        assert empty["labmate"]["stop"] == [] and empty["crsplus"]["halt"] == []
        assert empty["platform_moving"] is False and empty["arm_moving"] is False
        info = rig.info()
        sections = rig_sections(info)
        with drivers.open_base(sections["base"]) as base, drivers.open_arm(sections["arm"]) as arm:
            base.move(-2000.0, wait=False)
            assert control.request("GET", "/wire")["platform_moving"] is True
            # Under way first (a stop sent at once left it 13-45 mm out, so the check below of
            # where it stopped failed by timing alone): the still pose is one it drove to.
            deadline = time.monotonic() + 5.0
            while control.request("GET", "/wire")["platform_pose"]["x_mm"] > -60.0 and time.monotonic() < deadline:
                time.sleep(0.005)
            sent = time.monotonic()
            base.stop()
            answered = time.monotonic()
            stops = control.request("GET", "/wire")["labmate"]["stop"]
            assert len(stops) == 1 and sent <= stops[0] <= answered
            # The STOP brakes (from at most 200 mm/s at the stop deceleration: 0.1 s robot, 20 ms
            # wall) rather than stopping dead: braking now, and still once it has stopped.
            assert rig.base.time_to_complete() <= 200.0 / rig.base.params.stop_decel_mm_s2 + 1e-9
            deadline = time.monotonic() + 2.0
            while control.request("GET", "/wire")["platform_moving"] and time.monotonic() < deadline:
                time.sleep(0.005)
            assert control.request("GET", "/wire")["platform_moving"] is False
            # Its true pose, read without rendering: where /truth says it stopped.
            still = control.request("GET", "/wire")["platform_pose"]
            truth = rig.truth()["platform"]["pose"]
            assert still == truth and still["x_mm"] < -50.0, (still, truth)

            arm.set_speed(10)
            model_halts: list[float] = []
            halt_model = rig.arm.halt

            def counted_halt() -> None:
                model_halts.append(time.monotonic())
                halt_model()

            rig.arm.halt = counted_halt  # the emulator's view of the arm model
            errors: list[BaseException] = []
            mover = threading.Thread(target=_capturing(lambda: arm.move_to([40.0, 100.0, -90.0, -60.0, 0.0]), errors))
            mover.start()
            try:
                while not control.request("GET", "/wire")["arm_moving"] and mover.is_alive():
                    time.sleep(0.01)
                sent = time.monotonic()
                arm.halt()
            finally:
                mover.join(30)
            halts = control.request("GET", "/wire")["crsplus"]["halt"]
            assert halts and halts[0]["how"] == "ctrl-c motion" and sent <= halts[0]["t"] <= time.monotonic()
            assert not rig.arm.moving()
            # The driver sends Ctrl-C three times (and again until the prompt); the controller
            # halts once, so the repeats cannot keep restarting the settling.
            assert len([h for h in halts if h["how"] == "ctrl-c motion"]) >= 2
            assert len(model_halts) == 1 and rig.emulators["crsplus"].halts == 1, halts
            assert [type(e).__name__ for e in errors] == ["DeviceError"]  # 023 MOTION HALTED

            sent = time.monotonic()
            arm.halt()  # idle: a HALT line
            after = control.request("GET", "/wire")
            assert after["crsplus"]["halt"][-1]["how"] == "HALT idle"
            assert sent <= after["crsplus"]["halt"][-1]["t"] <= after["now_s"]
    finally:
        server.close()
        rig.close()


def test_truth_lists_the_distractors_in_view(docked_rig):
    distractors = docked_rig.truth()["distractors"]
    assert {d["name"] for d in distractors} == {"orange cup", "green book", "yellow floor tape", "red locker"}
    on_table = [d for d in distractors if d["name"] in ("orange cup", "green book")]
    # Docked at the standard table: the cup and the book on its top are in both cameras' view.
    assert all(d["image"][side]["in_view"] for d in on_table for side in ("left", "right")), on_table
