"""simrig: the whole NOVICE robot emulated in PyBullet for tests, benchmarks and demos — device
models, the world, serial emulators on PTYs speaking the real protocols, the camera server,
faults and perturbations, the control interface and ``novice-rig``. The daemon never imports
it. ``SimrigError`` is the root of the errors it raises about its own inputs.
"""


class SimrigError(Exception):
    """Root of simrig's own errors (a bad scene, a bad control request)."""
