"""Camera drivers: frame grabbers read through OpenCV's VideoCapture (a V4L2 device or a
stream URL, such as the rig's MJPEG streams) with a newest-frame background reader,
and the stereo pair built from two of them. Errors are the ``drivers`` exceptions:
Disconnected while a source is gone, DriverTimeout when it is silent.
"""

from __future__ import annotations

from drivers.camera.grabber import LINK_DOWN, LINK_STALLED, LINK_UP, VideoCaptureGrabber
from drivers.camera.stereo import StereoCamera

__all__ = ["LINK_DOWN", "LINK_STALLED", "LINK_UP", "StereoCamera", "VideoCaptureGrabber"]
