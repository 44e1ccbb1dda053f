"""Tests of noviced.bus over loopback: a Bus (router mode unless said) and Clients connecting
to it on a free port per test. Every session is closed in the test, so the leak fixture also
checks that zenoh-python's callback threads end with their sessions."""

from __future__ import annotations

import json
import logging
import socket
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest
import zenoh

from noviced import NovicedError
from noviced.bus import (
    Bus,
    BusAuth,
    BusClosed,
    BusConfigError,
    BusError,
    BusTimeout,
    BusUnavailable,
    Client,
    CommandError,
    PayloadError,
    Replies,
    access_control_rules,
    zenoh_config,
)
from noviced.bus.server import CommandRecord

ROBOT = "testbot"


def free_endpoint() -> str:
    # zenoh wants an explicit port: take one the kernel hands out, then release it. Another
    # process may grab it in between, hence the retries in open_bus().
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{sock.getsockname()[1]}"


def open_bus(**kwargs: object) -> tuple[Bus, str]:
    for attempt in range(3):
        endpoint = free_endpoint()
        try:
            return Bus(ROBOT, listen=[endpoint], **kwargs), endpoint
        except BusUnavailable:
            if attempt == 2:
                raise
    raise AssertionError("unreachable")


def wait_for(condition: Callable[[], bool], timeout: float = 3.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if condition():
            return True
        time.sleep(0.01)
    return condition()


@contextmanager
def closing(*things: Bus | Client) -> Iterator[None]:
    try:
        yield
    finally:
        for thing in reversed(things):
            thing.close()


@pytest.fixture
def bus_client() -> Iterator[tuple[Bus, Client]]:
    bus, endpoint = open_bus()
    try:
        client = Client(ROBOT, connect=endpoint)
    except BaseException:
        bus.close()
        raise
    with closing(bus, client):
        yield bus, client


def raw_replies(client: Client, verb: str, payload: bytes | None, timeout: float = 2.0,
                parameters: str = "wait;progress") -> list[dict]:
    """Every reply to one query, decoded, bypassing Client.call's envelope logic (and its
    JSON encoding: the payload goes as given). ``parameters``: the selector's, by default
    as the client asks (a job's outcome, its progress before it)."""
    replies = client.session.get(
        zenoh.Selector(f"{client.prefix}/cmd/{verb}", parameters), payload=payload, timeout=timeout,
        consolidation=zenoh.ConsolidationMode.NONE)
    out = []
    for reply in replies:
        sample = reply.ok
        raw = (sample.payload if sample is not None else reply.err.payload).to_bytes()
        out.append({"zenoh_error": sample is None, **json.loads(raw)})
    return out


# --- configuration ------------------------------------------------------------------------


def test_config_is_explicit_and_without_multicast() -> None:
    config = zenoh_config("router", ["tcp/127.0.0.1:7447"], [])
    assert json.loads(config.get_json("mode")) == "router"
    assert json.loads(config.get_json("scouting/multicast/enabled")) is False
    assert json.loads(config.get_json("scouting/gossip/multihop")) is False
    assert json.loads(config.get_json("scouting/gossip/autoconnect")) == {"router": [], "peer": []}
    assert json.loads(config.get_json("listen/endpoints")) == ["tcp/127.0.0.1:7447"]
    assert json.loads(config.get_json("access_control/enabled")) is False
    client = zenoh_config("client", connect="tcp/127.0.0.1:7447")
    assert json.loads(client.get_json("connect/endpoints")) == ["tcp/127.0.0.1:7447"]
    assert json.loads(client.get_json("listen/endpoints")) == []


@pytest.mark.parametrize(
    "call",
    [
        lambda: zenoh_config("broker", ["tcp/127.0.0.1:7447"]),
        lambda: zenoh_config("client"),
        lambda: zenoh_config("client", ["tcp/127.0.0.1:1"], ["tcp/127.0.0.1:2"]),
        lambda: zenoh_config("router", ["127.0.0.1:7447"]),
        lambda: zenoh_config("router", ["tcp/127.0.0.1:1"], auth=BusAuth(commanders=("a",))),
        lambda: zenoh_config("router", ["tcp/127.0.0.1:1"], auth=BusAuth(user="a")),
        lambda: zenoh_config("router", ["tcp/127.0.0.1:1"],
                             auth=BusAuth(dictionary_file="/nonexistent/users.txt")),
        lambda: zenoh_config("client", [], ["tcp/127.0.0.1:1"],
                             auth=BusAuth(dictionary_file="/etc/hostname")),
        lambda: access_control_rules(ROBOT, ["a"], ["a"]),
        lambda: access_control_rules("two/chunks", ["a"], []),
    ],
)
def test_config_errors_are_bus_config_errors(call: Callable[[], object]) -> None:
    with pytest.raises(BusConfigError):
        call()


def test_access_control_rules_load_in_zenoh() -> None:
    rules = access_control_rules(ROBOT, ["alice"], ["bob"])
    assert rules["default_permission"] == "deny"
    assert {s["id"]: s["usernames"] for s in rules["subjects"]} == {
        "commander": ["alice"], "observer": ["bob"]}
    config = zenoh.Config()
    config.insert_json5("access_control", json.dumps(rules))  # zenoh rejects unknown fields
    assert json.loads(config.get_json("access_control/enabled")) is True


def test_exceptions_share_the_package_root() -> None:
    for cls in (BusConfigError, BusClosed, BusUnavailable, BusTimeout, PayloadError, CommandError):
        assert issubclass(cls, BusError)
    assert issubclass(BusError, NovicedError)


# --- publish / subscribe ------------------------------------------------------------------


def test_publish_json_and_bytes_reach_a_subscriber(bus_client: tuple[Bus, Client]) -> None:
    bus, client = bus_client
    got: list[tuple[str, object]] = []
    client.subscribe("state/*", lambda topic, value: got.append((topic, value)))
    client.subscribe("camera/left", lambda topic, value: got.append((topic, value)))
    # A subscription takes a moment to reach the router: publish until each sees one.
    warm = {"warmup": 1}

    def warmed() -> bool:
        bus.publish_json("state/pose", warm)
        bus.publish_bytes("camera/left", b"warmup", encoding="image/jpeg")
        return {topic for topic, _ in got} == {"state/pose", "camera/left"}

    assert wait_for(warmed)
    bus.publish_json("state/pose", {"x": 1.5, "theta": -0.25})
    bus.publish_json("state/arm", [1, 2, 3])
    bus.publish_bytes("camera/left", b"\xff\xd8jpeg", encoding="image/jpeg")
    real = lambda: [item for item in got if item[1] not in (warm, b"warmup")]  # noqa: E731
    assert wait_for(lambda: len(real()) == 3)
    # In order within a subscription; two subscriptions are two threads, so not across them.
    assert [item for item in real() if item[0].startswith("state/")] == [
        ("state/pose", {"x": 1.5, "theta": -0.25}), ("state/arm", [1, 2, 3])]
    assert [item for item in real() if item[0] == "camera/left"] == [
        ("camera/left", b"\xff\xd8jpeg")]


def test_subscription_survives_a_raising_callback(
    bus_client: tuple[Bus, Client], caplog: pytest.LogCaptureFixture
) -> None:
    bus, client = bus_client
    got: list[object] = []

    def callback(topic: str, value: object) -> None:
        got.append(value)
        if value == "boom":
            raise RuntimeError("callback bug")

    subscription = client.subscribe("state/job", callback)
    assert wait_for(lambda: bus.publish_json("state/job", "warmup") or bool(got))
    bus.publish_json("state/job", "boom")
    bus.publish_json("state/job", "after")
    assert wait_for(lambda: "after" in got)
    assert any("callback bug" in r.getMessage() or r.exc_info for r in caplog.records)
    subscription.close()
    subscription.close()


def test_publish_rejects_what_json_or_keys_cannot_carry(bus_client: tuple[Bus, Client]) -> None:
    bus, _ = bus_client
    with pytest.raises(PayloadError):
        bus.publish_json("state/pose", {"x": float("nan")})
    with pytest.raises(PayloadError):
        bus.publish_json("state/pose", {"x": object()})
    with pytest.raises(BusConfigError):
        bus.publish_json("state/*", {})
    with pytest.raises(BusConfigError):
        bus.publish_json("state//pose", {})


# --- commands -----------------------------------------------------------------------------


def test_command_round_trip(bus_client: tuple[Bus, Client]) -> None:
    bus, client = bus_client
    bus.serve("status", lambda args, reply: {"state": "idle", "echo": args})
    assert client.call("status", {"verbose": True}) == {
        "ok": True, "state": "idle", "echo": {"verbose": True}}
    assert client.call("status") == {"ok": True, "state": "idle", "echo": {}}
    # An empty payload is {} too, and a known verb gets exactly one reply (no catch-all echo).
    assert raw_replies(client, "status", None) == [
        {"zenoh_error": False, "ok": True, "state": "idle", "echo": {}}]


def test_handler_returning_none_and_reserved_keys(bus_client: tuple[Bus, Client]) -> None:
    bus, client = bus_client
    bus.serve("noop", lambda args, reply: None)
    bus.serve("sneaky", lambda args, reply: {"ok": False, "progress": True, "value": 3})
    assert client.call("noop") == {"ok": True}
    assert client.call("sneaky") == {"ok": True, "value": 3}


@pytest.mark.parametrize("worker", [False, True])
def test_progress_replies_then_final(bus_client: tuple[Bus, Client], worker: bool) -> None:
    bus, client = bus_client

    def job(args: dict, reply: Callable[[dict], None]) -> dict:
        for step in range(args["steps"]):
            reply({"step": step})
        return {"done": args["steps"]}

    bus.serve("job", job, worker=worker)
    progress: list[dict] = []
    final = client.call("job", {"steps": 5}, on_progress=progress.append)
    assert final == {"ok": True, "done": 5}
    assert progress == [{"ok": True, "progress": True, "step": i} for i in range(5)]


@pytest.mark.parametrize("worker", [False, True])
def test_a_query_that_does_not_ask_for_progress_gets_one_reply_the_final(
        bus_client: tuple[Bus, Client], worker: bool) -> None:
    bus, client = bus_client
    asked: list[tuple[bool, bool]] = []

    def job(args: dict, reply: Replies) -> dict:
        asked.append((reply.progress, reply.wait))
        for step in range(5):
            reply({"step": step})
        return {"done": 5}

    bus.serve("job", job, worker=worker)
    # Zenoh's defaults: no consolidation argument, no parameters (one reply per key is kept).
    replies = list(client.session.get(f"{client.prefix}/cmd/job", payload=b"{}", timeout=5))
    assert [json.loads(r.ok.payload.to_bytes()) for r in replies] == [{"ok": True, "done": 5}]
    assert raw_replies(client, "job", b"{}", parameters="") == [{"zenoh_error": False, "ok": True, "done": 5}]
    assert len(raw_replies(client, "job", b"{}")) == 6  # asked for progress: 5 of them, then the final
    assert asked == [(False, False), (False, False), (True, True)]


def test_bad_payload(bus_client: tuple[Bus, Client]) -> None:
    bus, client = bus_client
    called = []
    bus.serve("move", lambda args, reply: called.append(args))
    for payload, fragment in ((b"{not json", "not JSON"), (b"\xff\xfe", "not JSON"),
                              (b"[1, 2]", "JSON object")):
        (reply,) = raw_replies(client, "move", payload)
        assert reply["zenoh_error"] is True  # errors travel as reply_err
        assert reply["ok"] is False
        assert reply["error"]["code"] == "bad_payload"
        assert fragment in reply["error"]["message"]
    assert called == []  # a malformed payload never reaches the handler


def test_unknown_verb_and_wildcard_queries(bus_client: tuple[Bus, Client]) -> None:
    bus, client = bus_client
    bus.serve("status", lambda args, reply: {})
    assert client.call("nope") == {
        "ok": False, "error": {"code": "unknown_verb", "message": "unknown verb 'nope'"}}
    (reply,) = raw_replies(client, "*", b"{}")
    assert reply["error"]["code"] == "unknown_verb"
    with pytest.raises(CommandError) as caught:
        client.call("nope", check=True)
    assert caught.value.code == "unknown_verb"


def test_handler_exception_is_internal_logged_and_survived(
    bus_client: tuple[Bus, Client], caplog: pytest.LogCaptureFixture
) -> None:
    bus, client = bus_client

    def broken(args: dict, reply: Callable[[dict], None]) -> dict:
        raise ZeroDivisionError("division by zero in the handler")

    bus.serve("broken", broken)
    bus.serve("status", lambda args, reply: {"state": "idle"})
    with caplog.at_level(logging.ERROR, logger="noviced.bus"):
        final = client.call("broken")
    assert final["ok"] is False
    assert final["error"]["code"] == "internal"
    assert "division by zero in the handler" in final["error"]["message"]
    logged = [r for r in caplog.records if r.name == "noviced.bus.server" and r.exc_info]
    assert logged and logged[0].exc_info[0] is ZeroDivisionError
    assert client.call("status") == {"ok": True, "state": "idle"}  # the queryable lives on


def test_command_error_and_bad_results(bus_client: tuple[Bus, Client]) -> None:
    bus, client = bus_client

    def refuse(args: dict, reply: Callable[[dict], None]) -> dict:
        reply({"checking": True})
        raise CommandError("out_of_range", "joint 2 must be within -30..30 degrees")

    bus.serve("joints", refuse)
    bus.serve("list", lambda args, reply: [1, 2])  # type: ignore[arg-type, return-value]
    bus.serve("nan", lambda args, reply: {"x": float("nan")})
    progress: list[dict] = []
    final = client.call("joints", {"j2": 45}, on_progress=progress.append)
    assert final == {"ok": False, "error": {
        "code": "out_of_range", "message": "joint 2 must be within -30..30 degrees"}}
    assert progress == [{"ok": True, "progress": True, "checking": True}]
    assert client.call("list")["error"]["code"] == "internal"
    assert client.call("nan")["error"]["code"] == "internal"


def test_worker_commands_do_not_hold_up_inline_ones(bus_client: tuple[Bus, Client]) -> None:
    bus, client = bus_client
    release = threading.Event()
    started = threading.Event()

    def dock(args: dict, reply: Callable[[dict], None]) -> dict:
        started.set()
        release.wait(5.0)
        return {"docked": True}

    bus.serve("dock", dock, worker=True)
    bus.serve("status", lambda args, reply: {"state": "busy" if started.is_set() else "idle"})
    result: list[dict] = []
    caller = threading.Thread(target=lambda: result.append(client.call("dock", timeout=5.0)))
    caller.start()
    try:
        assert started.wait(3.0)
        t0 = time.monotonic()
        assert client.call("status") == {"ok": True, "state": "busy"}
        assert time.monotonic() - t0 < 0.5
    finally:
        release.set()
        caller.join(5.0)
    assert result == [{"ok": True, "docked": True}]


def test_inline_commands_run_one_at_a_time(bus_client: tuple[Bus, Client]) -> None:
    # The documented cost of worker=False: a slow inline handler delays the next command.
    bus, client = bus_client
    started = threading.Event()

    def slow(args: dict, reply: Callable[[dict], None]) -> dict:
        started.set()
        time.sleep(0.4)
        return {}

    bus.serve("slow", slow)
    bus.serve("status", lambda args, reply: {})
    caller = threading.Thread(target=lambda: client.call("slow"))
    caller.start()
    try:
        assert started.wait(3.0)
        t0 = time.monotonic()
        client.call("status")
        assert time.monotonic() - t0 > 0.2
    finally:
        caller.join(5.0)


def test_timeout_and_overload(bus_client: tuple[Bus, Client]) -> None:
    bus, client = bus_client
    release = threading.Event()

    def stuck(args: dict, reply: Callable[[dict], None]) -> dict:
        reply({"started": True})
        release.wait(5.0)
        return {}

    bus.serve("stuck", stuck, worker=True)
    try:
        progress: list[dict] = []
        t0 = time.monotonic()
        with pytest.raises(BusTimeout, match="1 progress"):
            client.call("stuck", timeout=0.3, on_progress=progress.append)
        assert 0.25 < time.monotonic() - t0 < 2.0
        assert progress == [{"ok": True, "progress": True, "started": True}]
        # The first call's worker still runs; fill the pool and see the refusal.
        for _ in range(7):
            with pytest.raises(BusTimeout):
                client.call("stuck", timeout=0.05)
        assert wait_for(lambda: len(bus._workers) == 8)
        assert client.call("stuck")["error"]["code"] == "overloaded"
    finally:
        release.set()


def test_malformed_arguments_are_refused_as_they_arrive_without_a_worker(bus_client: tuple[Bus, Client]) -> None:
    """A verb's check runs on the dispatcher: a flood of malformed job commands costs no thread
    (each used to start a worker that refused it), and is refused even when every worker is
    busy; what the check returns is what the handler gets."""
    bus, client = bus_client
    release = threading.Event()
    ran: list[dict] = []

    def check(args: dict) -> dict:
        if "mm" in args and not isinstance(args["mm"], (int, float)):
            raise CommandError("bad_args", f"mm must be a number, got {args['mm']!r}")
        return {"mm": 0.0, **args}

    def stuck(args: dict, reply: Callable[[dict], None]) -> dict:
        ran.append(args)
        reply({"started": True})
        release.wait(5.0)
        return {}

    bus.serve("move", stuck, worker=True, check=check)
    try:
        for _ in range(8):
            with pytest.raises(BusTimeout):
                client.call("move", timeout=0.05)
        assert wait_for(lambda: len(bus._workers) == 8)
        assert client.call("move", {"mm": "far"}) == {
            "ok": False, "error": {"code": "bad_args", "message": "mm must be a number, got 'far'"}}
        assert client.call("move", {"mm": 5})["error"]["code"] == "overloaded"
        assert ran == [{"mm": 0.0}] * 8
    finally:
        release.set()


def test_a_wildcard_query_gets_one_answer_and_leaves_the_urgent_verb_alone(bus_client: tuple[Bus, Client]) -> None:
    """``cmd/*`` reaches the e-stop's own queryable as well as the catch-all: only the catch-all
    answers it (the e-stop's thread drops it before any lock), and no stop runs."""
    bus, client = bus_client
    stops: list[dict] = []
    bus.serve("stop", lambda args, reply: stops.append(args) or {"stopped": True}, urgent=True)
    for _ in range(3):
        (reply,) = raw_replies(client, "*", b"{}")
        assert reply["error"]["code"] == "unknown_verb"
    assert stops == []
    assert client.call("stop") == {"ok": True, "stopped": True}


def test_close_waits_for_a_running_worker() -> None:
    bus, endpoint = open_bus()
    client = Client(ROBOT, connect=endpoint)
    with closing(client):
        finished = threading.Event()

        def job(args: dict, reply: Callable[[dict], None]) -> dict:
            time.sleep(0.3)
            finished.set()
            return {}

        bus.serve("job", job, worker=True)
        caller = threading.Thread(target=lambda: client.call("job", timeout=2.0))
        caller.start()
        assert wait_for(lambda: len(bus._workers) == 1)
        bus.close()
        assert finished.is_set()
        caller.join(3.0)


def test_close_finishes_an_inline_command_and_refuses_the_queued_one(default_zenoh) -> None:
    bus, endpoint = open_bus()
    with closing(bus):
        started, release = threading.Event(), threading.Event()

        def slow(args: dict, reply: Callable[[dict], None]) -> dict:
            started.set()
            release.wait(20.0)
            return {"late": True}

        bus.serve("slow", slow)
        bus.serve("job", lambda args, reply: {}, worker=True)
        session = default_zenoh.open(endpoint)
        slow_replies = session.get(f"novice/{ROBOT}/cmd/slow")
        assert started.wait(3.0)
        closer = threading.Thread(target=bus.close)
        closer.start()

        def closed() -> bool:
            try:
                bus.publish_json("state/probe", {})
            except BusClosed:
                return True
            return False

        assert wait_for(closed, 5.0)
        # A command that comes while close() waits for the inline handler is refused.
        queued_replies = session.get(f"novice/{ROBOT}/cmd/job")
        time.sleep(0.5)  # all the time a loaded machine needs to bring it to the daemon
        assert closer.is_alive()  # waiting for the inline handler
        release.set()
        closer.join(15.0)
        assert not closer.is_alive()

        def decoded(replies: object) -> list[dict]:
            out = []
            for reply in replies:  # type: ignore[attr-defined]
                sample = reply.ok if reply.ok is not None else reply.err
                out.append(json.loads(sample.payload.to_bytes()))
            return out

        assert decoded(slow_replies) == [{"ok": True, "late": True}]
        [refused] = decoded(queued_replies)
        assert refused["ok"] is False and refused["error"]["code"] == "shutting_down", refused


def test_an_inline_handler_delays_neither_the_urgent_verb_nor_a_job_on_the_same_link(default_zenoh) -> None:
    """The dispatcher hands inline commands to their thread: the e-stop (urgent) and a job
    from the same session are answered while a slow inline command still runs, and a second
    inline command waits its turn behind the first."""
    bus, endpoint = open_bus(max_inline_queued=2)
    with closing(bus):
        started, release = threading.Event(), threading.Event()

        def slow(args: dict, reply: Callable[[dict], None]) -> dict:
            started.set()
            release.wait(20.0)
            return {"slow": True}

        bus.serve("slow", slow)
        bus.serve("quick", lambda args, reply: {"quick": True})
        bus.serve("stop", lambda args, reply: {"stopped": not release.is_set()}, urgent=True)
        bus.serve("job", lambda args, reply: {"job": not release.is_set()}, worker=True)
        session = default_zenoh.open(endpoint)  # one session: one link for every query below
        slow_replies = session.get(f"novice/{ROBOT}/cmd/slow")
        assert started.wait(3.0)
        quick_replies = session.get(f"novice/{ROBOT}/cmd/quick")
        stop_replies = session.get(f"novice/{ROBOT}/cmd/stop")
        job_replies = session.get(f"novice/{ROBOT}/cmd/job")
        try:
            for replies, key in ((stop_replies, "stopped"), (job_replies, "job")):
                [reply] = list(replies)
                assert json.loads(reply.ok.payload.to_bytes()) == {"ok": True, key: True}
            # Two inline commands wait (slow, quick): a third is refused, not queued without end.
            [refused] = list(session.get(f"novice/{ROBOT}/cmd/quick"))
            assert json.loads(refused.err.payload.to_bytes())["error"]["code"] == "overloaded"
        finally:
            release.set()
        assert [json.loads(r.ok.payload.to_bytes()) for r in quick_replies] == [{"ok": True, "quick": True}]
        assert [json.loads(r.ok.payload.to_bytes()) for r in slow_replies] == [{"ok": True, "slow": True}]
        with pytest.raises(BusConfigError, match="urgent"):
            bus.serve("both", lambda args, reply: {}, urgent=True, worker=True)


def test_the_urgent_verb_is_answered_while_the_other_commands_queue_up_behind_a_busy_dispatcher(
        default_zenoh) -> None:
    """The e-stop's queryable is its own: with the command queryable's thread held up (here a
    command tap that blocks on a refusal, standing in for a backlog of junk queries from a
    flooding client), a stop from another session still runs and answers at once."""
    bus, endpoint = open_bus()
    with closing(bus):
        jammed, release = threading.Event(), threading.Event()

        def tap(record: CommandRecord) -> None:
            if record.verb == "jam":
                jammed.set()
                release.wait(20.0)

        bus.add_command_tap(tap)
        stops: list[float] = []
        bus.serve("stop", lambda args, reply: stops.append(time.monotonic()) or {"stopped": True}, urgent=True)
        rogue, operator = default_zenoh.open(endpoint), default_zenoh.open(endpoint)
        try:
            jam = rogue.get(f"novice/{ROBOT}/cmd/jam")  # unknown verb: refused, then the tap holds on
            assert jammed.wait(3.0)
            backlog = [rogue.get(f"novice/{ROBOT}/cmd/no_such_{k}") for k in range(20)]
            # Unconsolidated, as noviced's client asks: a reply is handed over as it comes, not
            # held until every queryable the query reached (the catch-all too) has let it go.
            stop = operator.get(f"novice/{ROBOT}/cmd/stop", consolidation=zenoh.ConsolidationMode.NONE)
            reply = stop.recv()
            assert json.loads(reply.ok.payload.to_bytes()) == {"ok": True, "stopped": True}
            assert stops and not release.is_set()
        finally:
            release.set()
        for replies in (jam, *backlog):
            [refused] = list(replies)
            assert json.loads(refused.err.payload.to_bytes())["error"]["code"] == "unknown_verb"
        assert len(list(stop)) == 0  # one reply in all: the catch-all did not answer the stop too
        assert len(stops) == 1


def test_close_is_idempotent_and_final(bus_client: tuple[Bus, Client]) -> None:
    bus, client = bus_client
    bus.publish_json("state/pose", {})
    bus.close()
    bus.close()
    with pytest.raises(BusClosed):
        bus.publish_json("state/pose", {})
    with pytest.raises(BusClosed):
        bus.serve("status", lambda args, reply: {})
    client.close()
    client.close()
    with pytest.raises(BusClosed):
        client.call("status")


def test_serve_rejects_bad_and_duplicate_verbs(bus_client: tuple[Bus, Client]) -> None:
    bus, _ = bus_client
    bus.serve("status", lambda args, reply: {})
    for verb in ("status", "", "a/b", "*", "st?tus"):
        with pytest.raises(BusConfigError):
            bus.serve(verb, lambda args, reply: {})


def test_close_from_a_handler_is_refused(bus_client: tuple[Bus, Client]) -> None:
    bus, client = bus_client

    def suicidal(args: dict, reply: Callable[[dict], None]) -> dict:
        bus.close()
        return {}

    bus.serve("quit", suicidal)
    final = client.call("quit")
    assert final["error"]["code"] == "internal"
    assert "from a command handler" in final["error"]["message"]


# --- no daemon, liveliness ----------------------------------------------------------------


def test_no_daemon() -> None:
    endpoint = free_endpoint()
    t0 = time.monotonic()
    with pytest.raises(BusUnavailable, match="Unable to connect"):
        Client(ROBOT, connect=endpoint)  # nothing listens: fails at once, not after a timeout
    assert time.monotonic() - t0 < 2.0
    # A router with no daemon behind it: the query finds no queryable and ends at once.
    router = zenoh.open(zenoh_config("router", [endpoint]))
    try:
        with Client(ROBOT, connect=endpoint) as client:
            t0 = time.monotonic()
            with pytest.raises(BusUnavailable, match="no daemon answered"):
                client.call("status", timeout=5.0)
            assert time.monotonic() - t0 < 1.0
            assert client.alive() is False
    finally:
        router.close()


def test_liveliness_in_router_mode(bus_client: tuple[Bus, Client]) -> None:
    bus, client = bus_client
    assert client.alive() is True
    bus.close()
    assert wait_for(lambda: client.alive(timeout=0.2) is False)


def test_bus_in_client_mode_behind_a_router() -> None:
    # The multi-machine layout: an existing router, the daemon and novice both connect to it.
    endpoint = free_endpoint()
    router = zenoh.open(zenoh_config("router", [endpoint]))
    try:
        bus = Bus(ROBOT, mode="client", connect=[endpoint])
        with Client(ROBOT, connect=endpoint) as client:
            try:
                bus.serve("status", lambda args, reply: {"via": "router"})
                assert wait_for(lambda: client.alive(timeout=0.2))
                assert client.call("status") == {"ok": True, "via": "router"}
            finally:
                bus.close()
            # The router lives on; the daemon's token went with its session.
            assert wait_for(lambda: client.alive(timeout=0.2) is False)
            with pytest.raises(BusUnavailable):
                client.call("status", timeout=1.0)
    finally:
        router.close()


# --- authentication and access control ----------------------------------------------------


@pytest.fixture
def secured(tmp_path: Path) -> Iterator[tuple[Bus, str]]:
    users = tmp_path / "users.txt"
    users.write_text("alice:alice-secret\nbob:bob-secret\nmallory:mallory-secret\n")
    users.chmod(0o600)
    auth = BusAuth(dictionary_file=users, commanders=("alice",), observers=("bob",))
    bus, endpoint = open_bus(auth=auth)
    with closing(bus):
        bus.serve("status", lambda args, reply: {"state": "idle"})
        bus.serve("move", lambda args, reply: {"moved": True})

        def status_error(args: dict, reply: Callable[[dict], None]) -> dict:
            raise CommandError("degraded", "arm link down")

        bus.serve("broken", status_error)
        yield bus, endpoint


def test_commander_may_command(secured: tuple[Bus, str]) -> None:
    _, endpoint = secured
    with Client(ROBOT, connect=endpoint, user="alice", password="alice-secret") as alice:
        assert alice.call("move") == {"ok": True, "moved": True}
        assert alice.call("status") == {"ok": True, "state": "idle"}
        assert alice.call("broken")["error"]["code"] == "degraded"
        assert alice.alive() is True


def test_observer_reads_state_and_status_but_cannot_command(secured: tuple[Bus, str]) -> None:
    bus, endpoint = secured
    with Client(ROBOT, connect=endpoint, user="bob", password="bob-secret") as bob, \
            Client(ROBOT, connect=endpoint, user="alice", password="alice-secret") as alice:
        assert bob.alive() is True
        assert bob.call("status") == {"ok": True, "state": "idle"}
        # The query is dropped by the router's ACL: to bob it looks like no daemon.
        t0 = time.monotonic()
        with pytest.raises(BusUnavailable, match="not allowed"):
            bob.call("move", timeout=2.0)
        assert time.monotonic() - t0 < 1.0
        seen_by_bob: list[object] = []
        seen_by_alice: list[object] = []
        bob.subscribe("state/*", lambda topic, value: seen_by_bob.append(value))
        alice.subscribe("state/*", lambda topic, value: seen_by_alice.append(value))
        assert wait_for(lambda: bus.publish_json("state/pose", "warmup") or (
            bool(seen_by_bob) and bool(seen_by_alice)))
        # An observer cannot publish state: its put stops at the router.
        bob.session.put(f"novice/{ROBOT}/state/pose", json.dumps("spoofed"),
                        encoding="application/json")
        bus.publish_json("state/pose", "genuine")
        assert wait_for(lambda: "genuine" in seen_by_alice and "genuine" in seen_by_bob)
        assert "spoofed" not in seen_by_alice
        # Nor can it stand in for the daemon with a queryable of its own: only the daemon's
        # catch-all answers.
        fake = bob.session.declare_queryable(
            f"novice/{ROBOT}/cmd/fake",
            lambda query: query.reply(query.key_expr, b'{"ok": true, "fake": true}'))
        try:
            time.sleep(0.2)
            assert [r["error"]["code"] for r in raw_replies(alice, "fake", None)] == [
                "unknown_verb"]
        finally:
            fake.undeclare()


def test_observer_gets_status_errors_too(secured: tuple[Bus, str]) -> None:
    # Error replies go out with reply_err: the ACL's "reply" permission covers them too.
    _bus, endpoint = secured
    with Client(ROBOT, connect=endpoint, user="bob", password="bob-secret") as bob:
        (reply,) = raw_replies(bob, "status", b"[not an object]")
        assert reply["zenoh_error"] is True
        assert reply["error"]["code"] == "bad_payload"


def test_user_without_a_role_may_do_nothing(secured: tuple[Bus, str]) -> None:
    _, endpoint = secured
    with Client(ROBOT, connect=endpoint, user="mallory", password="mallory-secret") as mallory:
        with pytest.raises(BusUnavailable):
            mallory.call("status", timeout=1.0)
        assert mallory.alive() is False


@pytest.mark.parametrize("user,password", [("alice", "wrong"), ("carol", "x"), (None, None)])
def test_bad_credentials_cannot_connect(
    secured: tuple[Bus, str], user: str | None, password: str | None
) -> None:
    # zenoh refuses the session during its handshake; the client cannot tell why.
    _, endpoint = secured
    with pytest.raises(BusUnavailable, match="Unable to connect"):
        Client(ROBOT, connect=endpoint, user=user, password=password)
