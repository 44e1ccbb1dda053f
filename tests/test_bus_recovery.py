"""The bus through Zenoh faults (issue 6): the router the daemon joins going away (SIGKILL)
and coming back on the same endpoint, and a client killed in the middle of a command. The
daemon's side keeps running throughout and is reachable again; nothing but loopback is used,
multicast scouting off (``noviced.bus.zenoh_config``)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import threading
import time

from test_bus import ROBOT, free_endpoint, wait_for

from harness import RouterProcess
from noviced.bus import Bus, BusError, Client

_CLIENT_IN_A_COMMAND = textwrap.dedent(
    """
    import sys
    from noviced.bus import Client
    client = Client(sys.argv[1], connect=sys.argv[2])
    print("calling", flush=True)
    client.call("slow", timeout=60)
    """
)


def _answers(client: Client) -> bool:
    try:
        return client.call("status", timeout=1.0).get("ok") is True
    except BusError:
        return False


def test_the_daemon_reaches_clients_again_after_its_router_is_killed_and_restarted() -> None:
    endpoint = free_endpoint()
    with RouterProcess(endpoint) as first:
        bus = Bus(ROBOT, mode="peer", listen=[], connect=[endpoint])
        try:
            calls = []
            bus.serve("status", lambda args, reply: calls.append(1) or {"calls": len(calls)})
            with Client(ROBOT, connect=endpoint) as client:
                assert wait_for(lambda: _answers(client), timeout=10)
            first.kill()  # the router goes away, without a goodbye
            with RouterProcess(endpoint):
                # The daemon retries its connect endpoint (zenoh's 1 s .. 4 s backoff) and a
                # client arriving at the new router reaches it.
                with Client(ROBOT, connect=endpoint) as client:
                    assert wait_for(lambda: _answers(client), timeout=20), "the daemon never came back"
                    seen: list[object] = []
                    subscription = client.subscribe("state/health", lambda topic, value: seen.append(value))
                    try:  # and its state reaches subscribers again
                        assert wait_for(lambda: bus.publish_json("state/health", {"up": True}) or bool(seen), 10)
                    finally:
                        subscription.close()
        finally:
            bus.close()


def test_a_client_killed_in_the_middle_of_a_command_leaves_the_daemon_serving() -> None:
    bus, endpoint = _open_router_bus()
    started, finished = threading.Event(), threading.Event()

    def slow(args: dict, reply) -> dict:  # type: ignore[no-untyped-def]
        started.set()
        for step in range(10):
            reply({"step": step})  # progress to a client that is gone: must not break the job
            time.sleep(0.1)
        finished.set()
        return {"done": True}

    try:
        bus.serve("slow", slow, worker=True)
        bus.serve("status", lambda args, reply: {})
        proc = subprocess.Popen([sys.executable, "-c", _CLIENT_IN_A_COMMAND, ROBOT, endpoint],
                                stdout=subprocess.PIPE, text=True)
        try:
            assert proc.stdout is not None and proc.stdout.readline() == "calling\n"
            assert started.wait(10)
            os.kill(proc.pid, signal.SIGKILL)
        finally:
            proc.wait()
            if proc.stdout is not None:
                proc.stdout.close()
        assert finished.wait(10), "the job did not run to its end"
        with Client(ROBOT, connect=endpoint) as client:
            assert client.call("status", timeout=5.0)["ok"] is True
            assert client.call("slow", timeout=10.0)["done"] is True
    finally:
        bus.close()


def _open_router_bus() -> tuple[Bus, str]:
    from test_bus import open_bus

    return open_bus()
