"""The ``StereoPair`` contract, run over every camera backend the registry opens.

Each test gets a pair opened by ``drivers.open_cameras`` from a plain section: the virtual
backend, and the OpenCV grabbers reading the rig's camera server (MJPEG over HTTP on
loopback; no PyBullet). Only public behaviour is asserted: frames of the size asked for,
exposure times and sequence numbers that only increase, ``grab(after=t)`` handing out
frames exposed after ``t``, both links up in ``stats()``, a closed pair refusing to grab.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pytest

import drivers
from drivers import DriverError
from drivers.interfaces import StereoPair

WIDTH, HEIGHT = 256, 192


def _virtual(tmp_path: Path) -> Iterator[StereoPair]:
    cameras = drivers.open_cameras({"interface": "virtual", "width": WIDTH, "height": HEIGHT})
    try:
        yield cameras
    finally:
        cameras.close()


def _stream_rig(tmp_path: Path) -> Iterator[StereoPair]:
    from simrig.camera_server import CameraServer

    with CameraServer(("left", "right"), max_fps=30.0) as server:
        for name in server.names:
            server.publish(name, np.full((HEIGHT, WIDTH, 3), 90, dtype=np.uint8))
        cameras = drivers.open_cameras({"interface": "videocapture", "left": server.url("left"),
                                        "right": server.url("right"), "width": WIDTH, "open_timeout_s": 3.0})
        try:
            yield cameras
        finally:
            cameras.close()


BACKENDS: dict[str, Callable[[Path], Iterator[StereoPair]]] = {"virtual": _virtual, "stream-rig": _stream_rig}


@pytest.fixture(params=sorted(BACKENDS))
def cameras(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[StereoPair]:
    yield from BACKENDS[request.param](tmp_path)


def test_frames_have_the_configured_size(cameras: StereoPair) -> None:
    assert isinstance(cameras, StereoPair)
    pair = cameras.grab(timeout=3.0)
    for frame in (pair.left, pair.right):
        assert frame.image.shape == (HEIGHT, WIDTH, 3) and frame.image.dtype == np.uint8
    cameras.check_current(pair)  # just grabbed: current


def test_timestamps_and_sequences_increase_and_after_is_honoured(cameras: StereoPair) -> None:
    previous = cameras.grab(timeout=3.0)
    for _ in range(4):
        t = time.monotonic()
        pair = cameras.grab(after=t, timeout=3.0)
        assert pair.left.capture_time > t and pair.right.capture_time > t
        assert pair.left.capture_time <= time.monotonic()
        for side in ("left", "right"):
            now, before = getattr(pair, side), getattr(previous, side)
            assert now.capture_time > before.capture_time and now.sequence > before.sequence
        assert pair.skew_s < 0.25
        previous = pair


def test_stats_show_both_links_up(cameras: StereoPair) -> None:
    cameras.grab(timeout=3.0)
    stats = cameras.stats()
    assert {side: stats[side]["link"] for side in ("left", "right")} == {"left": "up", "right": "up"}


def test_a_closed_pair_refuses_to_grab(cameras: StereoPair) -> None:
    cameras.grab(timeout=3.0)
    cameras.close()
    with pytest.raises(DriverError):
        cameras.grab(timeout=0.5)
