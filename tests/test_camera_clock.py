"""The rig's cameras on their own clock, read through the real drivers.

Frames are captured at a fixed rate in robot time, each stamped with its exposure
time and delivered a capture delay later through a ring of buffers per stream; the
arm's prompt does not wait for them. These tests check that the timestamps show the
rate and the delay, that an undrained stream hands out old frames, that a frame
taken mid-motion shows the motion, and that a late or queued frame never reaches a
decision (``Robot.look``, ``grab(after=t)``) as a fresh one: rig truth says what
each frame shows.
"""

from __future__ import annotations

import math
import socket
import threading
import time

import numpy as np
import pytest

from drivers.camera import grabber as grabber_module
from noviced.robot import open_robot
from noviced.vision import Vision
from simrig.camera_server import BOUNDARY
from simrig.rig import Rig
from simrig.scene import Scene

pytestmark = pytest.mark.hil

IN_VIEW = [0.0, 70.0, -60.0, -100.0, 0.0]  # gripper down, above the table, in both cameras' view
TURNED = [8.0, 70.0, -60.0, -100.0, 0.0]  # the same, the waist turned: the gripper moves across the images


def docked_scene() -> Scene:
    scene = Scene()
    scene.robot.x_mm = 950.0  # the platform's front 20 mm from the table's near edge
    return scene


def green_blob(image: np.ndarray) -> tuple[float, float] | None:
    """The gripper G as the product's vision finds it (the pads' midpoint), distractors and all."""
    gripper = Vision().features(image).gripper
    return None if gripper is None else (float(gripper[0]), float(gripper[1]))


class RawStream:
    """A bare MJPEG client: reads one part when asked, and nothing in between."""

    def __init__(self, port: int, name: str, receive_buffer: int | None = None) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        if receive_buffer is not None:
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, receive_buffer)
        self.sock.settimeout(10.0)
        self.sock.connect(("127.0.0.1", port))
        self.sock.sendall(f"GET /{name}.mjpg HTTP/1.0\r\n\r\n".encode())
        self.file = self.sock.makefile("rb")
        assert b" 200 " in self.file.readline()
        while self.file.readline() not in (b"\r\n", b""):
            pass

    def part(self) -> tuple[int, float, float]:
        """(sequence, exposure time, arrival time), host monotonic."""
        line = self.file.readline()
        while line == b"\r\n":
            line = self.file.readline()
        assert line.strip() == f"--{BOUNDARY}".encode()
        headers = {}
        while (line := self.file.readline()) not in (b"\r\n", b""):
            key, value = line.decode().split(":", 1)
            headers[key.strip().lower()] = value.strip()
        self.file.read(int(headers["content-length"]))
        return int(headers["x-frame-sequence"]), float(headers["x-timestamp"]), time.monotonic()

    def close(self) -> None:
        self.file.close()
        self.sock.close()


@pytest.mark.parametrize("time_scale", [1.0, 10.0])
def test_timestamps_show_the_frame_rate_and_the_capture_delay(tmp_path, time_scale):
    rig = Rig(docked_scene(), time_scale=time_scale, workdir=tmp_path / "rig")
    stream = None
    try:
        stream = RawStream(rig.cameras.port, "left")
        stream.part()  # the newest frame at connection: delivered before we came
        parts = [stream.part() for _ in range(16)]
        exposures = [rig.clock.from_monotonic(exposure) for _, exposure, _ in parts]
        period = 1.0 / 15.0
        gaps = np.diff(exposures) / period
        # Every exposure lies on the 15 Hz grid of robot time (captures may be dropped, never shifted).
        assert np.all(np.abs(gaps - np.round(gaps)) < 0.02), gaps
        assert np.all(np.round(gaps) >= 1)
        if time_scale == 1.0:
            # A still scene costs no render: at time scale 1 the full rate gets through.
            assert np.median(np.round(gaps)) == 1, gaps
        for _, exposure, arrival in parts:
            # Delivered a capture delay (40 ms of robot time) after its exposure, never sooner.
            assert (arrival - exposure) * time_scale >= 0.04
        stats = rig.truth()["capture"]
        assert stats["reused"] > 0
        if time_scale == 10.0:
            # 150 captures a wall second are due: most find no budget and are dropped, and counted.
            assert stats["dropped"] > stats["reused"]
    finally:
        if stream is not None:
            stream.close()
        rig.close()


def test_a_reader_that_does_not_drain_its_stream_gets_the_oldest_queued_frames(tmp_path):
    rig = Rig(docked_scene(), time_scale=1.0, workdir=tmp_path / "rig")
    stream = None
    try:
        stream = RawStream(rig.cameras.port, "left", receive_buffer=4096)
        stream.part()
        time.sleep(2.0)  # 30 captures go by; nobody reads
        sequence, exposure, arrival = stream.part()
        # What comes now was exposed long ago: queued, not fresh.
        assert arrival - exposure > 1.0
        following = [stream.part() for _ in range(3)]
        # The queue hands its frames out oldest first, in order.
        assert [s for s, _, _ in following] == list(range(sequence + 1, sequence + 4))
        assert rig.cameras.stats()["cameras"]["left"]["ring_dropped"] > 0
    finally:
        if stream is not None:
            stream.close()
        rig.close()


def test_look_after_a_motion_never_takes_a_late_frame_for_a_fresh_one(tmp_path):
    """A camera 300 ms late: frames exposed during the motion still arrive after the prompt."""
    rig = Rig(docked_scene(), time_scale=1.0, workdir=tmp_path / "rig", capture_delay_s=0.3)
    spy = None
    try:
        spy = RawStream(rig.cameras.port, "left")
        with open_robot(rig.info()) as robot:
            robot.arm.set_speed(100)
            robot.arm.move_to(IN_VIEW)
            robot.look()
            arrivals: list[tuple[float, float]] = []
            stop = threading.Event()

            def record() -> None:
                while not stop.is_set():
                    _, exposure, arrival = spy.part()
                    arrivals.append((exposure, arrival))

            recorder = threading.Thread(target=record)
            recorder.start()
            try:
                robot.arm.move_to(TURNED)
                prompt = robot.arm.settled_since()
                ended = rig.arm.settle_time()  # rig truth: robot time the arm came to rest
                features = robot.look()
                time.sleep(0.1)
            finally:
                stop.set()
                recorder.join()
            truth = rig.truth()["image"]
        # The late camera is real: frames exposed before the prompt arrived after it ...
        assert any(exposure < prompt < arrival for exposure, arrival in arrivals)
        # ... and look() took none of them: both frames exposed after the motion ended.
        assert features.capture_time > prompt
        assert rig.clock.from_monotonic(features.capture_time) >= ended
        for side, seen in (("left", features.left.gripper), ("right", features.right.gripper)):
            assert seen is not None, side
            assert math.dist(seen, truth[side]["gripper"]) < 5.0, (side, seen, truth[side]["gripper"])
    finally:
        if spy is not None:
            spy.close()
        rig.close()


def test_a_slow_reader_with_a_full_ring_still_gets_a_frame_of_the_final_pose(tmp_path, monkeypatch):
    """The grabber's reader falls behind the camera (10 reads a second against 15 captures):
    the ring and the socket fill with old frames, and grab(after=t) must skip them all."""
    read = grabber_module._MjpegHttpCapture.read

    def slow_read(self):
        time.sleep(0.1)
        return read(self)

    rig = Rig(docked_scene(), time_scale=1.0, workdir=tmp_path / "rig")
    try:
        with open_robot(rig.info()) as robot:
            robot.arm.set_speed(100)
            robot.arm.move_to(IN_VIEW)
            in_view = robot.arm.settled_since()
            monkeypatch.setattr(grabber_module._MjpegHttpCapture, "read", slow_read)
            # Let the queue build up: on a loaded host fewer captures are made, and filling the
            # ring takes longer than the 1.5 s it takes here alone.
            deadline = time.monotonic() + 15.0
            while rig.cameras.stats()["cameras"]["left"]["ring_dropped"] == 0 and time.monotonic() < deadline:
                time.sleep(0.1)
            time.sleep(0.5)
            # By exposure time, as a decision takes it: the lagging reader's frames arrive about a
            # second old, past what a plain grab() hands out as current.
            before = robot.cameras.grab(after=in_view, timeout=5.0)
            robot.arm.move_to(TURNED)
            after = robot.arm.settled_since()
            pair = robot.cameras.grab(after=after, timeout=10.0)
            truth = rig.truth()["image"]
            queued = rig.cameras.stats()["cameras"]["left"]["ring_dropped"]
        assert queued > 0  # the ring really was full
        assert min(pair.left.capture_time, pair.right.capture_time) > after
        for side, frame in (("left", pair.left), ("right", pair.right)):
            seen = green_blob(frame.image)
            assert seen is not None, side
            assert math.dist(seen, truth[side]["gripper"]) < 5.0, (side, seen, truth[side]["gripper"])
        assert math.dist(green_blob(before.left.image), green_blob(pair.left.image)) > 15.0
    finally:
        rig.close()


def test_a_frame_taken_during_a_motion_shows_the_arm_where_it_was_at_its_exposure(tmp_path):
    rig = Rig(docked_scene(), time_scale=1.0, workdir=tmp_path / "rig")
    try:
        with open_robot(rig.info()) as robot:
            robot.arm.set_speed(100)
            robot.arm.move_to(IN_VIEW)
            start = robot.look()
            robot.arm.set_speed(10)  # a slow turn of the waist, a few seconds long
            mover = threading.Thread(target=robot.arm.move_to, args=(TURNED,))
            mover.start()
            try:
                deadline = time.monotonic() + 10.0
                # The test harness watches the rig's truth until the turn is a quarter done.
                while rig.arm.link_deg()[0] < IN_VIEW[0] + 0.25 * (TURNED[0] - IN_VIEW[0]):
                    assert time.monotonic() < deadline, "the arm did not turn"
                    time.sleep(0.005)
                mid = robot.cameras.grab(after=time.monotonic(), timeout=5.0)
                rest = rig.arm.settle_time()  # rig truth: robot time the turn ends
            finally:
                mover.join()
            robot.arm.set_speed(100)
            end = robot.look()
        exposed = rig.clock.from_monotonic(mid.left.capture_time)
        assert exposed < rest  # taken while the arm was turning
        waist = rig.arm.link_deg(at=exposed)[0]
        # Rig truth: at the exposure the waist was part way.
        assert IN_VIEW[0] + 0.5 < waist < TURNED[0] - 0.5
        fraction = (waist - IN_VIEW[0]) / (TURNED[0] - IN_VIEW[0])
        u0, u1 = start.left.gripper[0], end.left.gripper[0]
        u = green_blob(mid.left.image)[0]
        assert min(u0, u1) + 3.0 < u < max(u0, u1) - 3.0  # an intermediate pose in the image
        assert (u - u0) / (u1 - u0) == pytest.approx(fraction, abs=0.15)
    finally:
        rig.close()
