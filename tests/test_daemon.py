"""``noviced --sim`` end to end: the daemon as a subprocess with a test NOTIFY_SOCKET, the
PyBullet rig as its child, commands and state over Zenoh on loopback (issue 4's acceptance,
the part built so far). The rig's ground truth is read over its HTTP control interface,
whose address the daemon reports in ``status``.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
import urllib.request
from pathlib import Path
from typing import Any, Iterator

import pytest

from noviced.bus import Client

pytestmark = pytest.mark.hil

ROBOT = "daemontest"


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


class Daemon:
    def __init__(self, tmp: Path, extra_config: str = "") -> None:
        self.port = _free_port()
        self.data_dir = tmp / "data"
        self.config = tmp / "noviced.toml"
        self.config.write_text(
            f'robot = "{ROBOT}"\ndata_dir = "{self.data_dir}"\n'
            f'[zenoh]\nlisten = ["tcp/127.0.0.1:{self.port}"]\n'
            "[sim]\ntime_scale = 10.0\nseed = 3\n" + extra_config)
        self.notify_path = tmp / "notify.sock"
        self.notify = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.notify.bind(str(self.notify_path))
        self.notify.settimeout(0.5)
        self.messages: list[str] = []
        env = dict(os.environ, NOTIFY_SOCKET=str(self.notify_path))
        self.proc = subprocess.Popen([sys.executable, "-m", "noviced.daemon", "--sim", "--config", str(self.config)],
                                     env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        self.client: Client | None = None

    def wait_for(self, text: str, timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if any(text in m for m in self.messages):
                return True
            if self.proc.poll() is not None:
                return False
            try:
                self.messages.append(self.notify.recv(4096).decode())
            except socket.timeout:
                pass
        return False

    def connect(self) -> Client:
        self.client = Client(ROBOT, connect=f"tcp/127.0.0.1:{self.port}")
        return self.client

    def truth(self, status: dict[str, Any]) -> dict[str, Any]:
        with urllib.request.urlopen(status["rig"]["control"] + "/truth", timeout=10) as reply:
            return json.loads(reply.read())["result"]

    def close(self) -> None:
        if self.client is not None:
            self.client.close()
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=15)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        if self.proc.stderr is not None:
            self.proc.stderr.close()
        self.notify.close()


@pytest.fixture
def daemon(tmp_path: Path) -> Iterator[Daemon]:
    d = Daemon(tmp_path)
    try:
        assert d.wait_for("READY=1", 90), (d.messages, d.proc.poll())
        yield d
    finally:
        d.close()


def test_ready_watchdog_status_and_state_topics(daemon):
    assert daemon.wait_for("WATCHDOG=1", 5)
    client = daemon.connect()
    status = client.call("status")
    assert status["ok"] and status["robot"] == ROBOT and status["estopped"] is False
    assert status["loop"]["iterations"] > 0
    seen: dict[str, int] = {}
    arms: list[dict[str, Any]] = []
    done = threading.Event()

    def count(topic: str, value: Any) -> None:
        seen[topic] = seen.get(topic, 0) + 1
        if topic == "state/arm":
            arms.append(value)
        if all(seen.get(f"state/{t}", 0) >= 2 for t in ("pose", "arm", "job", "health")):
            done.set()

    subscription = client.subscribe("state/*", count)
    try:
        assert done.wait(10), seen
        assert client.call("joints", {"deg": [5, 80, -70, -100, 0]}, timeout=30)["ok"]
        assert client.call("grip", {"mm": 40}, timeout=30)["ok"]
        arms.clear()
        deadline = time.monotonic() + 10
        while not (arms and arms[-1]["commanded_deg"] == [5, 80, -70, -100, 0]) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert arms and arms[-1]["commanded_deg"] == [5, 80, -70, -100, 0], arms[-1:]
        assert arms[-1]["gripper_command_mm"] == 40
    finally:
        subscription.close()


def test_bad_commands_get_errors_and_move_nothing(daemon):
    client = daemon.connect()
    status = client.call("status")
    before = daemon.truth(status)["platform"]["pose"]
    cases = [("move", {"mm": "far"}, "bad_args"), ("move", {"mm": 1e9}, "out_of_range"),
             ("move", {"mm": 10, "speed": 3}, "bad_args"), ("turn", {}, "bad_args"),
             ("joints", {"deg": [0, 90]}, "bad_args"), ("joints", {"deg": [0, 200, 0, 0, 0]}, "out_of_range"),
             ("grip", {"mm": -5}, "out_of_range"), ("fly", {}, "unknown_verb")]
    for verb, args, code in cases:
        reply = client.call(verb, args)
        assert reply["ok"] is False and reply["error"]["code"] == code, (verb, args, reply)
    # Not JSON at all: the raw payload through the session.
    replies = list(client.session.get(f"novice/{ROBOT}/cmd/move", payload=b"{not json", timeout=5))
    assert len(replies) == 1 and replies[0].err is not None
    assert json.loads(replies[0].err.payload.to_bytes())["error"]["code"] == "bad_payload"
    after = daemon.truth(client.call("status"))
    assert after["platform"]["pose"] == before and after["arm"]["moving"] is False


def test_move_then_e_stop_during_a_move_holds_until_reset(daemon):
    client = daemon.connect()
    status = client.call("status")
    reply = client.call("move", {"mm": 150}, timeout=30)
    assert reply["ok"] and abs(reply["odometry"]["x_mm"] - 150) < 5, reply
    moved = daemon.truth(status)["platform"]["pose"]
    assert moved["x_mm"] ** 2 + moved["y_mm"] ** 2 > 140 ** 2
    outcome: dict[str, Any] = {}
    mover = threading.Thread(target=lambda: outcome.update(client.call("move", {"mm": -4800}, timeout=60)))
    mover.start()
    time.sleep(1.0)  # backwards, away from the table: under way for ~24 s of robot time
    stopped = client.call("stop")
    mover.join(30)
    assert stopped["ok"] and stopped["estopped"]
    assert outcome.get("ok") is False and outcome["error"]["code"] == "estopped", outcome
    truth = daemon.truth(status)
    assert truth["platform"]["moving"] is False and truth["arm"]["moving"] is False
    assert client.call("move", {"mm": 10})["error"]["code"] == "estopped"
    assert client.call("reset")["ok"]
    assert client.call("move", {"mm": 10}, timeout=30)["ok"]


def test_sigterm_exits_0_within_5_s_with_state_saved_and_the_rig_gone(daemon):
    client = daemon.connect()
    rig_pid = client.call("status")["rig"]["pid"]
    client.close()
    daemon.client = None
    started = time.monotonic()
    daemon.proc.send_signal(signal.SIGTERM)
    code = daemon.proc.wait(timeout=15)
    took = time.monotonic() - started
    assert code == 0, daemon.proc.stderr.read() if daemon.proc.stderr else ""
    assert took < 5.0, took
    assert (daemon.data_dir / "manifest.json").is_file()
    with pytest.raises(ProcessLookupError):
        os.kill(rig_pid, 0)


def test_the_novice_client_commands_and_exit_codes(daemon):
    import io

    from noviced.client import main as novice

    where = ["--connect", f"tcp/127.0.0.1:{daemon.port}", "--robot", ROBOT]
    out, err = io.StringIO(), io.StringIO()
    assert novice(where + ["--json", "status"], out, err) == 0
    assert json.loads(out.getvalue())["robot"] == ROBOT
    out, err = io.StringIO(), io.StringIO()
    assert novice(where + ["move", "1e9"], out, err) == 1
    assert "out_of_range" in err.getvalue()
    assert novice(where + ["turn", "5"], io.StringIO(), io.StringIO()) == 0
    out = io.StringIO()
    assert novice(where + ["--json", "watch", "--seconds", "1.2"], out, io.StringIO()) == 0
    assert "state/pose" in out.getvalue()
    assert novice(where + ["joints", "1", "2"], io.StringIO(), io.StringIO()) == 2  # usage
    err = io.StringIO()
    assert novice(["--connect", f"tcp/127.0.0.1:{_free_port()}", "status"], io.StringIO(), err) == 3
    assert "novice:" in err.getvalue()


def test_with_authentication_an_observer_reads_but_cannot_command(tmp_path):
    from noviced.bus import BusUnavailable

    users = {"op": ("commander", "op-secret"), "viewer": ("observer", "viewer-secret")}
    extra = "[auth]\nenabled = true\n"
    for name, (role, password) in users.items():
        secret = tmp_path / f"{name}.pw"
        secret.write_text(password + "\n")
        secret.chmod(0o600)
        extra += f'[[auth.users]]\nname = "{name}"\npassword_file = "{secret}"\nrole = "{role}"\n'
    d = Daemon(tmp_path, extra)
    clients: list[Client] = []
    try:
        assert d.wait_for("READY=1", 90), (d.messages, d.proc.poll())
        endpoint = f"tcp/127.0.0.1:{d.port}"
        with pytest.raises(BusUnavailable):
            Client(ROBOT, connect=endpoint).close()  # no credentials
        with pytest.raises(BusUnavailable):
            Client(ROBOT, connect=endpoint, user="op", password="wrong").close()
        operator = Client(ROBOT, connect=endpoint, user="op", password="op-secret")
        clients.append(operator)
        viewer = Client(ROBOT, connect=endpoint, user="viewer", password="viewer-secret")
        clients.append(viewer)
        status = viewer.call("status")
        assert status["ok"]
        before = d.truth(status)["platform"]["pose"]
        with pytest.raises(BusUnavailable):
            viewer.call("move", {"mm": 100}, timeout=3)
        with pytest.raises(BusUnavailable):
            viewer.call("stop", timeout=3)
        assert d.truth(status)["platform"]["pose"] == before
        got = threading.Event()
        subscription = viewer.subscribe("state/pose", lambda topic, value: got.set())
        try:
            assert got.wait(10), "the observer reads state"
        finally:
            subscription.close()
        assert operator.call("move", {"mm": 100}, timeout=30)["ok"]
        assert d.truth(status)["platform"]["pose"] != before
    finally:
        for client in clients:
            client.close()
        d.close()
