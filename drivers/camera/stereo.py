"""The two cameras as one stereo pair: frames grabbed together and their time skew reported.

The cameras are not hardware-synchronised, so a pair is assembled in software:
both frames exposed (by their own timestamps) after the caller's ``after`` time
and, if they are more
than one frame period apart, the earlier camera is read again until the
closest pair is found (or the time budget runs out). The skew is reported in
``StereoFrame.skew_s`` so the caller can refuse a pair taken while moving.
Without ``after``, the pair is checked once more as it is handed out: a frame
that was current when it was grabbed but went stale while the pair was being
assembled (re-reading the camera that is behind waits up to a few frame periods;
its link may stall meanwhile, or the frame outgrow its grabber's freshness limit)
fails the grab rather than reaching the caller beside a fresh frame of the other
camera.
"""

from __future__ import annotations

import logging
import time
from typing import Any

from drivers import DriverError, DriverTimeout
from drivers.interfaces import FrameGrabber, StereoFrame, StereoPair

log = logging.getLogger(__name__)

# How many extra frames of the earlier camera one grab may read to shrink the skew.
_MAX_RESYNC_READS = 4


class StereoCamera(StereoPair):
    """A left and a right :class:`FrameGrabber` grabbed as one pair.

    ``frame_period_s`` is the skew a pair may have without re-reading a camera
    (one frame period of the slower camera).
    """

    def __init__(self, left: FrameGrabber, right: FrameGrabber, frame_period_s: float = 1 / 30) -> None:
        if not frame_period_s > 0:
            raise ValueError(f"frame_period_s must be > 0, got {frame_period_s!r}")
        self.left = left
        self.right = right
        self.frame_period_s = float(frame_period_s)
        self._closed = False

    @classmethod
    def open(cls, left_source: str, right_source: str, width: int = 256, **grabber_options: Any) -> "StereoCamera":
        """Open two :class:`VideoCaptureGrabber`s named 'left' and 'right' (sources as for the grabber)."""
        from drivers.camera.grabber import VideoCaptureGrabber

        left = VideoCaptureGrabber(left_source, width=width, name="left", **grabber_options)
        try:
            right = VideoCaptureGrabber(right_source, width=width, name="right", **grabber_options)
        except BaseException:
            left.close()
            raise
        return cls(left, right)

    def grab(self, after: float | None = None, timeout: float = 2.0) -> StereoFrame:
        """Both frames exposed after ``after`` (if given), as close together in time as possible."""
        deadline = time.monotonic() + timeout
        left = self.left.grab(after, timeout)
        right = self.right.grab(after, max(0.0, deadline - time.monotonic()))
        best = StereoFrame(left, right)
        for _ in range(_MAX_RESYNC_READS):
            if best.skew_s <= self.frame_period_s:
                break
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                break
            # Advance the camera that is behind; keep the closest pair seen (both stay after `after`).
            left_behind = left.capture_time <= right.capture_time
            grabber, behind = (self.left, left) if left_behind else (self.right, right)
            try:
                # Its next frame is about one frame period away on a live camera.
                newer = grabber.grab(after=behind.capture_time, timeout=min(remaining, 3 * self.frame_period_s + 0.25))
            except DriverTimeout:
                break  # that camera is slow right now: the best pair so far will do
            if left_behind:
                left = newer
            else:
                right = newer
            candidate = StereoFrame(left, right)
            if candidate.skew_s >= best.skew_s:
                # Cameras at one frame rate keep their phase offset: more reads cannot help.
                break
            best = candidate
        if best.skew_s > self.frame_period_s:
            log.debug("stereo pair skew %.1f ms exceeds one frame period", best.skew_s * 1e3)
        if after is None:
            # Re-reading the camera that was behind can take a few frame periods; a stall of that
            # camera meanwhile makes its cached frame stale, and it must not pass for current.
            self.check_current(best)
        return best

    def check_current(self, pair: StereoFrame) -> None:
        """Raise (DriverTimeout naming the camera) if either frame of ``pair`` is no longer current."""
        self.left.check_current(pair.left)
        self.right.check_current(pair.right)

    def stats(self) -> dict[str, Any]:
        """Each grabber's own stats (when it has any)."""
        return {
            side: grabber.stats() if hasattr(grabber, "stats") else {}
            for side, grabber in (("left", self.left), ("right", self.right))
        }

    def close(self) -> None:
        """Close both grabbers (both are attempted even if the first fails)."""
        if self._closed:
            return
        self._closed = True
        error: DriverError | None = None
        for grabber in (self.left, self.right):
            try:
                grabber.close()
            except DriverError as exc:
                error = error or exc
        if error is not None:
            raise error

    def __enter__(self) -> "StereoCamera":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


__all__ = ["StereoCamera"]
