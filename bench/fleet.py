"""A fleet on one Zenoh network: 20 ``noviced`` on the virtual backend behind one router
(issue 15), beside the figures of one robot in the same run.

Run ``python -m bench.fleet [--robots N] [--calls N] [--quick]``. It starts two routers
(``novice-router``: router A, and router B meshed with it), then one daemon (robot ``r00``,
a Zenoh client of router A, all three devices virtual), and measures:

- the command round trip of ``status``, p50 and p99, from a client on router A (one router
  between client and daemon) and from a client on router B (two routers);
- the state fan-in: the samples a second one client subscribed to ``novice/*/state/*``
  receives, and from how many robots.

Then it starts the other robots (``r01`` ...), each a client of router A, and measures the
same, the round trips spread over every robot. Writes ``fleet.json`` (``--out``, default
``bench/out``; ``bench.report`` reads it with ``summarize``) and prints the figures. Nothing is
asserted. Every endpoint is on loopback.
"""

from __future__ import annotations

import argparse
import json
import logging
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

from bench.daemon import percentile
from harness import DaemonProcess, RouterProcess, free_port
from noviced.bus import Client

if TYPE_CHECKING:
    from bench.results import Experiment

log = logging.getLogger("bench.fleet")

OUT = Path(__file__).parent / "out"
VIRTUAL_ROBOT = ('[devices.base]\ninterface = "virtual"\n[devices.arm]\ninterface = "virtual"\n'
                 '[devices.cameras]\ninterface = "virtual"\n')
FAN_IN_S = 10.0


def round_trips(client: Client, robots: list[str], calls: int) -> dict[str, Any]:
    samples = []
    for index in range(calls):
        started = time.monotonic()
        reply = client.call("status", timeout=10.0, robot=robots[index % len(robots)])
        samples.append(time.monotonic() - started)
        if not reply.get("ok"):
            raise RuntimeError(f"status failed: {reply}")
    return {"calls": calls, "robots": len(robots), "p50_ms": percentile(samples, 0.5) * 1e3,
            "p99_ms": percentile(samples, 0.99) * 1e3, "mean_ms": statistics.fmean(samples) * 1e3}


def fan_in(client: Client, seconds: float) -> dict[str, Any]:
    counts: dict[str, int] = {}
    lock = threading.Lock()

    def on_state(topic: str, _value: object) -> None:
        with lock:
            counts[topic] = counts.get(topic, 0) + 1

    subscription = client.subscribe("state/*", on_state, capacity=256, every_robot=True)
    try:
        time.sleep(seconds)
    finally:
        subscription.close()
    robots = {topic.split("/", 1)[0] for topic in counts}
    return {"seconds": seconds, "samples_per_s": sum(counts.values()) / seconds, "robots_heard": len(robots)}


def measure(near: Client, far: Client, robots: list[str], calls: int, seconds: float) -> dict[str, Any]:
    return {"one_router": round_trips(near, robots, calls), "two_routers": round_trips(far, robots, calls),
            "fan_in": fan_in(near, seconds)}


def run(robots: int, calls: int, seconds: float) -> dict[str, Any]:
    first, second = f"tcp/127.0.0.1:{free_port()}", f"tcp/127.0.0.1:{free_port()}"
    result: dict[str, Any] = {"robots": robots, "calls": calls}
    with tempfile.TemporaryDirectory(prefix="bench-fleet-") as tmp:
        routers = [RouterProcess(first)]
        daemons: list[DaemonProcess] = []
        try:
            routers.append(RouterProcess(second, connect=[first]))

            def start(index: int) -> DaemonProcess:
                where = Path(tmp) / f"r{index:02d}"
                where.mkdir()
                return DaemonProcess(where, robot=f"r{index:02d}", router=first, args=(), config_text=VIRTUAL_ROBOT)

            daemons.append(start(0))
            daemons[0].wait_ready()
            with Client("r00", connect=first) as near, Client("r00", connect=second) as far:
                _wait_robots(near, 1)
                result["one"] = measure(near, far, ["r00"], calls, seconds)
                log.info("one robot: %s", result["one"])
                daemons += [start(index) for index in range(1, robots)]
                for daemon in daemons[1:]:
                    daemon.wait_ready()
                names = _wait_robots(near, robots)
                result["fleet"] = measure(near, far, names, calls, seconds)
                log.info("%d robots: %s", robots, result["fleet"])
        finally:
            for daemon in daemons:
                daemon.close()
            for router in reversed(routers):
                router.close()
    return result


def _wait_robots(client: Client, count: int, timeout_s: float = 60.0) -> list[str]:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        names = client.robots()
        if len(names) >= count:
            return names
        time.sleep(0.2)
    raise RuntimeError(f"only {client.robots()} alive, {count} expected")


def summarize(raw: dict[str, Any], out_dir: Path) -> Experiment:
    """The report's view (``bench.report``): round trips and fan-in, one robot beside the fleet."""
    from bench.results import Experiment

    exp = Experiment("fleet", "A fleet on one Zenoh network (virtual backend)", "— (one robot in the paper)", [])
    exp.basis = f"no seed (one run): {raw['calls']} status calls in each case, fan-in over {FAN_IN_S:g} s"
    exp.over = "1 run (no seed)"
    for key, label in (("one", "1 robot"), ("fleet", f"{raw['robots']} robots")):
        block = raw[key]
        for path, what in (("one_router", "through one router"), ("two_routers", "through two routers")):
            exp.add(f"status round trip {what}, {label}, p50", [block[path]["p50_ms"]], "ms")
            exp.add(f"status round trip {what}, {label}, p99", [block[path]["p99_ms"]], "ms",
                    headline=key == "fleet" and path == "two_routers")
        exp.add(f"state fan-in to one client, {label}", [block["fan_in"]["samples_per_s"]], "samples/s",
                better="higher", headline=key == "fleet")
    return exp


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--robots", type=int, default=20)
    parser.add_argument("--calls", type=int, default=400, help="status calls in each case (default 400)")
    parser.add_argument("--quick", action="store_true", help="5 robots, 100 calls")
    parser.add_argument("--out", type=Path, default=OUT, help="where fleet.json goes (default bench/out)")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    robots, calls = (5, 100) if args.quick else (args.robots, args.calls)
    result = run(robots, calls, FAN_IN_S)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "fleet.json").write_text(json.dumps(result, indent=2) + "\n")
    for key in ("one", "fleet"):
        block = result[key]
        sys.stdout.write(f"{block['one_router']['robots']:>3} robot(s): status round trip p50/p99 "
                         f"{block['one_router']['p50_ms']:.2f}/{block['one_router']['p99_ms']:.2f} ms through one "
                         f"router, {block['two_routers']['p50_ms']:.2f}/{block['two_routers']['p99_ms']:.2f} ms "
                         f"through two; state fan-in {block['fan_in']['samples_per_s']:.0f} samples/s from "
                         f"{block['fan_in']['robots_heard']} robot(s)\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
