"""Camera drivers against the rig's camera server on 127.0.0.1.

Frames are synthetic 256x192 images with their sequence number painted as large
black/white blocks (16 bits in a 4x4 grid, robust to JPEG), so a test can read
back which published frame a grab returned. The grabber reads the server's MJPEG
streams through the same cv2.VideoCapture path a real frame grabber uses. No
assertion is on speed: timeouts only bound waits for behaviour.
"""

from __future__ import annotations

import json
import random
import socket
import time
import urllib.error
import urllib.request
from collections.abc import Callable, Iterator

import cv2
import numpy as np
import pytest

from drivers import Disconnected, DriverTimeout
from drivers.camera import LINK_STALLED, StereoCamera, VideoCaptureGrabber
from drivers.interfaces import Frame, FrameGrabber
from simrig.camera_server import BOUNDARY, CameraServer

WIDTH, HEIGHT = 256, 192
GRID_COLUMNS, GRID_ROWS = 4, 4


def paint(number: int) -> np.ndarray:
    """A 256x192 BGR image carrying ``number`` (0..65535) as 16 black/white blocks."""
    image = np.zeros((HEIGHT, WIDTH, 3), np.uint8)
    cell_w, cell_h = WIDTH // GRID_COLUMNS, HEIGHT // GRID_ROWS
    for bit in range(GRID_COLUMNS * GRID_ROWS):
        if number >> bit & 1:
            row, column = divmod(bit, GRID_COLUMNS)
            image[row * cell_h : (row + 1) * cell_h, column * cell_w : (column + 1) * cell_w] = 255
    return image


def decode(image: np.ndarray) -> int:
    height, width = image.shape[:2]
    cell_w, cell_h = width // GRID_COLUMNS, height // GRID_ROWS
    number = 0
    for bit in range(GRID_COLUMNS * GRID_ROWS):
        row, column = divmod(bit, GRID_COLUMNS)
        centre = image[row * cell_h + cell_h // 4 : (row + 1) * cell_h - cell_h // 4,
                       column * cell_w + cell_w // 4 : (column + 1) * cell_w - cell_w // 4]  # fmt: skip
        if centre.mean() > 128:
            number |= 1 << bit
    return number


def publish_next(server: CameraServer, name: str) -> int:
    """Publish the camera's next frame with its own sequence number painted on it."""
    number = server.stats()["cameras"][name]["sequence"] + 1
    sequence = server.publish(name, paint(number))
    assert sequence == number
    return sequence


def wait_until(predicate: Callable[[], bool], timeout: float = 10.0, what: str = "condition") -> None:
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            pytest.fail(f"timed out waiting for {what}")
        time.sleep(0.02)


@pytest.fixture
def server() -> Iterator[CameraServer]:
    rig = CameraServer(("left", "right"), max_fps=30.0).start()
    for name in rig.names:
        publish_next(rig, name)
    yield rig
    rig.close()


@pytest.fixture
def open_grabber() -> Iterator[Callable[..., VideoCaptureGrabber]]:
    opened: list[VideoCaptureGrabber] = []

    def factory(source: str, **options) -> VideoCaptureGrabber:
        options.setdefault("open_timeout_s", 3.0)
        options.setdefault("retry_backoff_s", (0.05, 0.2))
        grabber = VideoCaptureGrabber(source, **options)
        opened.append(grabber)
        return grabber

    yield factory
    for grabber in opened:
        grabber.close()


# -- grabber on the rig's stream ---------------------------------------------
def test_stream_opens_and_reads_back_size(server, open_grabber):
    grabber = open_grabber(server.url("left"), width=256, name="left")
    assert grabber.size == (WIDTH, HEIGHT)
    frame = grabber.grab()
    assert frame.image.shape == (HEIGHT, WIDTH, 3) and frame.image.dtype == np.uint8
    assert decode(frame.image) == 1
    assert not frame.image.flags.writeable  # shared between consumers


def test_size_mismatch_is_logged(server, open_grabber, caplog):
    grabber = open_grabber(server.url("left"), width=320, height=240, name="left")
    assert grabber.size == (WIDTH, HEIGHT)  # a stream ignores the request: size is what arrives
    assert any("asked for 320x240" in record.getMessage() for record in caplog.records)


def test_grab_after_never_returns_a_frame_published_before(server, open_grabber):
    grabber = open_grabber(server.url("left"), name="left")
    rng = random.Random(7)
    for _ in range(25):
        # Random phases, so that sometimes a repeat of the previous frame is on the wire at t.
        time.sleep(rng.uniform(0.0, 0.04))
        t = time.monotonic()
        number = publish_next(server, "left")
        frame = grabber.grab(after=t, timeout=3.0)
        assert frame.capture_time > t
        assert decode(frame.image) >= number


def test_grab_without_after_returns_the_newest_frame(server, open_grabber):
    grabber = open_grabber(server.url("left"), name="left")
    grabber.grab()
    read_before = grabber.stats()["frames_read"]
    for _ in range(5):
        number = publish_next(server, "left")
        time.sleep(0.06)  # each one reaches the reader; nobody grabs them
    wait_until(lambda: decode(grabber.grab().image) == number, what="the newest frame")
    stats = grabber.stats()
    assert stats["frames_read"] >= read_before + 5
    assert stats["frames_overwritten"] >= 4  # unread frames were replaced, not queued
    assert stats["last_frame_age_s"] is not None and stats["last_frame_age_s"] >= 0


def test_stereo_pair_both_after_t_with_small_skew(server):
    stereo = StereoCamera.open(server.url("left"), server.url("right"), width=256, open_timeout_s=3.0)
    try:
        assert stereo.left.size == stereo.right.size == (WIDTH, HEIGHT)
        for _ in range(5):
            t = time.monotonic()
            left_number = publish_next(server, "left")
            right_number = publish_next(server, "right")
            pair = stereo.grab(after=t, timeout=3.0)
            assert pair.left.capture_time > t and pair.right.capture_time > t
            assert decode(pair.left.image) >= left_number
            assert decode(pair.right.image) >= right_number
            # Both streams repeat their frame every 1/30 s: a pair is found within a few periods.
            assert pair.skew_s < 0.25
        time.sleep(0.7)  # static scene: past the full-rate hold, only 5 fps keep-alives now
        for _ in range(2):
            t = time.monotonic()
            pair = stereo.grab(after=t, timeout=3.0)
            assert pair.left.capture_time > t and pair.right.capture_time > t
            # Keep-alives of all cameras share one time grid, so they are not up to 200 ms apart.
            assert pair.skew_s < 0.1
    finally:
        stereo.close()


def test_stall_gives_timeout_not_disconnect(server, open_grabber):
    grabber = open_grabber(server.url("left"), name="left")
    grabber.grab()
    server.freeze("left", "stall")
    with pytest.raises(DriverTimeout, match="left"):
        grabber.grab(after=time.monotonic(), timeout=0.5)
    server.freeze("left", None)
    t = time.monotonic()
    number = publish_next(server, "left")
    assert decode(grabber.grab(after=t, timeout=5.0).image) >= number


def test_long_stall_reopens_and_recovers(server, open_grabber):
    grabber = open_grabber(server.url("left"), name="left", read_timeout_s=0.3, open_timeout_s=0.5)
    grabber.grab()
    server.freeze("left", "stall")
    wait_until(lambda: grabber.stats()["link"] == LINK_STALLED, what="the read timeout")
    with pytest.raises(DriverTimeout):  # connected but silent: a timeout, not a disconnection
        grabber.grab(after=time.monotonic(), timeout=0.3)
    server.freeze("left", None)
    t = time.monotonic()
    number = publish_next(server, "left")
    assert decode(grabber.grab(after=t, timeout=5.0).image) >= number
    assert grabber.stats()["reconnects"] >= 1


def test_a_frame_grabbed_before_a_stall_is_no_longer_current_once_the_link_stalls(server, open_grabber):
    # A freshness limit far beyond the test, so only the stalled link can make the frame stale.
    grabber = open_grabber(server.url("left"), name="left", read_timeout_s=0.3, max_frame_age_s=60.0)
    frame = grabber.grab()
    grabber.check_current(frame)  # just handed out as current: still current
    server.freeze("left", "stall")
    wait_until(lambda: grabber.stats()["link"] == LINK_STALLED, what="the read timeout")
    with pytest.raises(DriverTimeout, match=r"left.*no longer current.*stalled"):
        grabber.check_current(frame)
    with pytest.raises(DriverTimeout, match="left"):
        grabber.grab(timeout=0.2)


def test_stale_camera_keeps_sending_the_old_image(server, open_grabber):
    grabber = open_grabber(server.url("left"), name="left")
    frozen = publish_next(server, "left")
    grabber.grab(after=time.monotonic() - 1.0)
    server.freeze("left", "stale")
    t = time.monotonic()
    publish_next(server, "left")
    publish_next(server, "left")
    frame = grabber.grab(after=t, timeout=3.0)  # frames keep arriving ...
    assert decode(frame.image) == frozen  # ... but show the scene of before the freeze
    server.freeze("left", None)
    t = time.monotonic()
    number = publish_next(server, "left")
    assert decode(grabber.grab(after=t, timeout=3.0).image) >= number


def test_disconnect_then_reconnect(server, open_grabber):
    grabber = open_grabber(server.url("left"), name="left")
    grabber.grab()
    server.disconnect("left")

    def raises_disconnected() -> bool:
        try:
            grabber.grab(timeout=0.1)
        except Disconnected as exc:
            assert "left" in str(exc)
            return True
        except DriverTimeout:
            pass
        return False

    wait_until(raises_disconnected, what="Disconnected")
    with pytest.raises(Disconnected):
        grabber.grab(after=time.monotonic(), timeout=1.0)  # raised at once, not after the timeout
    assert not grabber.connected
    # The reader reopens at once after the loss; reconnecting before that attempt was refused
    # would leave nothing refused to count (it raced: 1 run in 3 on a loaded machine).
    wait_until(lambda: grabber.stats()["open_failures"] >= 1, what="a reopen refused while disconnected")
    publish_next(server, "left")  # the world keeps rendering meanwhile
    server.reconnect("left")
    t = time.monotonic()
    number = publish_next(server, "left")
    wait_until(lambda: grabber.connected, what="reconnection")
    assert decode(grabber.grab(after=t, timeout=3.0).image) >= number
    assert grabber.stats()["reconnects"] >= 1
    assert grabber.stats()["open_failures"] >= 1  # refused while disconnected


def test_right_camera_unaffected_by_left_faults(server, open_grabber):
    right = open_grabber(server.url("right"), name="right")
    server.disconnect("left")
    server.freeze("left", "stall")
    t = time.monotonic()
    number = publish_next(server, "right")
    assert decode(right.grab(after=t, timeout=3.0).image) >= number


def test_missing_v4l2_device_is_a_clear_driver_error():
    with pytest.raises(Disconnected, match=r"/dev/video99") as info:
        VideoCaptureGrabber("/dev/video99", name="left")
    assert "'left'" in str(info.value)


def test_open_timeout_is_honoured():
    # A camera that never published: the server accepts and sends headers, then nothing.
    with CameraServer(("silent",)) as rig:
        started = time.monotonic()
        with pytest.raises(DriverTimeout, match="silent"):
            VideoCaptureGrabber(rig.url("silent"), name="silent", open_timeout_s=0.5)
        # Without the timeout FFmpeg would wait 30 s; this only checks it was applied.
        assert time.monotonic() - started < 10.0


def test_refused_stream_is_disconnected():
    with CameraServer(("left",)) as rig:
        port = rig.port
    with pytest.raises(Disconnected, match="left"):
        VideoCaptureGrabber(f"http://127.0.0.1:{port}/left.mjpg", name="left", open_timeout_s=1.0)


def test_bad_sources_rejected():
    with pytest.raises(ValueError, match="neither"):
        VideoCaptureGrabber("video0")
    with pytest.raises(ValueError):
        VideoCaptureGrabber("/dev/video0", width=0)
    with pytest.raises(ValueError, match="timestamp_offset_s"):
        VideoCaptureGrabber("/dev/video0", timestamp_offset_s=-0.1)


# -- the server's HTTP side ---------------------------------------------------
def _get(url: str) -> tuple[int, dict[str, str], bytes]:
    try:
        with urllib.request.urlopen(url, timeout=5.0) as response:
            return response.status, dict(response.headers), response.read()
    except urllib.error.HTTPError as error:
        with error:
            return error.code, dict(error.headers), error.read()


def _read_stream_part(sock_file) -> tuple[dict[str, str], bytes]:
    line = sock_file.readline()
    while line in (b"\r\n", b"\n"):
        line = sock_file.readline()
    assert line.strip() == f"--{BOUNDARY}".encode()
    headers = {}
    while (line := sock_file.readline()) not in (b"\r\n", b"\n", b""):
        key, value = line.decode().split(":", 1)
        headers[key.strip().lower()] = value.strip()
    body = sock_file.read(int(headers["content-length"]))
    return headers, body


def test_http_endpoints(server):
    base = f"http://127.0.0.1:{server.port}"
    status, headers, body = _get(base + "/")
    assert status == 200 and b"/left.mjpg" in body and b"/right.mjpg" in body
    status, headers, body = _get(base + "/left.jpg")
    assert status == 200 and headers["Content-Type"] == "image/jpeg" and headers["X-Frame-Sequence"] == "1"
    assert decode(cv2.imdecode(np.frombuffer(body, np.uint8), cv2.IMREAD_COLOR)) == 1
    assert _get(base + "/nothing.mjpg")[0] == 404
    stats = json.loads(_get(base + "/stats")[2])
    assert stats["cameras"]["left"]["published"] == 1 and stats["clients"] == 0
    server.disconnect("left")
    assert _get(base + "/left.jpg")[0] == 503
    assert _get(base + "/left.mjpg")[0] == 503
    server.reconnect("left")
    server.freeze("left", "stall")
    assert _get(base + "/left.jpg")[0] == 503


def test_stream_format_and_keepalive(server):
    with socket.create_connection(("127.0.0.1", server.port), timeout=5.0) as sock:
        sock.sendall(b"GET /left.mjpg HTTP/1.0\r\n\r\n")
        stream = sock.makefile("rb")
        status_line = stream.readline()
        assert b" 200 " in status_line
        headers = {}
        while (line := stream.readline()) not in (b"\r\n", b""):
            key, value = line.decode().split(":", 1)
            headers[key.strip().lower()] = value.strip()
        assert headers["content-type"] == f"multipart/x-mixed-replace; boundary={BOUNDARY}"
        # Nothing new is published: the same frame keeps coming (keep-alive).
        for _ in range(3):
            part_headers, jpeg = _read_stream_part(stream)
            assert part_headers["content-type"] == "image/jpeg"
            assert part_headers["x-frame-sequence"] == "1"
            assert jpeg[:2] == b"\xff\xd8" and len(jpeg) == int(part_headers["content-length"])
        publish_next(server, "left")
        wait_until(lambda: _read_stream_part(stream)[0]["x-frame-sequence"] == "2", what="frame 2")
        assert server.stats()["cameras"]["left"]["clients"] == 1
        stream.close()


def test_close_ends_open_streams():
    rig = CameraServer(("left",)).start()
    try:
        rig.publish("left", paint(1))
        sock = socket.create_connection(("127.0.0.1", rig.port), timeout=5.0)
        sock.sendall(b"GET /left.mjpg HTTP/1.0\r\n\r\n")
        assert sock.recv(100).startswith(b"HTTP/1.0 200")
        wait_until(lambda: rig.stats()["clients"] == 1, what="the client")
    finally:
        rig.close()
    with sock:
        received = b""
        while chunk := sock.recv(65536):  # drains what was sent, then EOF (not a hang)
            received += chunk
    rig.close()  # idempotent


def test_server_argument_checks():
    with pytest.raises(ValueError, match="loopback"):
        CameraServer(host="0.0.0.0")
    with pytest.raises(ValueError):
        CameraServer(names=("left", "left"))
    with CameraServer(("left",)) as rig:
        with pytest.raises(ValueError, match="uint8"):
            rig.publish("left", np.zeros((192, 256, 3), np.float32))
        with pytest.raises(KeyError, match="middle"):
            rig.publish("middle", paint(1))
        with pytest.raises(ValueError, match="exposure_time <= deliver_at"):
            rig.publish("left", paint(1), exposure_time=2.0, deliver_at=1.0)
    with pytest.raises(ValueError, match="ring_buffers"):
        CameraServer(("left",), ring_buffers=0)
        assert rig.url("left") == f"http://127.0.0.1:{rig.port}/left.mjpg"


# -- stereo pairing logic on scripted grabbers ---------------------------------
class ScriptedGrabber(FrameGrabber):
    """Frames at fixed capture times; grab(after) returns the first one after, like a live camera."""

    def __init__(self, times: list[float]) -> None:
        self.frames = [Frame(np.zeros((2, 2, 3), np.uint8), t, i) for i, t in enumerate(times)]
        self.calls = 0
        self.closed = False

    def grab(self, after: float | None = None, timeout: float = 2.0) -> Frame:
        self.calls += 1
        if after is None:
            return self.frames[0]
        for frame in self.frames:
            if frame.capture_time > after:
                return frame
        raise DriverTimeout("scripted grabber: no more frames")

    @property
    def size(self) -> tuple[int, int]:
        return (2, 2)

    def close(self) -> None:
        self.closed = True


def test_stereo_waits_for_the_next_frame_of_the_earlier_camera():
    left = ScriptedGrabber([10.000, 10.100, 10.200])
    right = ScriptedGrabber([10.080, 10.180])
    pair = StereoCamera(left, right, frame_period_s=0.033).grab()
    assert (pair.left.capture_time, pair.right.capture_time) == (10.100, 10.080)
    assert pair.skew_s == pytest.approx(0.020)


class StallingGrabber(ScriptedGrabber):
    """Its newest frame is old and nothing newer comes: the link stalls while the pair waits for it
    (and then, as a real grabber, it has no current frame to hand out)."""

    def __init__(self, times: list[float]) -> None:
        super().__init__(times)
        self.stalled = False

    def grab(self, after: float | None = None, timeout: float = 2.0) -> Frame:
        if after is None and self.stalled:
            self.calls += 1
            raise DriverTimeout("scripted left camera: no fresh frame (link stalled)")
        try:
            return super().grab(after, timeout)
        except DriverTimeout:
            self.stalled = True
            raise

    def check_current(self, frame: Frame) -> None:
        if self.stalled:
            raise DriverTimeout("scripted left camera: link stalled, frame no longer current")


def test_stereo_never_pairs_a_camera_that_stalled_while_the_pair_was_assembled():
    left = StallingGrabber([9.100])  # cached, current when grabbed; no newer frame ever comes
    right = ScriptedGrabber([10.000, 10.066])
    stereo = StereoCamera(left, right, frame_period_s=0.033)
    with pytest.raises(DriverTimeout, match="left.*stalled"):
        stereo.grab()
    assert left.stalled  # the re-read of the camera that was behind is what found the stall
    # A pair taken after a given time is checked by its frames' own times, not by freshness.
    left.stalled = False
    pair = stereo.grab(after=9.0)
    assert (pair.left.capture_time, pair.right.capture_time) == (9.100, 10.000)


def test_stereo_keeps_the_closest_pair_when_phases_never_match():
    left = ScriptedGrabber([10.000, 10.100, 10.200, 10.300, 10.400, 10.500])
    right = ScriptedGrabber([10.050, 10.150, 10.250, 10.350, 10.450, 10.550])
    stereo = StereoCamera(left, right, frame_period_s=0.033)
    pair = stereo.grab(after=9.0)
    assert pair.skew_s == pytest.approx(0.050)
    assert pair.left.capture_time > 9.0 and pair.right.capture_time > 9.0
    assert left.calls + right.calls <= 2 + 4  # bounded re-reads
    stereo.close()
    assert left.closed and right.closed
