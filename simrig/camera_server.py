"""The rig's camera server: the emulated cameras' frames as MJPEG streams over HTTP on loopback.

Frames reach :meth:`CameraServer.publish`, which encodes each to JPEG once. Each
client of ``/NAME.mjpg`` gets a ``multipart/x-mixed-replace`` stream; every part
carries ``Content-Type``, ``Content-Length``, ``X-Frame-Sequence`` and
``X-Timestamp`` (the frame's exposure time in seconds on the host's
CLOCK_MONOTONIC, as ``time.monotonic()`` reads it in any process on Linux).

Two ways of streaming:

* ``clocked=True`` (the rig: the world captures on the cameras' own clock and
  publishes every capture with its exposure time and the time it may be
  delivered): each stream has a V4L2-like ring of ``ring_buffers`` buffers. A
  frame enters a stream's ring at its delivery time and leaves it when it is
  written to the client; while the ring is full, newer frames are dropped for
  that stream (counted), as a V4L2 driver with no free buffer drops them. A
  reader that does not drain the stream therefore gets the oldest queued
  frames, never a repeat.
* ``clocked=False`` (a server fed by hand, as the camera tests do): the newest
  frame, at most ``max_fps`` new pictures a second; while nothing new is
  published the last frame is repeated at ``max_fps`` for ``full_rate_hold_s``,
  then at a lower keep-alive rate, each repeat stamped as a new exposure of the
  unchanged picture ``repeat_delay_s`` before it is sent (the way a real camera
  keeps streaming a static scene).

``/NAME.jpg`` is one snapshot, ``/`` a tiny HTML page showing every
stream and ``/stats`` the counters as JSON. Faults for tests: ``freeze`` (a
'stall'ed camera sends nothing, a 'stale' one repeats an old image) and
``disconnect``/``reconnect`` (streams closed, new ones refused with 503). The
driver that reads these streams is ``drivers.camera``; nothing here imports it.
"""

from __future__ import annotations

import http.server
import ipaddress
import itertools
import json
import logging
import math
import re
import socket
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Self

import cv2
import numpy as np

log = logging.getLogger(__name__)

BOUNDARY = "novice-camera-frame"
FREEZE_MODES = ("stall", "stale")
_NAME_PATTERN = re.compile(r"^[A-Za-z0-9_-]+$")
# How long close() waits for one client thread after its socket was shut down.
_JOIN_TIMEOUT_S = 5.0
# Send buffer of a clocked stream (the kernel doubles it): about two of the rig's JPEGs.
_CLOCKED_SNDBUF = 16384


@dataclass(frozen=True)
class _EncodedFrame:
    sequence: int
    jpeg: bytes
    publish_time: float  # host monotonic
    exposure_time: float  # host monotonic: when the state the frame shows was taken
    deliver_at: float  # host monotonic: not on the wire before this (the capture delay)


class _Camera:
    """Everything the server knows about one camera; guarded by ``cond``."""

    def __init__(self, name: str) -> None:
        self.name = name
        self.cond = threading.Condition()
        self.sequence = 0
        self.latest: _EncodedFrame | None = None
        self.frozen: _EncodedFrame | None = None  # what a 'stale' camera keeps repeating
        self.freeze_mode: str | None = None
        self.connected = True
        self.published = 0
        self.served = 0
        self.ring_dropped = 0  # clocked frames a full stream ring had no buffer for
        self.pending: list[_EncodedFrame] = []  # clocked frames not yet due for delivery, oldest first
        self.delivered: _EncodedFrame | None = None  # the newest clocked frame delivered
        self.rings: dict[int, list[_EncodedFrame]] = {}  # each open clocked stream's buffer ring
        self.sent: dict[int, int] = {}  # each open clocked stream's last sequence written
        self.stream_sockets: set[socket.socket] = set()

    def deliver_due(self, ring_buffers: int, now: float) -> float | None:
        """Move the frames due by ``now`` into every stream's ring (a full ring drops them, as a
        V4L2 driver with no free buffer does); the time the next one is due, or None. Called
        with ``cond`` held before every look at the rings, so a reader blocked in a write cannot
        make room that a real ring would not have had."""
        while self.pending and self.pending[0].deliver_at <= now:
            frame = self.pending.pop(0)
            if self.freeze_mode == "stall":
                continue  # a stalled camera sends nothing, to a stream opened later neither
            self.delivered = frame
            for ring in self.rings.values():
                if len(ring) < ring_buffers:
                    ring.append(frame)
                else:
                    self.ring_dropped += 1
        return self.pending[0].deliver_at if self.pending else None


class _HttpServer(http.server.ThreadingHTTPServer):
    """ThreadingHTTPServer whose client threads are named, tracked and joinable."""

    daemon_threads = True
    allow_reuse_address = True

    def __init__(self, address: tuple[str, int], owner: CameraServer) -> None:
        self.owner = owner
        self.client_lock = threading.Lock()
        self.client_threads: dict[threading.Thread, socket.socket] = {}
        self._client_numbers = itertools.count(1)
        super().__init__(address, _Handler)

    def process_request(self, request: Any, client_address: Any) -> None:
        thread = threading.Thread(
            target=self._serve_client,
            args=(request, client_address),
            name=f"camera-server-client-{next(self._client_numbers)}",
            daemon=True,
        )
        with self.client_lock:
            self.client_threads[thread] = request
        thread.start()

    def _serve_client(self, request: Any, client_address: Any) -> None:
        try:
            self.finish_request(request, client_address)
        except Exception:  # a client vanishing mid-write is normal for a stream
            log.debug("client %s ended with an error", client_address, exc_info=True)
        finally:
            self.shutdown_request(request)
            with self.client_lock:
                self.client_threads.pop(threading.current_thread(), None)

    def handle_error(self, request: Any, client_address: Any) -> None:
        log.debug("error serving %s", client_address, exc_info=True)  # noqa: LOG014 - socketserver calls handle_error() inside its except clause


class _Handler(http.server.BaseHTTPRequestHandler):
    server: _HttpServer
    protocol_version = "HTTP/1.0"
    server_version = "NoviceCameraServer/1.0"
    # A client that stops reading must not pin a thread for ever: sendall gives up after this.
    timeout = 10.0

    def setup(self) -> None:
        super().setup()
        # Each part is written with one sendall; without NODELAY Nagle would hold back its tail.
        self.connection.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)

    def log_message(self, format: str, *args: Any) -> None:  # stdlib signature
        log.debug("%s %s", self.address_string(), format % args)

    def do_GET(self) -> None:  # stdlib naming
        owner = self.server.owner
        path = self.path.split("?", 1)[0]
        if path in ("/", "/index.html"):
            self._send_body(200, "text/html; charset=utf-8", owner._index_html().encode())
        elif path == "/stats":
            self._send_body(200, "application/json", json.dumps(owner.stats(), indent=1).encode())
        elif path.endswith(".mjpg") and path[1:-5] in owner._cameras:
            owner._stream(self, owner._cameras[path[1:-5]])
        elif path.endswith(".jpg") and path[1:-4] in owner._cameras:
            owner._snapshot(self, owner._cameras[path[1:-4]])
        else:
            self._send_body(404, "text/plain", f"no such resource {path}\n".encode())

    def _send_body(self, status: int, content_type: str, body: bytes, extra: dict[str, str] | None = None) -> None:
        self.send_response(status)
        self.send_header("Content-Type", content_type)
        self.send_header("Content-Length", str(len(body)))
        self.send_header("Cache-Control", "no-cache, no-store")
        for key, value in (extra or {}).items():
            self.send_header(key, value)
        self.end_headers()
        self.wfile.write(body)


class CameraServer:
    """Serves each named camera's frames as an MJPEG stream on 127.0.0.1.

    ``publish`` may be called before ``start``; a stream client waits for the
    first published frame (so a grabber's open probes a real image). Unclocked
    (the default), an unchanged frame is repeated at ``max_fps`` for
    ``full_rate_hold_s`` after its publication, then at ``keepalive_fps``;
    clocked, every frame is sent once per stream through a ring of
    ``ring_buffers`` (see the module docstring).
    """

    def __init__(
        self,
        names: Sequence[str] = ("left", "right"),
        host: str = "127.0.0.1",
        port: int = 0,
        max_fps: float = 30.0,
        jpeg_quality: int = 90,
        keepalive_fps: float = 5.0,
        full_rate_hold_s: float = 0.5,
        clocked: bool = False,
        ring_buffers: int = 4,
        repeat_delay_s: float = 0.02,
    ) -> None:
        names = tuple(names)
        if not names:
            raise ValueError("at least one camera name is needed")
        for name in names:
            if not _NAME_PATTERN.match(name):
                raise ValueError(f"camera name {name!r} must match {_NAME_PATTERN.pattern}")
        if len(set(names)) != len(names):
            raise ValueError(f"camera names must be unique, got {names!r}")
        try:
            address = ipaddress.ip_address(host)
        except ValueError:
            raise ValueError(f"host must be a numeric loopback address, got {host!r}") from None
        if not (address.version == 4 and address.is_loopback):
            raise ValueError(f"the camera server binds only to IPv4 loopback, got {host!r}")
        if not 0 < max_fps <= 1000:
            raise ValueError(f"max_fps must be in (0, 1000], got {max_fps!r}")
        if not 0 < keepalive_fps <= max_fps:
            raise ValueError(f"keepalive_fps must be in (0, max_fps], got {keepalive_fps!r}")
        if not 0 <= full_rate_hold_s:
            raise ValueError(f"full_rate_hold_s must be >= 0, got {full_rate_hold_s!r}")
        if not 1 <= jpeg_quality <= 100:
            raise ValueError(f"jpeg_quality must be in 1..100, got {jpeg_quality!r}")
        if not (isinstance(ring_buffers, int) and 1 <= ring_buffers <= 32):
            raise ValueError(f"ring_buffers must be an integer in 1..32, got {ring_buffers!r}")
        if not 0 <= port <= 65535:
            raise ValueError(f"port must be in 0..65535, got {port!r}")
        self.names = names
        self.host = host
        self.max_fps = float(max_fps)
        self.keepalive_fps = float(keepalive_fps)
        self.full_rate_hold_s = float(full_rate_hold_s)
        self.jpeg_quality = int(jpeg_quality)
        if not 0 <= repeat_delay_s <= 1.0:
            raise ValueError(f"repeat_delay_s must be within 0..1 s, got {repeat_delay_s!r}")
        self.repeat_delay_s = float(repeat_delay_s)
        self.clocked = bool(clocked)
        self.ring_buffers = int(ring_buffers)
        self._requested_port = port
        self._cameras = {name: _Camera(name) for name in names}
        self._closing = threading.Event()
        self._epoch = time.monotonic()  # origin of the repeat grid
        self._httpd: _HttpServer | None = None
        self._serve_thread: threading.Thread | None = None
        self._lifecycle_lock = threading.Lock()

    # -- lifecycle -------------------------------------------------------
    def start(self) -> Self:
        with self._lifecycle_lock:
            if self._closing.is_set():
                raise RuntimeError("camera server already closed")
            if self._httpd is not None:
                return self
            self._httpd = _HttpServer((self.host, self._requested_port), self)
            self._serve_thread = threading.Thread(
                target=self._httpd.serve_forever,
                kwargs={"poll_interval": 0.1},
                name="camera-server",
                daemon=True,
            )
            self._serve_thread.start()
        log.info("camera server on http://%s:%d/ (cameras %s)", self.host, self.port, ", ".join(self.names))
        return self

    def close(self) -> None:
        """Stop serving, shut every client connection and join every thread. Idempotent."""
        with self._lifecycle_lock:
            if self._closing.is_set() and self._httpd is None:
                return
            self._closing.set()
            httpd, serve_thread = self._httpd, self._serve_thread
            self._httpd = self._serve_thread = None
        for camera in self._cameras.values():
            with camera.cond:
                camera.cond.notify_all()
        if httpd is None:
            return
        httpd.shutdown()  # returns once serve_forever has exited: no new client threads after this
        httpd.server_close()
        if serve_thread is not None:
            serve_thread.join()
        with httpd.client_lock:
            clients = list(httpd.client_threads.items())
        for _thread, sock in clients:
            _shutdown_socket(sock)
        for thread, _sock in clients:
            thread.join(_JOIN_TIMEOUT_S)
            if thread.is_alive():
                log.error("camera server client thread %s did not stop", thread.name)
        log.info("camera server closed")

    def __enter__(self) -> Self:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def port(self) -> int:
        if self._httpd is None:
            raise RuntimeError("camera server is not running: call start() first")
        return int(self._httpd.server_address[1])

    def url(self, name: str) -> str:
        """The MJPEG stream URL of camera ``name``, e.g. ``http://127.0.0.1:PORT/left.mjpg``."""
        self._camera(name)
        return f"http://{self.host}:{self.port}/{name}.mjpg"

    # -- the world's side ------------------------------------------------
    def publish(self, name: str, image: np.ndarray, exposure_time: float | None = None,
                deliver_at: float | None = None) -> int:
        """Publish a new BGR uint8 image (H x W x 3) for camera ``name``; returns its sequence number.

        ``exposure_time`` (host monotonic; default now) is when the state it shows was taken,
        ``deliver_at`` (default: at once) the earliest time it goes on the wire.
        """
        camera = self._camera(name)
        now = time.monotonic()
        exposure = now if exposure_time is None else float(exposure_time)
        deliver = now if deliver_at is None else float(deliver_at)
        if not (math.isfinite(exposure) and math.isfinite(deliver) and exposure <= deliver):
            raise ValueError(f"camera {name!r}: need finite exposure_time <= deliver_at, got {exposure!r}, {deliver!r}")
        if not isinstance(image, np.ndarray) or image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] != 3:
            shape = getattr(image, "shape", None)
            dtype = getattr(image, "dtype", None)
            raise ValueError(f"camera {name!r}: expected an H x W x 3 uint8 BGR image, got shape {shape} dtype {dtype}")
        ok, encoded = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, self.jpeg_quality])
        if not ok:
            raise ValueError(f"camera {name!r}: JPEG encoding failed for an image of shape {image.shape}")
        jpeg = encoded.tobytes()
        with camera.cond:
            camera.sequence += 1
            frame = _EncodedFrame(camera.sequence, jpeg, time.monotonic(), exposure, deliver)
            camera.latest = frame
            camera.published += 1
            if self.clocked:
                camera.deliver_due(self.ring_buffers, now)
                camera.pending.append(frame)
                camera.pending.sort(key=lambda f: f.deliver_at)
            camera.cond.notify_all()
            return camera.sequence

    def wait_served(self, name: str, sequence: int, timeout: float = 2.0) -> bool:
        """Block until every open clocked stream of camera ``name`` has written frame ``sequence``
        or a later one (the test harness: a change made by hand has reached every reader); False
        on timeout. A frozen or disconnected camera's streams are not waited for."""
        camera = self._camera(name)
        deadline = time.monotonic() + timeout
        with camera.cond:
            while True:
                if camera.freeze_mode is not None or not camera.connected or self._closing.is_set():
                    return True
                if all(sent >= sequence for sent in camera.sent.values()):
                    return True
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    return False
                camera.cond.wait(remaining)

    # -- faults ----------------------------------------------------------
    def freeze(self, name: str, mode: str | None) -> None:
        """'stall': open streams get nothing more; 'stale': they keep getting the current image; None: live."""
        if mode not in (None, *FREEZE_MODES):
            raise ValueError(f"freeze mode must be one of {FREEZE_MODES} or None, got {mode!r}")
        camera = self._camera(name)
        with camera.cond:
            if mode == "stale" and camera.freeze_mode != "stale":
                camera.frozen = camera.latest
            elif mode != "stale":
                camera.frozen = None
            camera.freeze_mode = mode
            camera.cond.notify_all()
        log.info("camera %s: freeze %s", name, mode)

    def disconnect(self, name: str) -> None:
        """Close camera ``name``'s streams and refuse new ones (HTTP 503) until :meth:`reconnect`."""
        camera = self._camera(name)
        with camera.cond:
            camera.connected = False
            sockets = list(camera.stream_sockets)
            camera.cond.notify_all()
        for sock in sockets:
            _shutdown_socket(sock)
        log.info("camera %s: disconnected (%d streams closed)", name, len(sockets))

    def reconnect(self, name: str) -> None:
        camera = self._camera(name)
        with camera.cond:
            camera.connected = True
            camera.cond.notify_all()
        log.info("camera %s: reconnected", name)

    def stats(self) -> dict[str, Any]:
        """Frames published and served and open stream clients, per camera."""
        cameras = {}
        for name, camera in self._cameras.items():
            with camera.cond:
                cameras[name] = {
                    "published": camera.published,
                    "served": camera.served,
                    "ring_dropped": camera.ring_dropped,
                    "clients": len(camera.stream_sockets),
                    "sequence": camera.sequence,
                    "freeze": camera.freeze_mode,
                    "connected": camera.connected,
                }
        return {"cameras": cameras, "clients": sum(c["clients"] for c in cameras.values())}

    # -- serving ---------------------------------------------------------
    def _camera(self, name: str) -> _Camera:
        try:
            return self._cameras[name]
        except KeyError:
            raise KeyError(f"no camera named {name!r}; cameras are {self.names}") from None

    def _next_frame(
        self, camera: _Camera, last_sequence: int | None, last_sent: float, last_new_sent: float
    ) -> _EncodedFrame | None:
        """Block until a part is due on one stream; None when the stream must end.

        ``max_fps`` caps new pictures (timed from the last new one sent); a repeat
        never delays a new picture, so a publish goes out at once unless the
        previous new picture left less than a frame period ago. Repeats follow
        the shared grid of :meth:`_next_tick`.
        """
        min_interval = 1.0 / self.max_fps
        keepalive_interval = 1.0 / self.keepalive_fps
        with camera.cond:
            while True:
                if self._closing.is_set() or not camera.connected:
                    return None
                wait_s: float | None = None
                mode = camera.freeze_mode
                source = camera.frozen if mode == "stale" else camera.latest
                if mode != "stall" and source is not None:
                    now = time.monotonic()
                    if mode != "stale" and source.sequence != last_sequence:
                        due_at = last_new_sent + min_interval
                    elif mode != "stale" and now - source.publish_time >= self.full_rate_hold_s:
                        due_at = self._next_tick(last_sent, keepalive_interval)
                    else:
                        # A stale camera looks alive: it streams at full rate, always the same picture.
                        due_at = self._next_tick(last_sent, min_interval)
                    if now >= due_at:
                        return source
                    wait_s = due_at - now
                camera.cond.wait(wait_s)

    def _next_tick(self, last_sent: float, interval: float) -> float:
        """The first repeat time after ``last_sent`` on a grid shared by every camera and client.

        Repeats on one grid go out together on all streams, like genlocked cameras,
        so a stereo pair of a static scene has no skew. At least half an interval
        after the previous part, so a new picture is not followed at once by a copy.
        """
        if not math.isfinite(last_sent):
            return last_sent  # nothing sent yet on this stream: due now
        earliest = last_sent + interval / 2
        return self._epoch + (math.floor((earliest - self._epoch) / interval) + 1) * interval

    def _stream(self, handler: _Handler, camera: _Camera) -> None:
        with camera.cond:
            refused = not camera.connected or self._closing.is_set()
            if not refused:
                camera.stream_sockets.add(handler.connection)
        if refused:
            handler._send_body(503, "text/plain", f"camera {camera.name} disconnected\n".encode())
            return
        try:
            handler.send_response(200)
            handler.send_header("Content-Type", f"multipart/x-mixed-replace; boundary={BOUNDARY}")
            handler.send_header("Cache-Control", "no-cache, no-store")
            handler.send_header("Pragma", "no-cache")
            handler.send_header("Connection", "close")
            handler.end_headers()
            handler.wfile.flush()
            if self.clocked:
                # A small send buffer, so the socket does not hide a deep queue behind the ring.
                handler.connection.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, _CLOCKED_SNDBUF)
                self._stream_clocked(handler, camera)
                return
            last_sequence: int | None = None
            last_sent = last_new_sent = float("-inf")
            while True:
                frame = self._next_frame(camera, last_sequence, last_sent, last_new_sent)
                if frame is None:
                    return
                # A repeat is a new exposure of the unchanged picture (a stale camera's too: it lies),
                # taken a capture delay before it goes out, never before the picture was published.
                if frame.sequence != last_sequence and camera.freeze_mode != "stale":
                    exposure = frame.exposure_time
                else:
                    exposure = max(frame.exposure_time, time.monotonic() - self.repeat_delay_s)
                part = _part_header(frame, exposure)
                # One write per part: the demuxer returns a frame as soon as Content-Length bytes are in.
                handler.wfile.write(part + frame.jpeg + b"\r\n")
                last_sent = time.monotonic()
                if frame.sequence != last_sequence:
                    last_new_sent = last_sent
                last_sequence = frame.sequence
                with camera.cond:
                    camera.served += 1
        except OSError as exc:  # client went away, or we shut the socket
            log.debug("camera %s: stream to %s ended: %s", camera.name, handler.client_address, exc)
        finally:
            with camera.cond:
                camera.stream_sockets.discard(handler.connection)

    def _stream_clocked(self, handler: _Handler, camera: _Camera) -> None:
        """Every clocked frame once, through this stream's own ring of ``ring_buffers``."""
        key = id(handler)
        with camera.cond:
            camera.deliver_due(self.ring_buffers, time.monotonic())
            # A new stream starts with the newest delivered frame, as a V4L2 open's first DQBUF.
            first = camera.delivered if camera.freeze_mode != "stall" else None
            ring = camera.rings[key] = [first] if first is not None else []
        try:
            while True:
                with camera.cond:
                    while True:
                        if self._closing.is_set() or not camera.connected:
                            return
                        next_due = camera.deliver_due(self.ring_buffers, time.monotonic())
                        if ring:
                            frame = ring.pop(0)
                            if camera.freeze_mode == "stale":
                                # A stale camera streams on at its rate, the frozen picture freshly stamped.
                                frozen = camera.frozen or frame
                                frame = _EncodedFrame(frame.sequence, frozen.jpeg, frame.publish_time,
                                                      frame.exposure_time, frame.deliver_at)
                            break
                        camera.cond.wait(None if next_due is None else max(0.0, next_due - time.monotonic()))
                # The loop above is left by return, or by break with a frame: mypy does not follow while True.
                handler.wfile.write(_part_header(frame, frame.exposure_time) + frame.jpeg + b"\r\n")  # type: ignore[possibly-undefined]
                with camera.cond:
                    camera.served += 1
                    camera.sent[key] = frame.sequence
                    camera.cond.notify_all()
        finally:
            with camera.cond:
                camera.rings.pop(key, None)
                camera.sent.pop(key, None)
                camera.cond.notify_all()

    def _snapshot(self, handler: _Handler, camera: _Camera) -> None:
        with camera.cond:
            connected = camera.connected
            mode = camera.freeze_mode
            frame = camera.frozen if mode == "stale" else camera.latest
        if not connected:
            handler._send_body(503, "text/plain", f"camera {camera.name} disconnected\n".encode())
        elif mode == "stall":
            handler._send_body(503, "text/plain", f"camera {camera.name} stalled\n".encode())
        elif frame is None:
            body = f"camera {camera.name} has no frame yet\n".encode()
            handler._send_body(503, "text/plain", body, {"Retry-After": "1"})
        else:
            handler._send_body(200, "image/jpeg", frame.jpeg, {"X-Frame-Sequence": str(frame.sequence),
                                                              "X-Timestamp": f"{frame.exposure_time:.6f}"})
            with camera.cond:
                camera.served += 1

    def _index_html(self) -> str:
        images = "\n".join(
            f'<figure><img src="/{name}.mjpg" alt="{name} camera"><figcaption>{name}</figcaption></figure>'
            for name in self.names
        )
        return (
            "<!doctype html><html><head><meta charset=utf-8><title>NOVICE rig cameras</title>"
            "<style>body{font-family:sans-serif}figure{display:inline-block;margin:8px}"
            "img{image-rendering:pixelated;width:512px}</style></head><body>"
            f"<h1>NOVICE rig cameras</h1>{images}<p><a href=/stats>stats</a></p></body></html>\n"
        )


def _part_header(frame: _EncodedFrame, exposure_time: float) -> bytes:
    return (
        f"--{BOUNDARY}\r\n"
        "Content-Type: image/jpeg\r\n"
        f"Content-Length: {len(frame.jpeg)}\r\n"
        f"X-Frame-Sequence: {frame.sequence}\r\n"
        f"X-Timestamp: {exposure_time:.6f}\r\n"
        "\r\n"
    ).encode("ascii")


def _shutdown_socket(sock: socket.socket) -> None:
    try:
        sock.shutdown(socket.SHUT_RDWR)
    except OSError:
        pass  # already closed by its own thread


__all__ = ["BOUNDARY", "FREEZE_MODES", "CameraServer"]
