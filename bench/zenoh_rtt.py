"""Zenoh bench: command round trips and JSON publish rate of noviced.bus over loopback.

Run ``python -m bench.zenoh_rtt`` (or ``python bench/zenoh_rtt.py``). It starts a child
process holding a ``Bus`` in router mode on a free 127.0.0.1 port — the daemon's side, so
the two ends do not share a GIL — and times, from a ``Client`` in this process, ``--count``
calls of each of: a bare zenoh query on a raw queryable of the same session (the floor: what
zenoh itself costs), an inline ``echo`` command, the same on a worker thread, and a command
streaming ten progress replies. Each row gives p50 / p90 / p99 / max and its median over the
floor's. Then the child publishes ``--messages`` pose-sized JSON samples as fast as it can,
through ``Bus.publish_json`` and through a raw publisher with pre-encoded bytes, and the
client counts what arrives. Figures are printed; nothing is asserted.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import socket
import statistics
import subprocess
import sys
import threading
import time
from collections.abc import Callable

if __package__ in (None, ""):  # run as a script: make the repository importable
    sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import zenoh

from noviced.bus import Bus, Client

log = logging.getLogger(__name__)

ROBOT = "bench"
RAW_KEY = "bench/raw"
POSE = {"x_mm": 1234.5, "y_mm": -87.25, "theta_deg": 12.375, "t": 1700000000.123, "seq": 0}


def percentile(samples: list[float], fraction: float) -> float:
    ordered = sorted(samples)
    return ordered[min(len(ordered) - 1, int(round(fraction * (len(ordered) - 1))))]


def free_endpoint() -> str:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{sock.getsockname()[1]}"


# --- the daemon's side (child process) ---------------------------------------------------


def serve(endpoint: str) -> None:
    quit_requested = threading.Event()
    with Bus(ROBOT, listen=[endpoint]) as bus:
        raw = bus.session.declare_queryable(RAW_KEY, _raw_reply)
        raw_publisher = bus.session.declare_publisher(
            f"novice/{ROBOT}/state/raw", encoding=zenoh.Encoding.APPLICATION_JSON)

        def stream(args: dict, reply: Callable[[dict], None]) -> dict:
            for step in range(args.get("steps", 10)):
                reply({"step": step})
            return {"steps": args.get("steps", 10)}

        def blast(args: dict, reply: Callable[[dict], None]) -> dict:
            count, raw_bytes = args["count"], args.get("raw", False)
            sample = dict(POSE)
            encoded = json.dumps(sample).encode()
            started = time.perf_counter()
            for seq in range(count):
                if raw_bytes:
                    raw_publisher.put(encoded)
                else:
                    sample["seq"] = seq
                    bus.publish_json("state/pose", sample)
            return {"seconds": time.perf_counter() - started}

        bus.serve("echo", lambda args, reply: args)
        bus.serve("echo_worker", lambda args, reply: args, worker=True)
        bus.serve("stream", stream)
        bus.serve("blast", blast)
        bus.serve("quit", lambda args, reply: quit_requested.set())
        sys.stdout.write("READY\n")
        sys.stdout.flush()
        quit_requested.wait(600.0)
        raw_publisher.undeclare()
        raw.undeclare()


def _raw_reply(query: zenoh.Query) -> None:
    with query:
        query.reply(query.key_expr, b"{}")


# --- the client's side --------------------------------------------------------------------


def time_calls(call: Callable[[], object], count: int) -> list[float]:
    for _ in range(min(50, count)):  # warm-up: first queries pay for route set-up
        call()
    samples = []
    for _ in range(count):
        started = time.perf_counter()
        call()
        samples.append(time.perf_counter() - started)
    return samples


def measure(client: Client, count: int, messages: int) -> None:
    session = client.session

    def raw_get() -> None:
        for _ in session.get(RAW_KEY, timeout=5.0):
            pass

    rows: list[tuple[str, Callable[[], object], int]] = [
        ("zenoh get, raw queryable", raw_get, count),
        ("call echo (inline)", lambda: client.call("echo", {"n": 1}, timeout=5.0), count),
        ("call echo (worker thread)", lambda: client.call("echo_worker", {"n": 1}, timeout=5.0),
         count),
        ("call stream (10 progress + final)",
         lambda: client.call("stream", {"steps": 10}, timeout=5.0, on_progress=lambda m: None),
         max(1, count // 5)),
    ]
    print("Command round trips over tcp/127.0.0.1, client and daemon in two processes")
    print(f"{'':<36} {'calls':>6} {'p50 ms':>8} {'p90 ms':>8} {'p99 ms':>8} {'max ms':>8} "
          f"{'p50/floor':>10}")
    floor = None
    for name, call, calls in rows:
        samples = time_calls(call, calls)
        median = statistics.median(samples)
        floor = floor or median
        print(f"{name:<36} {calls:>6} {median * 1e3:>8.3f} {percentile(samples, 0.9) * 1e3:>8.3f} "
              f"{percentile(samples, 0.99) * 1e3:>8.3f} {max(samples) * 1e3:>8.3f} "
              f"{median / floor:>10.2f}")

    print(f"\nJSON state publishing, {messages} pose samples "
          f"({len(json.dumps(POSE))} B) back to back")
    print(f"{'':<36} {'sent/s':>10} {'received':>9} {'recv/s':>10}")
    rates = {}
    for name, topic, raw in (("Bus.publish_json", "state/pose", False),
                             ("raw publisher, pre-encoded", "state/raw", True)):
        sent_rate, got, recv_rate = publish_run(client, topic, raw, messages)
        rates[raw] = sent_rate
        print(f"{name:<36} {sent_rate:>10.0f} {got:>9} {recv_rate:>10.0f}")
    print(f"publish_json / raw publisher rate: {rates[False] / rates[True]:.2f}")
    print("(publishers use DROP congestion control: 'received' below the count sent means\n"
          " samples were dropped under back-to-back load rather than the publisher blocking;\n"
          " the subscriber's ring channel is large enough to hold all of them here)")


def publish_run(client: Client, topic: str, raw: bool, messages: int) -> tuple[float, int, float]:
    """(samples sent per second, samples received, received per second) for one run."""
    received: list[float] = []
    subscription = client.subscribe(
        topic, lambda _topic, _value: received.append(time.perf_counter()), capacity=messages)
    try:
        # A subscription needs a moment to reach the router; a few samples prove it.
        deadline = time.monotonic() + 5.0
        while not received and time.monotonic() < deadline:
            client.call("blast", {"count": 10, "raw": raw}, timeout=5.0)
            time.sleep(0.05)
        time.sleep(0.2)
        received.clear()
        started = time.perf_counter()
        seconds = client.call("blast", {"count": messages, "raw": raw},
                              timeout=60.0, check=True)["seconds"]
        settle = time.monotonic() + 2.0
        while len(received) < messages and time.monotonic() < settle:
            time.sleep(0.02)
        got = len(received)
        span = received[-1] - started if received else float("nan")
    finally:
        subscription.close()
    return messages / seconds, got, got / span


def run(count: int, messages: int) -> None:
    endpoint = free_endpoint()
    child = subprocess.Popen(
        [sys.executable, os.path.abspath(__file__), "--serve", endpoint],
        stdout=subprocess.PIPE, text=True)
    try:
        ready = child.stdout.readline() if child.stdout else ""
        if ready.strip() != "READY":
            raise SystemExit(f"the bench daemon did not start (said {ready!r})")
        with Client(ROBOT, connect=endpoint) as client:
            deadline = time.monotonic() + 5.0
            while not client.alive(timeout=0.5):
                if time.monotonic() > deadline:
                    raise SystemExit("the bench daemon's liveliness token never showed up")
            try:
                measure(client, count, messages)
            finally:
                client.call("quit", timeout=5.0)
        child.wait(10.0)
    finally:
        if child.poll() is None:
            child.kill()
            child.wait()
        if child.stdout:
            child.stdout.close()


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--count", type=int, default=1000, help="calls per round-trip row")
    parser.add_argument("--messages", type=int, default=20000, help="samples per publish run")
    parser.add_argument("--serve", metavar="ENDPOINT", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    if args.serve:
        serve(args.serve)
    else:
        run(args.count, args.messages)


if __name__ == "__main__":
    main()
