"""The NOVICE daemon package: the learned controller — vision, the paper's networks, their
trainer and store, the training procedures, the operations and the master controller —
and the command-line entry points with the scripted rig demo that ``make run`` shows;
the daemon's lifecycle and Zenoh API join it in their own issue. It never imports
PyBullet or ``simrig``: it sees the robot only through ``drivers``.
"""


class NovicedError(Exception):
    """Root of the errors the noviced package raises (store, training)."""
