"""Kinematic virtual backends, one per device interface: a platform (``VirtualBase``), an arm
(``VirtualArm``) and a pair of cameras (``VirtualCameras`` of two ``VirtualGrabber``s).

They are real backends, shipped like python-can's virtual bus: no hardware, no rig, no
PyBullet and no PTY (this package never imports ``pybullet`` or ``simrig``). Each
implements only its interface's private hooks, so the limit checks and the protective
stop (``inhibit``) are the interface's own, exactly as for the serial drivers. The
platform integrates moves, turns and velocities into its odometry (at once, or over a
modelled duration), the arm tracks its commanded joints and gripper, the cameras hand
out plain frames of the configured size with increasing timestamps. ``fault_stop`` on
the platform and the arm latches a fault as the hardware would (a bumper, a collision)
until ``clear_faults``. Select them with ``interface = "virtual"`` in a device section
(``drivers.virtual.sections``).
"""

from __future__ import annotations

from drivers.virtual.arm import VirtualArm
from drivers.virtual.base import VirtualBase
from drivers.virtual.cameras import VirtualCameras, VirtualGrabber

__all__ = ["VirtualArm", "VirtualBase", "VirtualCameras", "VirtualGrabber"]
