"""The ``StereoPair`` contract, run over every camera backend the registry opens.

Each test gets a pair opened by ``drivers.open_cameras`` from a plain section: the virtual
backend, and the OpenCV grabbers reading the rig's camera server (MJPEG over HTTP on
loopback; no PyBullet); with ``--robot=CONFIG``, also the cameras that configuration names.
Only public behaviour is asserted: frames of the size asked for,
exposure times and sequence numbers that only increase, ``grab(after=t)`` handing out
frames exposed after ``t``, both links up in ``stats()``, a closed pair refusing to grab.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pytest
from conftest import ROBOT_BACKEND, contract_backends, robot_section

import drivers
from drivers import DriverError
from drivers.interfaces import StereoPair

pytestmark = [pytest.mark.hil, pytest.mark.hardware_safe]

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


def _robot(config: pytest.Config) -> Iterator[StereoPair]:
    cameras = drivers.open_cameras(robot_section(config, "cameras"))  # the grabbers' own size
    try:
        yield cameras
    finally:
        cameras.close()


BACKENDS: dict[str, Callable[[Path], Iterator[StereoPair]]] = {"virtual": _virtual, "stream-rig": _stream_rig}


def pytest_generate_tests(metafunc: pytest.Metafunc) -> None:
    if "cameras" in metafunc.fixturenames:
        metafunc.parametrize("cameras", contract_backends(metafunc.config, BACKENDS), indirect=True)


@pytest.fixture
def cameras(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[StereoPair]:
    if request.param == ROBOT_BACKEND:
        yield from _robot(request.config)
    else:
        yield from BACKENDS[request.param](tmp_path)


@pytest.fixture
def size(request: pytest.FixtureRequest) -> tuple[int | None, int | None]:
    """The width and height the cameras' section asks for (None: the grabber's own)."""
    if request.node.callspec.params["cameras"] != ROBOT_BACKEND:
        return WIDTH, HEIGHT
    section = drivers.registry.parse_cameras(robot_section(request.config, "cameras"))
    return section.width, section.height


def test_frames_have_the_configured_size(cameras: StereoPair, size: tuple[int | None, int | None]) -> None:
    assert isinstance(cameras, StereoPair)
    pair = cameras.grab(timeout=3.0)
    width, height = size
    assert pair.left.image.shape == pair.right.image.shape
    for frame in (pair.left, pair.right):
        rows, columns, channels = frame.image.shape
        assert (channels, frame.image.dtype) == (3, np.uint8)
        assert (width is None or columns == width) and (height is None or rows == height), (frame.image.shape, size)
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
