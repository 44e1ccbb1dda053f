"""Console entry points ``noviced`` (the daemon) and ``novice`` (its command client).

``noviced`` runs the daemon (``noviced.daemon``; ``noviced --sim`` on the PyBullet rig, through
the launcher ``harness.sim``); ``novice`` is the command client (``noviced.client``). The main
job on the rig, ``make run``, is ``python -m harness.demo``.
"""

from __future__ import annotations

import sys


def daemon_main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    from noviced.daemon import main as daemon

    return daemon(args)


def client_main(argv: list[str] | None = None) -> int:
    from noviced.client import main

    return main(sys.argv[1:] if argv is None else argv)
