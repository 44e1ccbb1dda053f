"""Console entry points ``noviced`` (the daemon) and ``novice`` (its command client).

The daemon and the Zenoh client are built in their own issue; today ``noviced
demo`` runs the main job on the PyBullet rig (train or load, dock, grasp), and both
commands say plainly what is not there yet instead of pretending.
"""

from __future__ import annotations

import sys


def daemon_main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if args[:1] == ["demo"]:
        from noviced.demo import main

        return main(args[1:])
    sys.stderr.write(
        "noviced: the long-running daemon is not built yet.\n"
        "  noviced demo [--out DIR] [--seed N] [--data-dir DIR]   train (or load), dock and grasp on the PyBullet rig\n"
    )
    return 2


def client_main(argv: list[str] | None = None) -> int:
    sys.stderr.write("novice: the command client arrives with the daemon; there is no daemon to talk to yet.\n")
    return 2
