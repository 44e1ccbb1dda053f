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
import os
import signal
import stat
import sys
import threading
import tomllib
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from noviced.bus import BusConfigError, BusError, BusTls, key_prefix, zenoh_config
from noviced.bus.session import DEFAULT_ENDPOINT, _insert, _open, fleet_access_control
from noviced.commands import observer_verbs

log = logging.getLogger(__name__)


def read_access(path: Path) -> tuple[str, dict[str, dict[str, str]]]:
    """``--access FILE``: the Zenoh ``user:password`` dictionary it names (an absolute path, a
    file only its owner may read) and each user's role per robot (``"*"``: every robot).
    ``BusConfigError`` naming what is wrong."""
    try:
        data = tomllib.loads(path.read_text())
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise BusConfigError(f"--access {path}: {exc}") from exc
    unknown = sorted(set(data) - {"dictionary_file", "roles"})
    if unknown:
        raise BusConfigError(f"--access {path}: unknown keys {unknown} (dictionary_file, roles)")
    dictionary = data.get("dictionary_file")
    if not isinstance(dictionary, str) or not os.path.isabs(dictionary) or not os.path.isfile(dictionary):
        raise BusConfigError(f"--access {path}: dictionary_file must be the absolute path of a file, "
                             f"got {dictionary!r}")
    if os.stat(dictionary).st_mode & (stat.S_IRWXG | stat.S_IRWXO):
        raise BusConfigError(f"--access {path}: {dictionary} is readable by others: chmod 600 it")
    roles = data.get("roles")
    if not isinstance(roles, dict) or not roles:
        raise BusConfigError(f"--access {path}: [roles.USER] tables, ROBOT = \"commander\" | \"observer\"")
    grants: dict[str, dict[str, str]] = {}
    for user, table in roles.items():
        if not isinstance(table, dict) or not all(isinstance(v, str) for v in table.values()):
            raise BusConfigError(f"--access {path}: roles.{user} must map robots to role names")
        for robot in table:
            if robot != "*":
                key_prefix(robot)
        grants[user] = dict(table)
    return dictionary, grants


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
    parser.add_argument("--access", type=Path, metavar="FILE",
                        help="users and their role per robot (TOML: dictionary_file, [roles.USER] ROBOT = ROLE)")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    listen = args.listen or [DEFAULT_ENDPOINT]
    try:
        tls = BusTls(certificate=args.tls_certificate, private_key=args.tls_private_key, root_ca=args.tls_root_ca)
        config = zenoh_config("router", listen, args.connect, tls=tls if tls != BusTls() else None,
                              allow_plain_remote=args.allow_plain_remote)
        if args.access is not None:
            dictionary, grants = read_access(args.access)
            _insert(config, "transport/auth/usrpwd/dictionary_file", dictionary)
            _insert(config, "access_control", fleet_access_control(grants, observer_verbs()))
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
