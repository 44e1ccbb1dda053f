"""The two cameras as one stereo pair: frames grabbed together and their time skew reported.

The cameras are not hardware-synchronised, so a pair is assembled in software:
both frames exposed (by their own timestamps) after the caller's ``after`` time
and, if they are more
than one frame period apart, the earlier camera is read again until the
closest pair is found (or the time budget runs out). The skew is reported in
``StereoFrame.skew_s`` so the caller can refuse a pair taken while moving.
Without ``after``, re-reading the camera that is behind never waits past the
moment the pair in hand would outgrow its grabbers' freshness limit, and the
pair is checked once more as it is handed out: a frame that was current when
it was grabbed but went stale meanwhile (its link stalled during the re-read)
never reaches the caller beside a fresh frame of the other camera; the pair is
assembled again, or the grab fails with that camera's error.
"""

from __future__ import annotations

import logging
import time
from typing import Any, Self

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
    def open(cls, left_source: str, right_source: str, width: int = 256, **grabber_options: Any) -> StereoCamera:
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
        """Both frames exposed after ``after`` (if given), as close together in time as possible.

        Without ``after`` both frames are current (see the grabbers' ``check_current``) as the
        pair is handed out: a pair that went stale while it was assembled is assembled again
        while ``timeout`` lasts; a camera that has no current frame raises its own error.
        """
        deadline = time.monotonic() + timeout
        while True:
            pair = self._assemble(after, deadline)
            if after is not None:
                return pair
            try:
                # A stall of the camera that was re-read makes its cached frame stale: never current.
                self.check_current(pair)
            except DriverTimeout:
                if time.monotonic() >= deadline:
                    raise
                log.debug("stereo pair went stale while assembled; assembling another")
                continue
            return pair

    def _assemble(self, after: float | None, deadline: float) -> StereoFrame:
        left = self.left.grab(after, max(0.0, deadline - time.monotonic()))
        right = self.right.grab(after, max(0.0, deadline - time.monotonic()))
        best = StereoFrame(left, right)
        for _ in range(_MAX_RESYNC_READS):
            if best.skew_s <= self.frame_period_s:
                break
            # Its next frame is about one frame period away on a live camera.
            wait = min(deadline - time.monotonic(), 3 * self.frame_period_s + 0.25)
            if after is None:
                # Not so long that the pair in hand outgrows its freshness (a frame period to spare).
                wait = min(wait, self.fresh_for(best) - self.frame_period_s)
            if wait <= 0:
                break
            # Advance the camera that is behind; keep the closest pair seen (both stay after `after`).
            left_behind = left.capture_time <= right.capture_time
            grabber, behind = (self.left, left) if left_behind else (self.right, right)
            try:
                newer = grabber.grab(after=behind.capture_time, timeout=wait)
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
        return best

    def fresh_for(self, pair: StereoFrame) -> float:
        """Seconds until the first frame of ``pair`` stops being current (0: one is not)."""
        return min(self.left.fresh_for(pair.left), self.right.fresh_for(pair.right))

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

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


__all__ = ["StereoCamera"]
