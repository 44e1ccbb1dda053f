"""``novice-router`` (``noviced.router``) and a whole ``noviced`` joining it as a Zenoh client
(issue 15): the router killed with SIGKILL and started again on its endpoint, the daemon's
state reaches a client's subscription again and its commands work again, without restarting
the daemon or the client. Loopback only, multicast scouting off."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest

from harness import DaemonProcess, free_port
from noviced.bus import BusError, Client

pytestmark = pytest.mark.hil


@contextmanager
def router_process(listen: str, *connect: str) -> Iterator[subprocess.Popen[str]]:
    """``novice-router --listen LISTEN [--connect ...]``, once it says it is up; SIGKILLed after."""
    args = [sys.executable, "-m", "noviced.router", "--listen", listen]
    for endpoint in connect:
        args += ["--connect", endpoint]
    proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    try:
        assert proc.stdout is not None
        line = proc.stdout.readline()
        assert line.startswith("novice-router: up"), line
        yield proc
    finally:
        if proc.poll() is None:
            os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
        if proc.stdout is not None:
            proc.stdout.close()


def _until(condition, timeout_s: float) -> bool:  # type: ignore[no-untyped-def]
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if condition():
            return True
        time.sleep(0.2)
    return False


def _answers(client: Client) -> bool:
    try:
        return client.call("status", timeout=2.0).get("ok") is True
    except BusError:
        return False


def test_the_router_stops_cleanly_on_sigterm() -> None:
    with router_process(f"tcp/127.0.0.1:{free_port()}") as proc:
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(10) == 0


def test_a_whole_noviced_in_client_mode_survives_its_router_killed_and_restarted(tmp_path: Path) -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with router_process(endpoint) as first:
        daemon = DaemonProcess(tmp_path, robot="routed", router=endpoint,
                               config_text="[sim]\ntime_scale = 10.0\n")
        try:
            daemon.wait_ready()
            client = daemon.client()
            assert client.call("config")["config"]["zenoh"]["mode"] == "client"
            poses: list[float] = []

            def on_pose(_topic: str, _value: object) -> None:
                poses.append(time.monotonic())

            subscription = client.subscribe("state/pose", on_pose)
            try:
                assert _until(lambda: len(poses) > 3, 10), "no state through the router"
                os.kill(first.pid, signal.SIGKILL)  # the router goes away, without a goodbye
                first.wait()
                gone = time.monotonic()
                time.sleep(1.0)
                with router_process(endpoint):
                    # Daemon and client both retry the endpoint; the same subscription and the
                    # same client carry on once they are back.
                    assert _until(lambda: _answers(client), 30), "commands never came back"
                    assert _until(lambda: any(t > gone + 1.0 for t in poses), 10), \
                        "state never reached the subscription again"
                    moved = client.call("move", {"mm": 50}, timeout=60)
                    assert moved["ok"], moved
            finally:
                subscription.close()
        finally:
            daemon.close()
