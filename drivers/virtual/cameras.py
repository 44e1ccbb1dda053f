"""The virtual cameras: frame grabbers that synthesise plain frames on a fixed frame clock.

``VirtualGrabber`` owns a frame clock started when it opens: frame ``n`` is exposed at
``opened + n / frame_rate_hz`` (host ``time.monotonic()``), so timestamps and sequence
numbers increase monotonically and ``grab(after=t)`` waits for the first frame exposed
after ``t`` as a real grabber does. No thread runs: a frame is made when it is grabbed.
``VirtualCameras`` is the stereo pair of two of them on one clock (zero skew).
"""

from __future__ import annotations

import logging
import math
import threading
import time
from typing import Any, Self

import numpy as np

from drivers import Disconnected, DriverTimeout
from drivers.interfaces import Frame, FrameGrabber, StereoFrame, StereoPair

log = logging.getLogger(__name__)

GREY = 128  # every pixel of every channel: a plain image


class VirtualGrabber(FrameGrabber):
    """One camera without hardware: ``width`` x ``height`` frames at ``frame_rate_hz``.
    ``opened_at`` (monotonic) starts its frame clock (now if None)."""

    def __init__(self, name: str = "camera", width: int = 256, height: int | None = None,
                 frame_rate_hz: float = 30.0, opened_at: float | None = None) -> None:
        if not (isinstance(width, int) and width > 0):
            raise ValueError(f"camera {name!r}: width must be a positive integer, got {width!r}")
        if height is not None and not (isinstance(height, int) and height > 0):
            raise ValueError(f"camera {name!r}: height must be a positive integer or None, got {height!r}")
        if not (math.isfinite(frame_rate_hz) and frame_rate_hz > 0):
            raise ValueError(f"camera {name!r}: frame_rate_hz must be > 0, got {frame_rate_hz!r}")
        self.name = name
        self._size = (width, height if height is not None else width * 3 // 4)
        self.frame_period_s = 1.0 / float(frame_rate_hz)
        self._opened = time.monotonic() if opened_at is None else float(opened_at)
        self._lock = threading.Lock()
        self._closed = False
        self._grabbed = 0
        self._last_sequence: int | None = None

    @property
    def size(self) -> tuple[int, int]:
        return self._size

    def grab(self, after: float | None = None, timeout: float = 2.0) -> Frame:
        """The newest frame exposed by now, or with ``after`` the first one exposed after it
        (waited for; :class:`drivers.DriverTimeout` if that is more than ``timeout`` away)."""
        if not timeout >= 0:
            raise ValueError(f"camera {self.name!r}: timeout must be >= 0, got {timeout!r}")
        self._usable()
        now = time.monotonic()
        sequence = max(0, math.floor((now - self._opened) / self.frame_period_s))
        if after is not None and self._exposed(sequence) <= after:
            sequence = max(sequence, math.floor((after - self._opened) / self.frame_period_s) + 1)
            wait = self._exposed(sequence) - now
            if wait > timeout:
                raise DriverTimeout(f"camera {self.name!r} (virtual): no frame captured after t={after:.3f} "
                                    f"within {timeout:.2f} s (the next is {wait:.2f} s away)")
            time.sleep(max(0.0, wait))
            self._usable()
        return self._frame(sequence)

    def check_current(self, frame: Frame) -> None:
        self._usable()

    def stats(self) -> dict[str, Any]:
        with self._lock:
            return {"name": self.name, "source": "virtual", "backend": "virtual",
                    "link": "down" if self._closed else "up", "size": self._size,
                    "frames_grabbed": self._grabbed, "last_sequence": self._last_sequence}

    def close(self) -> None:
        with self._lock:
            self._closed = True

    def _frame(self, sequence: int) -> Frame:
        width, height = self._size
        with self._lock:
            self._grabbed += 1
            self._last_sequence = sequence
        return Frame(np.full((height, width, 3), GREY, dtype=np.uint8), self._exposed(sequence), sequence)

    def _exposed(self, sequence: int) -> float:
        return self._opened + sequence * self.frame_period_s

    def _usable(self) -> None:
        if self._closed:
            raise Disconnected(f"camera {self.name!r} (virtual): grabber is closed")


class VirtualCameras(StereoPair):
    """Two virtual grabbers, ``left`` and ``right``, on one frame clock: their frames of one
    grab are exposed at the same instant."""

    def __init__(self, width: int = 256, height: int | None = None, frame_rate_hz: float = 30.0) -> None:
        opened = time.monotonic()
        self.left = VirtualGrabber("left", width, height, frame_rate_hz, opened_at=opened)
        self.right = VirtualGrabber("right", width, height, frame_rate_hz, opened_at=opened)

    def grab(self, after: float | None = None, timeout: float = 2.0) -> StereoFrame:
        left = self.left.grab(after, timeout)
        self.right._usable()
        return StereoFrame(left, self.right._frame(left.sequence))  # the same exposure: one clock

    def check_current(self, pair: StereoFrame) -> None:
        self.left.check_current(pair.left)
        self.right.check_current(pair.right)

    def stats(self) -> dict[str, Any]:
        return {"left": self.left.stats(), "right": self.right.stats()}

    def close(self) -> None:
        self.left.close()
        self.right.close()

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


__all__ = ["VirtualCameras", "VirtualGrabber"]
