"""``noviced`` as a child process, as systemd would run it: its own configuration file, Zenoh
port and robot name, a notify socket standing in for systemd's (``READY=1``, ``STATUS=``,
``WATCHDOG=1`` are collected), its log in a file; the ``novice`` client beside it, as a
library (``client()``) or as the command a user types (``novice(...)``)."""

from __future__ import annotations

import logging
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, Self

from harness.errors import HarnessError
from harness.rig import RigClient
from noviced.bus import Client

log = logging.getLogger(__name__)


def free_port() -> int:
    """A TCP port on loopback that nothing listens on just now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        port: int = sock.getsockname()[1]
        return port


def auth_config(directory: Path, users: Mapping[str, tuple[str, str]]) -> str:
    """The ``[auth]`` tables (TOML) for ``users`` (name -> (role, password)), authentication
    on, each password in a file of its own in ``directory`` (mode 0600, as the daemon wants)."""
    text = "[auth]\nenabled = true\n"
    for name, (role, password) in users.items():
        secret = directory / f"{name}.pw"
        secret.write_text(password + "\n")
        secret.chmod(0o600)
        text += f'[[auth.users]]\nname = "{name}"\npassword_file = "{secret}"\nrole = "{role}"\n'
    return text


def wait_for_device(client: Client, name: str, state: str, timeout_s: float) -> dict[str, Any]:
    """The daemon's ``status`` once device ``name`` (base, arm, cameras) is ``state`` (up,
    down); :class:`HarnessError` with the devices as they were if not within ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    status: dict[str, Any] = {}
    while time.monotonic() < deadline:
        status = client.call("status")
        if status["devices"][name]["state"] == state:
            return status
        time.sleep(0.1)
    raise HarnessError(f"{name} not {state} within {timeout_s} s: {status.get('devices')}")


def process_alive(pid: int) -> bool:
    """Whether ``pid`` runs (a zombie has ended: its files and PTYs are closed)."""
    try:
        with open(f"/proc/{pid}/stat", "rb") as fh:
            return fh.read().rsplit(b")", 1)[1].split()[0] != b"Z"
    except OSError:
        return False


def console_script(name: str, module_main: str) -> list[str]:
    """The installed console script beside this interpreter (``.venv/bin/novice``), else the
    same entry point through this interpreter."""
    script = Path(sys.executable).with_name(name)
    if script.is_file() and os.access(script, os.X_OK):
        return [str(script)]
    module, function = module_main.split(":")
    return [sys.executable, "-c", f"import sys; from {module} import {function}; sys.exit({function}())"]


NOVICE = console_script("novice", "noviced.cli:client_main")
NOVICED = console_script("noviced", "noviced.cli:daemon_main")


class DaemonProcess:
    """``noviced --config FILE [ARGS]`` in ``workdir``: FILE names ``robot``, listens on a
    free loopback port, stores into ``data_dir`` (when given) and appends ``config_text``.

    With ``router`` (an endpoint) it is a Zenoh client of that router instead, and its
    ``endpoint`` is the router's; ``zenoh_text`` adds keys to its ``[zenoh]`` table. ``args``
    are the daemon's command line after ``--config``
    (``["--sim", "--seed", "3"]`` runs it on a rig of its own through ``harness.sim``; ``()``
    with ``device_config(info)`` in ``config_text`` runs it on a rig already running). Nothing waits here: call
    ``wait_ready()``. Several may run one after another in one ``workdir`` (the log is
    appended to)."""

    def __init__(self, workdir: Path, *, robot: str = "novice", args: Sequence[str] = ("--sim",),
                 config_text: str = "", data_dir: Path | None = None, log_to_terminal: bool = False,
                 router: str | None = None, zenoh_text: str = "") -> None:
        self.workdir = workdir
        self.robot = robot
        if router is None:  # its own router, on a free port
            self.endpoint = f"tcp/127.0.0.1:{free_port()}"
            zenoh = f'[zenoh]\nlisten = ["{self.endpoint}"]\n'
        else:  # a Zenoh client of the router at ``router``, where its clients connect too
            self.endpoint = router
            zenoh = f'[zenoh]\nmode = "client"\nconnect = ["{router}"]\n'
        self.port = int(self.endpoint.rsplit(":", 1)[1])  # where its clients connect
        self.data_dir = data_dir if data_dir is not None else workdir / "data"
        self.config = workdir / "noviced.toml"
        self.config.write_text(f'robot = "{robot}"\ndata_dir = "{self.data_dir}"\n' + zenoh + zenoh_text
                               + config_text)
        self.notify_path = workdir / "notify.sock"
        self.notify_path.unlink(missing_ok=True)  # a daemon before this one in the same directory
        self.notify = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.notify.bind(str(self.notify_path))
        self.notify.settimeout(0.5)
        self.messages: list[str] = []
        self.log_path = workdir / "noviced.log"
        # Its log to a file (a pipe nobody reads would block the daemon once full), or to
        # this process's own terminal.
        self._log = None if log_to_terminal else self.log_path.open("a")
        env = dict(os.environ, NOTIFY_SOCKET=str(self.notify_path))
        self.proc = subprocess.Popen([*NOVICED, "--config", str(self.config), *args], env=env,
                                     stdin=subprocess.DEVNULL, stdout=self._log,
                                     stderr=None if self._log is None else subprocess.STDOUT)
        self._client: Client | None = None
        self._rig: RigClient | None = None  # its address is the daemon's for its life

    # -- systemd's view ---------------------------------------------------------------------
    def wait_for(self, text: str, timeout_s: float) -> bool:
        """Whether a notify message containing ``text`` arrives within ``timeout_s`` (False
        at once if the daemon exits)."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if any(text in m for m in self.messages):
                return True
            if self.proc.poll() is not None:
                return False
            try:
                self.messages.append(self.notify.recv(4096).decode())
            except TimeoutError:
                pass
        return False

    def wait_ready(self, timeout_s: float = 120.0) -> None:
        """Wait for ``READY=1``; :class:`HarnessError` with the daemon's log if it does not come."""
        if not self.wait_for("READY=1", timeout_s):
            raise HarnessError(f"noviced not ready (exit {self.proc.poll()}, notified {self.messages}):\n"
                                 f"{self.log_text()}")

    def log_text(self, tail: int = 4000) -> str:
        if self._log is None:
            return "(its log went to the terminal)"
        self._log.flush()
        return self.log_path.read_text(errors="replace")[-tail:]

    # -- the client's view ------------------------------------------------------------------
    def client(self) -> Client:
        """A ``noviced.bus.Client`` on the daemon's endpoint (one, kept until ``close()``)."""
        if self._client is None:
            self._client = Client(self.robot, connect=self.endpoint)
        return self._client

    def forget_client(self) -> None:
        """Close the kept client (a test that must see the daemon with no session open)."""
        if self._client is not None:
            self._client.close()
            self._client = None

    def novice(self, *args: str, timeout_s: float = 60.0) -> subprocess.CompletedProcess[str]:
        """The command client, as a user runs it."""
        return subprocess.run([*NOVICE, "--connect", self.endpoint, "--robot", self.robot, *args], check=False,
                              stdin=subprocess.DEVNULL, capture_output=True, text=True, timeout=timeout_s)

    def start_novice(self, *args: str) -> subprocess.Popen[str]:
        return subprocess.Popen([*NOVICE, "--connect", self.endpoint, "--robot", self.robot, *args],
                                stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)

    def status(self) -> dict[str, Any]:
        reply = self.client().call("status")
        assert reply["ok"], reply
        return reply

    def rig(self) -> RigClient:
        """The rig's control interface (the daemon reports where it is, when it runs on one)."""
        if self._rig is None:
            info = self.status().get("rig")
            if info is None:
                raise HarnessError("this daemon runs on no rig (status has no 'rig')")
            self._rig = RigClient(info["control"])
        return self._rig

    def truth(self) -> dict[str, Any]:
        return self.rig().truth()

    # -- the end ----------------------------------------------------------------------------
    def stop(self, timeout_s: float = 30.0) -> int:
        """SIGTERM, as systemd stops it: the daemon parks, saves and exits (0 when all went
        well); killed if it has not within ``timeout_s``."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                log.warning("noviced did not stop within %g s of SIGTERM: killed", timeout_s)
                self.proc.kill()
                self.proc.wait()
        return self.proc.returncode

    def kill(self) -> None:
        """SIGKILL, as a power cut would end it: nothing of its own shutdown runs."""
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait()

    def close(self) -> None:
        self.forget_client()
        self.stop()
        if self._log is not None:
            self._log.close()
        self.notify.close()
        self.notify_path.unlink(missing_ok=True)

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()
