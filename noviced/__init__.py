"""The NOVICE daemon package: configuration, lifecycle, Zenoh API, the learned controller,
persistence and the command-line entry points. Until the daemon lands (its own issue),
it holds the entry points and the scripted rig demo that ``make run`` shows. It never
imports PyBullet or ``simrig``: it sees the robot only through ``drivers``.
"""
