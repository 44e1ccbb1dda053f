"""``novice-router`` (``noviced.router``) and a whole ``noviced`` joining it as a Zenoh client
(issue 15): the router killed with SIGKILL and started again on its endpoint, the daemon's
state reaches a client's subscription again and its commands work again, without restarting
the daemon or the client. Loopback only, multicast scouting off."""

from __future__ import annotations

import signal
import subprocess
import time
from pathlib import Path

import pytest
from test_bus import wait_for
from test_bus_recovery import _answers

from harness import DaemonProcess, RouterProcess, free_port
from harness.daemon import NOVICE
from noviced.bus import BusError, Client

pytestmark = pytest.mark.hil


def test_the_router_stops_cleanly_on_sigterm() -> None:
    with RouterProcess(f"tcp/127.0.0.1:{free_port()}") as router:
        router.proc.send_signal(signal.SIGTERM)
        assert router.proc.wait(10) == 0


def test_a_whole_noviced_in_client_mode_survives_its_router_killed_and_restarted(tmp_path: Path) -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with RouterProcess(endpoint) as first:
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
                assert wait_for(lambda: len(poses) > 3, 10), "no state through the router"
                first.kill()  # the router goes away, without a goodbye
                gone = time.monotonic()
                time.sleep(1.0)
                with RouterProcess(endpoint):
                    # Daemon and client both retry the endpoint; the same subscription and the
                    # same client carry on once they are back.
                    assert wait_for(lambda: _answers(client), 30), "commands never came back"
                    assert wait_for(lambda: any(t > gone + 1.0 for t in poses), 10), \
                        "state never reached the subscription again"
                    moved = client.call("move", {"mm": 50}, timeout=60)
                    assert moved["ok"], moved
            finally:
                subscription.close()
        finally:
            daemon.close()


VIRTUAL_ROBOT = ('[devices.base]\ninterface = "virtual"\nduration_scale = 1.0\n'
                 '[devices.arm]\ninterface = "virtual"\n[devices.cameras]\ninterface = "virtual"\n')
DOCK_TIMEOUT_S = 240.0


def test_three_robots_behind_two_meshed_routers_are_listed_docked_and_stopped_one_by_one(
        tmp_path: Path, trained_store) -> None:
    """Issue 15's fleet: robot one on router 1, robots two and three on router 2 (meshed with
    router 1), the client on router 1. It lists all three (`novice fleet`), docks robot two (on
    the rig, with the trained networks), and a stop to robot three stops robot three only:
    robot one's move goes on to its end. Robots one and three run on the virtual backend."""
    first, second = f"tcp/127.0.0.1:{free_port()}", f"tcp/127.0.0.1:{free_port()}"
    with RouterProcess(first), RouterProcess(second, connect=[first]):
        dirs = {name: tmp_path / name for name in ("one", "two", "three")}
        for path in dirs.values():
            path.mkdir()
        daemons = {
            "one": DaemonProcess(dirs["one"], robot="one", router=first, args=(), config_text=VIRTUAL_ROBOT),
            "two": DaemonProcess(dirs["two"], robot="two", router=second,
                                 data_dir=trained_store.copy_to(dirs["two"] / "data"),
                                 config_text="[sim]\ntime_scale = 10.0\nseed = 3\n"),
            "three": DaemonProcess(dirs["three"], robot="three", router=second, args=(), config_text=VIRTUAL_ROBOT),
        }
        try:
            for daemon in daemons.values():
                daemon.wait_ready()
            with Client("one", connect=first) as client:
                assert wait_for(lambda: client.robots() == ["one", "three", "two"], 15), client.robots()
                listed = subprocess.run([*NOVICE, "--connect", first, "fleet"], capture_output=True, text=True,
                                        timeout=60, check=False)
                assert listed.returncode == 0, listed.stderr
                lines = listed.stdout.splitlines()
                assert [line.split()[0] for line in lines] == ["one", "three", "two"], listed.stdout
                assert all("ready" in line for line in lines), listed.stdout
                heard: set[str] = set()
                health = client.subscribe("state/health", lambda topic, _v: heard.add(topic.split("/", 1)[0]),
                                          every_robot=True)
                try:  # every robot's state, through both routers, on one subscription
                    assert wait_for(lambda: heard == {"one", "two", "three"}, 10), heard
                finally:
                    health.close()

                docked = client.call("dock", robot="two", timeout=DOCK_TIMEOUT_S)
                assert docked["ok"], docked
                assert daemons["two"].truth()["target"]["held_and_lifted"]

                moves = {name: client.call("move", {"mm": 1500}, robot=name, wait=False) for name in ("one", "three")}
                assert all(reply["ok"] for reply in moves.values()), moves
                assert wait_for(lambda: all(client.call("status", robot=n)["job"]["state"] == "running"
                                          for n in ("one", "three")), 10)
                stopped = client.call("stop", robot="three")
                assert stopped["ok"] and stopped["estopped"], stopped
                three = client.call("status", robot="three")
                assert three["estopped"] and three["job"]["state"] in ("stopping", "estopped"), three
                one = client.call("status", robot="one")
                assert not one["estopped"] and one["job"]["state"] == "running", one
                assert not client.call("status", robot="two")["estopped"]
                assert wait_for(lambda: client.call("status", robot="one")["job"]["state"] == "done", 30), \
                    client.call("status", robot="one")["job"]
        finally:
            for daemon in daemons.values():
                daemon.close()


def test_behind_a_router_with_access_rules_a_commander_of_one_robot_only_observes_the_other(tmp_path: Path) -> None:
    """Issue 15: roles per robot on the router (``novice-router --access``): alice commands
    robot one and observes every other robot; each daemon logs in as its own user, commander
    of itself. Alice moves robot one, reads robot two's status, and cannot move or stop it."""
    passwords = {"alice": "alice-pw", "one": "one-pw", "two": "two-pw"}
    dictionary = tmp_path / "users.txt"
    dictionary.write_text("".join(f"{user}:{password}\n" for user, password in passwords.items()))
    dictionary.chmod(0o600)
    access = tmp_path / "access.toml"
    access.write_text(f'dictionary_file = "{dictionary}"\n[roles.alice]\none = "commander"\n"*" = "observer"\n'
                      '[roles.one]\none = "commander"\n[roles.two]\ntwo = "commander"\n')
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with RouterProcess(endpoint, options=["--access", str(access)]):
        daemons = {}
        for name in ("one", "two"):
            (tmp_path / name).mkdir()
            secret = tmp_path / name / "password"
            secret.write_text(passwords[name] + "\n")
            secret.chmod(0o600)
            daemons[name] = DaemonProcess(tmp_path / name, robot=name, router=endpoint, args=(),
                                          zenoh_text=f'user = "{name}"\npassword_file = "{secret}"\n',
                                          config_text=VIRTUAL_ROBOT)
        try:
            for daemon in daemons.values():
                daemon.wait_ready()
            with Client("one", connect=endpoint, user="alice", password="alice-pw") as alice:
                assert wait_for(lambda: alice.robots() == ["one", "two"], 15), alice.robots()
                assert alice.call("status", robot="two")["ok"]  # an observer of robot two
                moved = alice.call("move", {"mm": 20}, timeout=30)
                assert moved["ok"], moved  # the commander of robot one
                for verb, args in (("move", {"mm": 20}), ("stop", {})):
                    with pytest.raises(BusError, match="no daemon answered"):
                        alice.call(verb, args, robot="two", timeout=5)
                assert not alice.call("status", robot="two")["estopped"]
            with pytest.raises(BusError):
                Client("one", connect=endpoint, user="alice", password="wrong").close()
        finally:
            for daemon in daemons.values():
                daemon.close()
