"""The harness: what starts the PyBullet rig, the daemon and a fleet's router as processes
and talks to the rig's control interface, shared by the tests, the benchmarks and ``make
run``. It owns ``RigProcess`` (``novice-rig`` as a child), ``RigClient`` (the rig's ground
truth over plain HTTP), ``DaemonProcess`` (``noviced`` as a child with its own port, robot
name, notify socket and log), ``RouterProcess`` (``novice-router`` as a child), the
simulation launcher ``harness.sim`` (behind ``noviced --sim``: the rig, a configuration
written for it, the ordinary daemon on it) and the demo ``make run`` runs. The daemon never
imports it, and it never imports PyBullet: the rig runs in its own process.
"""

from harness.daemon import DaemonProcess, free_port
from harness.errors import HarnessError
from harness.rig import RigClient, RigProcess, device_config
from harness.router import RouterProcess

__all__ = ["DaemonProcess", "HarnessError", "RigClient", "RigProcess", "RouterProcess", "device_config", "free_port"]
