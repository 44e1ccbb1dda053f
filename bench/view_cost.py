"""What the live view and the recording cost the daemon: its CPU, its control loop's lateness
(p99) and the e-stop's latency to the wire, each with both features off and on, in one run.

Run ``python -m bench.view_cost [--quick]``. It sets up ``bench.estop``'s daemon four times in
turn, off, on, off, on (so drift in the host's load falls on both sides alike): the rig as a
process of its own at nice 10, standing in for the robot's own devices, at time scale 4 on the
standard scene; ``bench.wire_tap`` on both of its lines; ``noviced`` on the tap's PTYs, as on
the robot (not ``--sim``: so ``/rig/truth`` is not recorded, as on the robot):

- *off*: ``record.enabled = false``, ``live.enabled = false`` (the defaults);
- *on*: recording to a temporary directory and the live view on a free port, with a viewer
  connected over the Foxglove WebSocket protocol and subscribed to every channel it
  advertises (so the server really sends: frames, annotations, transforms, state, log).

In each, for ``--move-s`` seconds, back-and-forth 3000 mm ``move`` jobs (``bench.daemon``'s
moving phase: the daemon's CPU from ``/proc``, the loop's lateness over its last window of
ticks), then ``--repeats`` e-stops while the platform moves (``bench.estop``'s *platform
moving* state: from sending ``cmd/stop`` to the stop's last byte crossing a 9600-baud line,
timed by the tap, for the platform's STOP frame and the arm's first Ctrl-C). Writes
``bench/out/view_cost.json`` and prints the medians of each condition with the ratio on/off.
Nothing is asserted.
"""

from __future__ import annotations

import argparse
import json
import logging
import random
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

from websockets.sync.client import connect
from websockets.typing import Subprotocol

from bench.daemon import QUICK_WINDOW_TICKS, move_phase
from bench.estop import state_repeats, tapped_daemon
from harness import free_port

log = logging.getLogger("bench.view_cost")

OUT = Path(__file__).parent / "out"
TIME_SCALE = 4.0


class Viewer:
    """A Foxglove WebSocket client subscribed to every channel, counting what arrives."""

    def __init__(self, url: str) -> None:
        self.ws = connect(url, subprotocols=[Subprotocol("foxglove.websocket.v1"), Subprotocol("foxglove.sdk.v1")],
                          open_timeout=10, max_size=None)
        self.messages = 0
        self.bytes = 0
        self._subscribed: set[int] = set()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="bench-viewer", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                message = self.ws.recv(timeout=0.5)
            except TimeoutError:
                continue
            except Exception:  # noqa: BLE001 - the connection closed under us at the end
                return
            if isinstance(message, str):
                op = json.loads(message)
                if op.get("op") == "advertise":
                    new = [c["id"] for c in op["channels"] if c["id"] not in self._subscribed]
                    self._subscribed |= set(new)
                    self.ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                        {"id": cid, "channelId": cid} for cid in new]}))
            else:
                self.messages += 1
                self.bytes += len(message)

    def close(self) -> dict[str, Any]:
        self._stop.set()
        self._thread.join(5.0)
        self.ws.close()
        return {"channels": len(self._subscribed), "messages": self.messages, "bytes": self.bytes}


def one_condition(on: bool, move_s: float, repeats: int, seed: int, workdir: Path) -> dict[str, Any]:
    extra = f"[loop]\ntiming_window = {QUICK_WINDOW_TICKS}\n"
    recordings = workdir / "recordings"
    if on:
        extra += (f'[record]\nenabled = true\ndirectory = "{recordings}"\n'
                  f"[live]\nenabled = true\nport = {free_port()}\n")
    viewer: Viewer | None = None
    out: dict[str, Any] = {"on": on}
    with tapped_daemon(workdir, TIME_SCALE, extra) as under_test:
        client = under_test.daemon.client()
        status = client.call("status", check=True)
        pids = {"noviced": under_test.daemon.proc.pid, "rig": under_test.rig_pid}
        try:
            if on:
                viewer = Viewer(status["live"]["url"])
                time.sleep(1.0)  # advertised and subscribed
            out["moving"] = move_phase(client, under_test.rig, pids, move_s)
            out["estop"] = state_repeats("platform moving", repeats, client, client, under_test.tap, under_test.rig,
                                         under_test.daemon.endpoint, 0, random.Random(seed))["summary"]
            out["recording"] = client.call("status").get("recording")
        finally:
            if viewer is not None:
                out["viewer"] = viewer.close()
            out["daemon_exit"] = under_test.daemon.stop()
    if on:
        out["recorded_bytes"] = sum(p.stat().st_size for p in recordings.glob("*.mcap"))
    return out


FIGURES = ("cpu_pct_of_one_core", "loop_late_p99_ms", "estop_platform_to_wire_median_ms",
           "estop_platform_to_wire_max_ms", "estop_arm_to_wire_median_ms", "estop_arm_to_wire_max_ms")


def figures(condition: dict[str, Any]) -> dict[str, float | None]:
    moving = condition["moving"]
    platform = condition["estop"]["platform_wire_ms"] or {}
    arm = condition["estop"]["arm_wire_ms"] or {}
    return {"cpu_pct_of_one_core": moving["process"]["noviced"].get("cpu_pct_of_one_core"),
            "loop_late_p99_ms": moving["loop"]["late_p99_ms"],
            "estop_platform_to_wire_median_ms": platform.get("median"),
            "estop_platform_to_wire_max_ms": platform.get("max"),
            "estop_arm_to_wire_median_ms": arm.get("median"), "estop_arm_to_wire_max_ms": arm.get("max")}


def summarize(runs: list[dict[str, Any]]) -> dict[str, Any]:
    table: dict[str, Any] = {}
    for name in FIGURES:
        row: dict[str, float | None] = {}
        for label, on in (("off", False), ("on", True)):
            values = [v for r in runs if r["on"] is on for v in (figures(r)[name],) if v is not None]
            row[label] = statistics.median(values) if values else None
        on_value, off_value = row["on"], row["off"]
        row["ratio_on_off"] = on_value / off_value if on_value is not None and off_value else None
        table[name] = row
    return table


def _shown(value: float | None) -> str:
    return f"{'n/a':>8}" if value is None else f"{value:8.2f}"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.view_cost", description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="one pair (off, on), shorter phases")
    parser.add_argument("--move-s", type=float, help="seconds of moving per condition (default 40, quick 15)")
    parser.add_argument("--repeats", type=int, help="e-stops per condition (default 10, quick 4)")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s")
    move_s = args.move_s or (15.0 if args.quick else 40.0)
    repeats = args.repeats or (4 if args.quick else 10)
    order = [False, True] if args.quick else [False, True, False, True]
    runs = []
    started = time.monotonic()
    for index, on in enumerate(order):
        log.info("condition %d/%d: live view and recording %s", index + 1, len(order), "on" if on else "off")
        with tempfile.TemporaryDirectory(prefix="bench-view-cost-") as tmp:
            runs.append(one_condition(on, move_s, repeats, index, Path(tmp)))
    result: dict[str, Any] = {"time_scale": TIME_SCALE, "move_s": move_s, "repeats": repeats, "order": order,
              "wall_s": time.monotonic() - started, "runs": runs, "summary": summarize(runs)}
    OUT.mkdir(exist_ok=True)
    (OUT / "view_cost.json").write_text(json.dumps(result, indent=2, default=str))
    sys.stdout.write(f"view cost, {len(order)} conditions alternating off/on, time scale {TIME_SCALE:g}:\n")
    for name, row in result["summary"].items():
        ratio = row["ratio_on_off"]
        sys.stdout.write(f"  {name:<34} off {_shown(row['off'])}  on {_shown(row['on'])}  on/off "
                         f"{'n/a' if ratio is None else f'{ratio:.2f}'}\n")
    for run in runs:
        if run["on"]:
            sys.stdout.write(f"  on: viewer got {run.get('viewer')}, recorded {run.get('recorded_bytes')} bytes\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
