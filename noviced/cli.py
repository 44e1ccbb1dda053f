"""Console entry points ``noviced`` (the daemon) and ``novice`` (its command client).

``noviced`` runs the daemon (``noviced.daemon``); ``noviced demo`` runs the main job on
the PyBullet rig without it (train or load, dock, grasp); ``novice`` is the command client
(``noviced.client``).
"""

from __future__ import annotations

import sys


def daemon_main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if args[:1] == ["demo"]:
        from noviced.demo import main

        return main(args[1:])
    from noviced.daemon import main as daemon

    return daemon(args)


def client_main(argv: list[str] | None = None) -> int:
    from noviced.client import main

    return main(sys.argv[1:] if argv is None else argv)
