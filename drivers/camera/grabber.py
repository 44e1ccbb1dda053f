"""One camera: a V4L2 frame grabber through OpenCV's VideoCapture, or a stream URL.

``/dev/videoN`` opens with OpenCV's V4L2 backend; ``http://`` and ``https://``
MJPEG streams (the rig's cameras, most IP cameras) are read by this module's own
multipart reader, because VideoCapture does not expose a part's headers; other
stream URLs (``rtsp://``, ...) go through OpenCV's FFmpeg backend. A background
reader thread drains the source continuously and keeps only the newest frame,
so a queue in the camera, the kernel or the network never reaches a caller as
a fresh frame.

Every frame's ``capture_time`` is its exposure time on the host's
CLOCK_MONOTONIC (``time.monotonic()``), taken from the frame itself:

* an MJPEG part's ``X-Timestamp`` header (seconds, CLOCK_MONOTONIC of the host
  the camera server runs on: the same clock for a server on this host);
* a V4L2 buffer's timestamp, which OpenCV's V4L2 backend returns as
  ``CAP_PROP_POS_MSEC`` (``cap_v4l.cpp`` copies ``v4l2_buffer.timestamp`` of the
  buffer it dequeued; 0 before the first frame). A driver that sets
  ``V4L2_BUF_FLAG_TIMESTAMP_MONOTONIC`` (uvcvideo and most capture drivers do)
  stamps on CLOCK_MONOTONIC; ``V4L2_BUF_FLAG_TSTAMP_SRC_SOE`` means the stamp is
  the start of exposure, ``..._SRC_EOF`` (the default) the moment the last line
  was received, after exposure and readout: set ``timestamp_offset_s`` to the
  exposure plus readout time for such a camera. A stamp that is not plausibly
  on this clock (0, or more than 10 s from now) is not used;

``timestamp_offset_s`` is subtracted from either. A frame without a usable
timestamp (a plain stream, a device with another clock) is stamped with its
arrival time minus ``latency_s``, the configured delay from exposure to
``read()`` returning: set it to the camera's real delay or more, since a
smaller value lets a frame that was on its way at ``t`` pass for one taken
after ``t``. :meth:`VideoCaptureGrabber.grab` with ``after=t`` hands out only a
frame exposed after ``t``. When the source goes away the reader reopens it with
backoff; meanwhile ``grab`` raises :class:`drivers.Disconnected`, and a camera
that is connected but sends nothing makes it raise :class:`drivers.DriverTimeout`.
"""

from __future__ import annotations

import logging
import math
import os
import socket
import ssl
import threading
import time
import urllib.parse
from typing import Any, Self

import cv2
import numpy as np

from drivers import Disconnected, DriverTimeout
from drivers.interfaces import Frame, FrameGrabber

log = logging.getLogger(__name__)

# FFmpeg keeps the packets it read while probing a stream and returns them first;
# 'nobuffer' drops them, so the first frame after (re)opening is current, not one
# a keep-alive period old (measured: see bench/camera_fps.py). 'low_delay' made no
# measurable difference for MJPEG (no frame reordering) and is left out.
FFMPEG_CAPTURE_OPTIONS_ENV = "OPENCV_FFMPEG_CAPTURE_OPTIONS"
FFMPEG_LOW_LATENCY_OPTIONS = "fflags;nobuffer"
STREAM_SCHEMES = ("http://", "https://", "rtsp://", "rtsps://", "tcp://", "udp://")
HTTP_SCHEMES = ("http://", "https://")  # read by the multipart reader here, part headers included
TIMESTAMP_HEADER = "x-timestamp"
SEQUENCE_HEADER = "x-frame-sequence"
# A camera timestamp further than this from the host's monotonic now is on another clock.
_PLAUSIBLE_CLOCK_S = 10.0
_MAX_PART_BYTES = 32 * 1024 * 1024  # a larger part is not a camera frame
# V4L2 buffers queued in the driver: 2 lets the device fill one while we decode the
# other; more only adds frames that can go stale in the queue.
V4L2_BUFFER_COUNT = 2
# A failure that took at least this fraction of its timeout was a timeout (silence),
# anything quicker was a refusal or an end of stream.
_TIMEOUT_FRACTION = 0.8

LINK_UP = "up"
LINK_STALLED = "stalled"  # connected, but nothing arrives
LINK_DOWN = "down"  # refused, ended or absent

_env_lock = threading.Lock()


class VideoCaptureGrabber(FrameGrabber):
    """A camera behind ``cv2.VideoCapture`` with a newest-frame background reader.

    ``source`` is a V4L2 device path (``/dev/videoN``) or a stream URL. ``width``
    and ``height`` are requested from a V4L2 device (``height=None``: 3/4 of the
    width) and compared with what a stream delivers; ``size`` is what actually
    arrives. The first open happens here and raises :class:`drivers.Disconnected`
    if it fails (or :class:`drivers.DriverTimeout` if a stream connects but sends
    no frame within ``open_timeout_s``); later losses are retried in the
    background. ``read_timeout_s``
    bounds a silent read (and so how long :meth:`close` may wait), ``latency_s`` is
    the time from the exposure to ``read()`` returning, used only for frames that
    carry no timestamp of their own, ``timestamp_offset_s`` is subtracted from a
    frame's own timestamp (an end-of-frame V4L2 stamp), ``max_frame_age_s`` is the
    oldest frame (by exposure) a plain ``grab()`` hands out.
    """

    def __init__(
        self,
        source: str,
        width: int = 256,
        height: int | None = None,
        name: str = "camera",
        open_timeout_s: float = 5.0,
        *,
        read_timeout_s: float = 1.0,
        latency_s: float = 0.02,
        timestamp_offset_s: float = 0.0,
        max_frame_age_s: float = 1.0,
        retry_backoff_s: tuple[float, float] = (0.05, 1.0),
    ) -> None:
        if not isinstance(source, str) or not source:
            raise ValueError(f"camera {name!r}: source must be a device path or URL, got {source!r}")
        if source.startswith("/dev/"):
            self.backend = "v4l2"
        elif source.lower().startswith(HTTP_SCHEMES):
            self.backend = "mjpeg-http"
        elif source.lower().startswith(STREAM_SCHEMES):
            self.backend = "ffmpeg"
        else:
            raise ValueError(
                f"camera {name!r}: source {source!r} is neither a V4L2 device (/dev/videoN) "
                f"nor a stream URL ({', '.join(STREAM_SCHEMES)})"
            )
        if not (isinstance(width, int) and width > 0):
            raise ValueError(f"camera {name!r}: width must be a positive integer, got {width!r}")
        if height is not None and not (isinstance(height, int) and height > 0):
            raise ValueError(f"camera {name!r}: height must be a positive integer or None, got {height!r}")
        for label, value in (
            ("open_timeout_s", open_timeout_s),
            ("read_timeout_s", read_timeout_s),
            ("max_frame_age_s", max_frame_age_s),
        ):
            if not value > 0:
                raise ValueError(f"camera {name!r}: {label} must be > 0, got {value!r}")
        if not latency_s >= 0:
            raise ValueError(f"camera {name!r}: latency_s must be >= 0, got {latency_s!r}")
        if not (math.isfinite(timestamp_offset_s) and 0 <= timestamp_offset_s <= 1.0):
            raise ValueError(f"camera {name!r}: timestamp_offset_s must be within 0..1 s, got {timestamp_offset_s!r}")
        backoff_min, backoff_max = retry_backoff_s
        if not 0 < backoff_min <= backoff_max:
            raise ValueError(f"camera {name!r}: retry_backoff_s must be (min, max) with 0 < min <= max")
        self.source = source
        self.name = name
        self.requested_size = (width, height)
        self.open_timeout_s = float(open_timeout_s)
        self.read_timeout_s = float(read_timeout_s)
        self.latency_s = float(latency_s)
        self.timestamp_offset_s = float(timestamp_offset_s)
        self.max_frame_age_s = float(max_frame_age_s)
        self._backoff = (float(backoff_min), float(backoff_max))
        self._label = f"camera {name!r} ({source})"

        self._cond = threading.Condition()
        self._stop = threading.Event()
        self._closed = False
        self._latest: Frame | None = None
        self._latest_taken = True
        self._size: tuple[int, int] | None = None
        self._link = LINK_DOWN
        self._link_reason = "not opened yet"
        self._frames_read = 0
        self._frames_overwritten = 0
        self._frames_grabbed = 0
        self._reconnects = 0
        self._open_failures = 0
        self._read_failures = 0
        self._stamped = 0  # frames that carried their own exposure time
        self._unstamped = 0  # frames stamped with arrival time minus latency_s

        opened_at = time.monotonic()
        # Raises: a camera that cannot be opened at start-up is a configuration error, reported now.
        capture = self._open()
        self._link = LINK_UP
        self._link_reason = "open"
        self._reader = threading.Thread(
            target=self._run, args=(capture, opened_at), name=f"camera-grabber-{name}", daemon=True
        )
        self._reader.start()

    # -- public API ------------------------------------------------------
    @property
    def size(self) -> tuple[int, int]:
        """(width, height) of the frames actually delivered (read back while opening)."""
        with self._cond:
            # Some backends report the size only once a frame has been decoded.
            if not self._cond.wait_for(lambda: self._size is not None or self._closed, self.open_timeout_s):
                raise DriverTimeout(f"{self._label}: frame size unknown: no frame within {self.open_timeout_s:.1f} s")
            if self._size is None:
                raise Disconnected(f"{self._label}: grabber is closed")
            return self._size

    @property
    def connected(self) -> bool:
        with self._cond:
            return self._link != LINK_DOWN

    def grab(self, after: float | None = None, timeout: float = 2.0) -> Frame:
        """The newest frame, or with ``after`` the newest one exposed after that monotonic time.

        Without ``after`` a frame exposed more than ``max_frame_age_s`` ago is not
        handed out: the call waits for a fresh one. With ``after`` only a frame whose
        exposure time (``capture_time``, see the module docstring) is later than
        ``after`` is handed out, so a frame that was already exposed, queued or on
        its way at ``after`` is never taken for a new one.
        Raises DriverTimeout when no such frame arrives within ``timeout`` and
        Disconnected while the source is down.
        """
        if not timeout >= 0:
            raise ValueError(f"{self._label}: timeout must be >= 0, got {timeout!r}")
        deadline = time.monotonic() + timeout
        with self._cond:
            while True:
                if self._closed:
                    raise Disconnected(f"{self._label}: grabber is closed")
                now = time.monotonic()
                frame = self._latest
                if frame is not None:
                    usable = self._is_current(frame, now) if after is None else frame.capture_time > after
                    if usable:
                        self._latest_taken = True
                        self._frames_grabbed += 1
                        return frame
                if self._link == LINK_DOWN:
                    raise Disconnected(
                        f"{self._label}: source is down ({self._link_reason}); "
                        f"reconnecting in the background ({self._reconnects} reconnects so far)"
                    )
                remaining = deadline - now
                if remaining <= 0:
                    age = "no frame yet" if frame is None else f"last frame {now - frame.capture_time:.2f} s ago"
                    wanted = "fresh frame" if after is None else f"frame captured after t={after:.3f}"
                    raise DriverTimeout(
                        f"{self._label}: no {wanted} within {timeout:.2f} s "
                        f"({age}; link {self._link}: {self._link_reason})"
                    )
                self._cond.wait(remaining)

    def check_current(self, frame: Frame) -> None:
        """Raise DriverTimeout if a plain ``grab()`` would no longer hand out ``frame`` now.

        A frame taken as current a moment ago stops being current when the link stalls or
        the frame outgrows ``max_frame_age_s``: a caller that works on a frame for a while
        (the daemon's vision feed) checks it again before showing its result, so a frame
        grabbed just before a stall never reaches anyone after the stall is reported.
        """
        with self._cond:
            now = time.monotonic()
            if self._closed:
                raise Disconnected(f"{self._label}: grabber is closed")
            if not self._is_current(frame, now):
                raise DriverTimeout(
                    f"{self._label}: frame no longer current (exposed {now - frame.capture_time:.2f} s ago, "
                    f"limit {self.max_frame_age_s:.2f} s; link {self._link}: {self._link_reason})"
                )

    def fresh_for(self, frame: Frame) -> float:
        """Seconds until ``frame`` outgrows ``max_frame_age_s``; 0 if it is not current now."""
        with self._cond:
            now = time.monotonic()
            if self._closed or not self._is_current(frame, now):
                return 0.0
            return self.max_frame_age_s - (now - frame.capture_time)

    def _is_current(self, frame: Frame, now: float) -> bool:
        # A stalled link's last frame is what it was when the link fell silent: not current. Called with _cond held.
        return self._link == LINK_UP and now - frame.capture_time <= self.max_frame_age_s

    def stats(self) -> dict[str, Any]:
        """Reader counters: frames read, overwritten unread and grabbed, reconnects, last frame age."""
        with self._cond:
            latest = self._latest
            return {
                "name": self.name,
                "source": self.source,
                "backend": self.backend,
                "link": self._link,
                "link_reason": self._link_reason,
                "size": self._size,
                "frames_read": self._frames_read,
                "frames_overwritten": self._frames_overwritten,
                "frames_grabbed": self._frames_grabbed,
                "reconnects": self._reconnects,
                "open_failures": self._open_failures,
                "read_failures": self._read_failures,
                "frames_stamped": self._stamped,
                "frames_unstamped": self._unstamped,
                "last_frame_age_s": None if latest is None else time.monotonic() - latest.capture_time,
                "last_sequence": None if latest is None else latest.sequence,
            }

    def close(self) -> None:
        """Stop and join the reader (at most one read or open timeout) and release the capture."""
        with self._cond:
            if self._closed:
                return
            self._closed = True
            self._cond.notify_all()
        self._stop.set()
        # The reader may be inside read() or open(); VideoCapture cannot be interrupted
        # from another thread, so wait for its own timeout to expire.
        self._reader.join(self.read_timeout_s + self.open_timeout_s + 5.0)
        if self._reader.is_alive():
            log.error("%s: reader thread did not stop", self._label)
        else:
            log.debug("%s: closed", self._label)

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- opening ---------------------------------------------------------
    def _open(self) -> cv2.VideoCapture | _MjpegHttpCapture:
        """Open the source and read back its size.

        Raises Disconnected (absent, refused, ended) or DriverTimeout (connected but
        silent until the open timeout), naming the camera.
        """
        width, height = self.requested_size
        capture: cv2.VideoCapture | _MjpegHttpCapture
        if self.backend == "v4l2":
            capture = self._open_v4l2(width, height)
        elif self.backend == "mjpeg-http":
            capture = _MjpegHttpCapture(self.source, self._label, self.open_timeout_s, self.read_timeout_s)
        else:
            capture = self._open_stream()
        delivered = (int(capture.get(cv2.CAP_PROP_FRAME_WIDTH)), int(capture.get(cv2.CAP_PROP_FRAME_HEIGHT)))
        self._note_size(delivered)
        return capture

    def _open_v4l2(self, width: int, height: int | None) -> cv2.VideoCapture:
        if not os.path.exists(self.source):
            raise Disconnected(f"{self._label}: V4L2 device {self.source} does not exist")
        if not os.access(self.source, os.R_OK | os.W_OK):
            raise Disconnected(f"{self._label}: no read/write permission on V4L2 device {self.source} (video group?)")
        capture = cv2.VideoCapture(self.source, cv2.CAP_V4L2)
        if not capture.isOpened():
            capture.release()
            raise Disconnected(
                f"{self._label}: V4L2 device {self.source} exists but cannot be opened (busy? not a capture device?)"
            )
        capture.set(cv2.CAP_PROP_BUFFERSIZE, V4L2_BUFFER_COUNT)
        capture.set(cv2.CAP_PROP_FRAME_WIDTH, width)
        # Frame grabbers of the paper's era are 4:3; the driver rounds to what it supports.
        capture.set(cv2.CAP_PROP_FRAME_HEIGHT, height if height is not None else width * 3 // 4)
        if not capture.set(cv2.CAP_PROP_READ_TIMEOUT_MSEC, self.read_timeout_s * 1000.0):
            log.debug("%s: backend has no read timeout property; its own select timeout applies", self._label)
        return capture

    def _open_stream(self) -> cv2.VideoCapture:
        with _env_lock:
            if FFMPEG_CAPTURE_OPTIONS_ENV not in os.environ:
                # A user's own setting wins; OpenCV reads the variable at every open.
                os.environ[FFMPEG_CAPTURE_OPTIONS_ENV] = FFMPEG_LOW_LATENCY_OPTIONS
                log.info("%s=%s (low-latency stream reading)", FFMPEG_CAPTURE_OPTIONS_ENV, FFMPEG_LOW_LATENCY_OPTIONS)
        params = [
            cv2.CAP_PROP_OPEN_TIMEOUT_MSEC, int(self.open_timeout_s * 1000),
            cv2.CAP_PROP_READ_TIMEOUT_MSEC, int(self.read_timeout_s * 1000),
        ]  # fmt: skip
        started = time.monotonic()
        try:
            capture = cv2.VideoCapture(self.source, cv2.CAP_FFMPEG, params)
        except cv2.error as exc:
            raise Disconnected(f"{self._label}: cannot open stream: {exc}") from exc
        if not capture.isOpened():
            capture.release()
            elapsed = time.monotonic() - started
            if elapsed >= _TIMEOUT_FRACTION * self.open_timeout_s:
                raise _OpenTimedOut(
                    f"{self._label}: stream sent no frame within the {self.open_timeout_s:.1f} s open timeout"
                )
            raise Disconnected(f"{self._label}: cannot open stream (refused, not found or not a video stream)")
        # No CAP_PROP_BUFFERSIZE here: the FFmpeg backend rejects it (set() returns False); the
        # reader thread draining the socket is what keeps stream frames from queueing.
        return capture

    def _note_size(self, delivered: tuple[int, int]) -> None:
        width, height = self.requested_size
        if delivered[0] <= 0 or delivered[1] <= 0:
            return  # not known before the first frame
        with self._cond:
            changed = self._size is not None and self._size != delivered
            self._size = delivered
        wrong_width = delivered[0] != width
        wrong_height = height is not None and delivered[1] != height
        if changed or (wrong_width or wrong_height):
            asked = f"{width}x{height}" if height is not None else f"width {width}"
            log.warning("%s: asked for %s, frames are %dx%d", self._label, asked, *delivered)

    # -- the reader thread -----------------------------------------------
    def _run(self, capture: cv2.VideoCapture | _MjpegHttpCapture | None, opened_at: float) -> None:
        backoff = self._backoff[0]
        first_after_open = True
        try:
            while not self._stop.is_set():
                if capture is None:
                    opened_at = time.monotonic()
                    try:
                        capture = self._open()
                    except (Disconnected, DriverTimeout) as exc:
                        with self._cond:
                            self._open_failures += 1
                        silent = isinstance(exc, DriverTimeout)
                        self._set_link(LINK_STALLED if silent else LINK_DOWN, str(exc))
                        self._stop.wait(backoff)
                        backoff = min(backoff * 2, self._backoff[1])
                        continue
                    with self._cond:
                        self._reconnects += 1
                    # The link is up once a frame comes (``_store``): a stalled camera's stream
                    # reopens and still sends nothing, and its last frame is not current again.
                    log.info("%s: reopened (reconnect %d)", self._label, self._reconnects)
                    first_after_open = True
                read_started = time.monotonic()
                try:
                    ok, image = capture.read()
                except cv2.error as exc:
                    log.warning("%s: read raised %s", self._label, exc)
                    ok, image = False, None
                returned = time.monotonic()
                if not ok or image is None:
                    capture.release()
                    capture = None
                    with self._cond:
                        self._read_failures += 1
                    if returned - read_started >= _TIMEOUT_FRACTION * self.read_timeout_s:
                        # A timed-out FFmpeg capture is unusable afterwards (every later read fails): reopen.
                        self._set_link(LINK_STALLED, f"no frame for {self.read_timeout_s:.1f} s")
                    else:
                        self._set_link(LINK_DOWN, "stream ended or device gone")
                    continue
                backoff = self._backoff[0]
                stamp = self._frame_timestamp(capture, returned)
                if stamp is not None:
                    capture_time = stamp - self.timestamp_offset_s
                else:
                    # The first frame after an open may have arrived at any time during the open.
                    capture_time = (opened_at if first_after_open else returned) - self.latency_s
                first_after_open = False
                self._store(image, capture_time, stamp is not None)
        except Exception:  # never let the reader die silently: grab must report it
            log.exception("%s: reader failed", self._label)
            self._set_link(LINK_DOWN, "reader thread failed (see log)")
        finally:
            if capture is not None:
                capture.release()

    def _frame_timestamp(self, capture: Any, returned: float) -> float | None:
        """The frame's own exposure stamp (host monotonic seconds), or None when it has none."""
        if isinstance(capture, _MjpegHttpCapture):
            stamp = capture.last_timestamp
        else:
            if self.backend != "v4l2":
                return None  # FFmpeg's POS_MSEC is a stream position, not a clock
            msec = capture.get(cv2.CAP_PROP_POS_MSEC)
            stamp = msec / 1000.0 if msec and msec > 0 else None
        if stamp is None or not math.isfinite(stamp) or abs(returned - stamp) > _PLAUSIBLE_CLOCK_S:
            return None
        return stamp

    def _store(self, image: np.ndarray, capture_time: float, stamped: bool = False) -> None:
        height, width = image.shape[:2]
        if self._size != (width, height):
            self._note_size((width, height))
        image.flags.writeable = False  # one frame object may be handed to several consumers
        with self._cond:
            if stamped:
                self._stamped += 1
            else:
                self._unstamped += 1
            self._frames_read += 1
            if not self._latest_taken:
                self._frames_overwritten += 1
            self._latest = Frame(image=image, capture_time=capture_time, sequence=self._frames_read)
            self._latest_taken = False
            if self._link != LINK_UP:
                self._link, self._link_reason = LINK_UP, "frames arriving"
            self._cond.notify_all()

    def _set_link(self, state: str, reason: str) -> None:
        with self._cond:
            previous = self._link
            self._link, self._link_reason = state, reason
            self._cond.notify_all()
        if state != previous:
            level = logging.INFO if state == LINK_UP else logging.WARNING
            log.log(level, "%s: link %s -> %s (%s)", self._label, previous, state, reason)


class _OpenTimedOut(DriverTimeout):
    """The stream accepted the connection but sent no frame before the open timeout."""


class _MjpegHttpCapture:
    """A ``multipart/x-mixed-replace`` JPEG stream over HTTP(S), read part by part.

    Quacks like the part of ``cv2.VideoCapture`` the reader uses (``read``, ``get`` of
    the frame size, ``release``) and keeps each part's ``X-Timestamp`` and
    ``X-Frame-Sequence``. Opening connects, checks the reply and reads the first
    frame (as VideoCapture's open probes one), all within ``open_timeout_s``;
    later reads time out after ``read_timeout_s`` of silence.
    """

    def __init__(self, url: str, label: str, open_timeout_s: float, read_timeout_s: float) -> None:
        self._label = label
        self._read_timeout_s = read_timeout_s
        self.last_timestamp: float | None = None
        self.last_sequence: int | None = None
        self._size = (0, 0)
        parts = urllib.parse.urlsplit(url)
        if not parts.hostname:
            raise Disconnected(f"{label}: stream URL {url!r} names no host")
        secure = parts.scheme.lower() == "https"
        port = parts.port or (443 if secure else 80)
        path = (parts.path or "/") + (f"?{parts.query}" if parts.query else "")
        deadline = time.monotonic() + open_timeout_s
        try:
            sock = socket.create_connection((parts.hostname, port), timeout=open_timeout_s)
        except TimeoutError:
            raise _OpenTimedOut(f"{label}: no connection within the {open_timeout_s:.1f} s open timeout") from None
        except OSError as exc:
            raise Disconnected(f"{label}: cannot connect to the stream: {exc}") from exc
        try:
            if secure:
                sock = ssl.create_default_context().wrap_socket(sock, server_hostname=parts.hostname)
            self._sock = sock
            self._file = sock.makefile("rb")
            host = parts.hostname if parts.port is None else f"{parts.hostname}:{port}"
            request = f"GET {path} HTTP/1.0\r\nHost: {host}\r\nAccept: multipart/x-mixed-replace\r\n\r\n"
            sock.sendall(request.encode("ascii"))
            status = self._line()
            fields = status.split(None, 2)
            if len(fields) < 2 or not fields[0].startswith(b"HTTP/"):
                raise Disconnected(f"{label}: not an HTTP reply: {status[:60]!r}")
            headers = self._headers()
            if fields[1] != b"200":
                raise Disconnected(f"{label}: stream refused: HTTP {status.decode('latin-1').strip()}")
            content_type = headers.get("content-type", "")
            if "multipart/" not in content_type.lower() or "boundary=" not in content_type:
                raise Disconnected(f"{label}: not an MJPEG stream (Content-Type {content_type!r})")
            boundary = content_type.split("boundary=", 1)[1].split(";", 1)[0].strip().strip('"')
            self._boundary = boundary.removeprefix("--")
            sock.settimeout(max(0.001, deadline - time.monotonic()))
            self._first = self._read_part()  # probes a real frame, as VideoCapture's open does
            if self._first is None:
                raise Disconnected(f"{label}: stream ended before its first frame")
            sock.settimeout(read_timeout_s)
        except TimeoutError:
            self.release()
            raise _OpenTimedOut(
                f"{label}: stream sent no frame within the {open_timeout_s:.1f} s open timeout") from None
        except (OSError, ValueError) as exc:
            self.release()
            raise Disconnected(f"{label}: cannot read the stream: {exc}") from exc
        except BaseException:
            self.release()
            raise

    def _line(self) -> bytes:
        line = self._file.readline(8192)
        if not line:
            raise ConnectionError("stream ended")
        return line

    def _headers(self) -> dict[str, str]:
        headers: dict[str, str] = {}
        while True:
            line = self._line()
            if line in (b"\r\n", b"\n"):
                return headers
            key, sep, value = line.decode("latin-1").partition(":")
            if sep:
                headers[key.strip().lower()] = value.strip()

    def _read_part(self) -> np.ndarray | None:
        """The next part's decoded image (its stamps in ``last_*``); None at the end of the stream."""
        marker = f"--{self._boundary}".encode("latin-1")
        try:
            line = self._line()
            while line.strip() == b"":
                line = self._line()
            if not line.strip().startswith(marker):
                raise ValueError(f"expected the part boundary, got {line[:40]!r}")
            if line.strip() == marker + b"--":
                return None
            headers = self._headers()
        except ConnectionError:
            return None
        length = headers.get("content-length")
        if length is not None:
            size = int(length)
            if not 0 < size <= _MAX_PART_BYTES:
                raise ValueError(f"part of {size} bytes")
            body = self._file.read(size)
            if len(body) < size:
                return None
        else:
            # No length: the JPEG ends at its EOI marker.
            body = b""
            while not body.endswith(b"\xff\xd9"):
                chunk = self._file.readline(65536)
                if not chunk:
                    return None
                body += chunk
                if len(body) > _MAX_PART_BYTES:
                    raise ValueError("part without end")
        image = cv2.imdecode(np.frombuffer(body, np.uint8), cv2.IMREAD_COLOR)
        if image is None:
            raise ValueError("a part that is not a decodable image")
        try:
            self.last_timestamp = float(headers[TIMESTAMP_HEADER]) if TIMESTAMP_HEADER in headers else None
        except ValueError:
            self.last_timestamp = None
        try:
            self.last_sequence = int(headers[SEQUENCE_HEADER]) if SEQUENCE_HEADER in headers else None
        except ValueError:
            self.last_sequence = None
        self._size = (image.shape[1], image.shape[0])
        return image

    def read(self) -> tuple[bool, np.ndarray | None]:
        if self._first is not None:
            first, self._first = self._first, None
            return True, first
        try:
            image = self._read_part()
        except (OSError, ValueError) as exc:  # a timeout is an OSError too
            log.debug("%s: stream read failed: %s", self._label, exc)
            return False, None
        return image is not None, image

    def get(self, prop: int) -> float:
        if prop == cv2.CAP_PROP_FRAME_WIDTH:
            return float(self._size[0])
        if prop == cv2.CAP_PROP_FRAME_HEIGHT:
            return float(self._size[1])
        return -1.0

    def release(self) -> None:
        for part in (getattr(self, "_file", None), getattr(self, "_sock", None)):
            if part is not None:
                try:
                    part.close()
                except OSError:
                    pass


__all__ = [
    "FFMPEG_LOW_LATENCY_OPTIONS",
    "LINK_DOWN",
    "LINK_STALLED",
    "LINK_UP",
    "TIMESTAMP_HEADER",
    "VideoCaptureGrabber",
]
