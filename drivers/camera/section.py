"""The ``devices.cameras`` section of the OpenCV VideoCapture grabbers (``interface = "videocapture"``).

This module owns the cameras' configuration keys (the two sources, a V4L2 device or a
stream URL each, the image size every camera backend shares, and the grabbers' timing),
their validation, and the mapping of a parsed section onto ``StereoCamera.open``.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Any

from drivers import sections
from drivers.camera.grabber import STREAM_SCHEMES
from drivers.camera.stereo import StereoCamera
from drivers.spec import Str, interface_key, key, number

log = logging.getLogger(__name__)

INTERFACE = "videocapture"


def camera_source_problem(source: str) -> str | None:
    # The grabber's own rule: /dev/ opens with V4L2, a stream URL with FFmpeg (http: its multipart reader).
    if source.startswith("/dev/") or source.lower().startswith(STREAM_SCHEMES):
        return None
    return f"is neither a V4L2 device (/dev/videoN) nor a stream URL ({', '.join(STREAM_SCHEMES)})"


_SOURCE = Str(camera_source_problem, "/dev/videoN or stream URL")


@dataclass(frozen=True)
class VideoCaptureSection:
    """The two frame grabbers read through OpenCV (``drivers.camera.StereoCamera.open``)."""

    interface: str = interface_key(INTERFACE, "the cameras' backend")
    left: str = key("/dev/video0", _SOURCE, "left camera: V4L2 device or stream URL")
    right: str = key("/dev/video2", _SOURCE, "right camera: V4L2 device or stream URL")
    width: int = sections.width()
    height: int | None = sections.height()
    open_timeout_s: float = key(5.0, number(0.0, 60.0, lo_open=True), "wait for the first frame when opening", "s")
    read_timeout_s: float = key(1.0, number(0.0, 10.0, lo_open=True),
                                "a read silent this long counts as a stalled camera", "s")
    latency_s: float = key(0.02, number(0.0, 1.0),
                           "exposure to a frame being read; used only for frames without a timestamp", "s")
    timestamp_offset_s: float = key(0.0, number(0.0, 1.0),
                                    "subtracted from a frame's own timestamp to reach its start of exposure "
                                    "(V4L2 end-of-frame stamps: exposure + readout)", "s")

    def options(self) -> dict[str, Any]:
        """Keyword options of ``StereoCamera.open(self.left, self.right, **options)``."""
        return {"width": self.width, "height": self.height, "open_timeout_s": self.open_timeout_s,
                "read_timeout_s": self.read_timeout_s, "latency_s": self.latency_s,
                "timestamp_offset_s": self.timestamp_offset_s}

    def open(self) -> StereoCamera:
        """Open both grabbers (each waits for its first frame)."""
        log.info("cameras: opening %s and %s", self.left, self.right)
        return StereoCamera.open(self.left, self.right, **self.options())


__all__ = ["INTERFACE", "VideoCaptureSection", "camera_source_problem"]
