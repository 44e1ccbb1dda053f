"""``novice-router``: a standalone Zenoh router for a lab's network of robots and clients.

Each ``noviced`` embeds a router by default, which is all one robot needs. With several robots,
or clients in another building, run routers of their own and point every daemon (``[zenoh]
mode = "client"``, ``connect``) and client (``novice --connect``) at one of them; routers that
``--connect`` to each other mesh, so a client on one reaches a robot on another. Zenoh's own
``zenohd`` does the same job and can be used instead; this command is that router with the
project's rules: multicast scouting off, every endpoint explicit, an endpoint off loopback
refused unless it is ``tls/`` (``--tls-certificate``, ``--tls-private-key``) or
``--allow-plain-remote`` says so (``noviced.bus.zenoh_config``).

It prints ``novice-router: up`` with its endpoints on stdout once it listens, and runs until
SIGTERM or SIGINT.
"""

from __future__ import annotations

import argparse
import logging
import signal
import sys
import threading
from collections.abc import Sequence
from typing import Any

from noviced.bus import BusError, BusTls, zenoh_config
from noviced.bus.session import DEFAULT_ENDPOINT, _open

log = logging.getLogger(__name__)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="novice-router", description=__doc__.split("\n\n")[0])
    parser.add_argument("--listen", action="append", metavar="ENDPOINT",
                        help=f"an endpoint to listen on (repeatable; default {DEFAULT_ENDPOINT})")
    parser.add_argument("--connect", action="append", default=[], metavar="ENDPOINT",
                        help="another router to mesh with (repeatable)")
    parser.add_argument("--tls-certificate", help="PEM certificate shown on tls/ listen endpoints")
    parser.add_argument("--tls-private-key", help="its PEM private key")
    parser.add_argument("--tls-root-ca", help="PEM certificate of the authority of the tls/ routers it connects to")
    parser.add_argument("--allow-plain-remote", action="store_true",
                        help="allow tcp/ or udp/ endpoints off loopback (unencrypted; otherwise refused)")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    listen = args.listen or [DEFAULT_ENDPOINT]
    try:
        tls = BusTls(certificate=args.tls_certificate, private_key=args.tls_private_key, root_ca=args.tls_root_ca)
        config = zenoh_config("router", listen, args.connect, tls=tls if tls != BusTls() else None,
                              allow_plain_remote=args.allow_plain_remote)
        session = _open(config, f"router, listen={listen}")
    except BusError as exc:
        sys.stderr.write(f"novice-router: {exc}\n")
        return 2
    stop = threading.Event()

    def on_signal(signum: int, _frame: Any) -> None:
        stop.set()

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    try:
        sys.stdout.write(f"novice-router: up, listening on {', '.join(listen)}"
                         + (f", meshed with {', '.join(args.connect)}" if args.connect else "") + "\n")
        sys.stdout.flush()
        while not stop.wait(1.0):
            pass
    finally:
        session.close()
    log.info("novice-router: stopped")
    return 0


if __name__ == "__main__":
    sys.exit(main())
