"""What lets a user see, keep and replay what the robot did: the daemon's publications and
commands turned into Foxglove channels (``channels``: both cameras with G, T and the edge as
image annotations, the platform and the arm as transforms, every ``state/*`` topic, the jobs,
the commands with their callers and replies, the log, the rig's truth when simulated), the
MCAP recorder those channels feed (``recorder``: rotation by size and age, a disk budget, a
full disk reported and never a stop of the robot), and the reader that ``novice replay``
republishes from (``replay``). Everything here works from the bus's taps: it sees what the
daemon published and answered, never the devices, so nothing in it can move the robot or
delay the control loop by more than a channel's log call."""

from __future__ import annotations

from noviced import NovicedError


class ViewError(NovicedError):
    """A recording cannot be opened, written or read (the message names the file and why)."""


__all__ = ["ViewError"]
