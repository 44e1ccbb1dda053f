"""E-stop latency to the wire, timed by a tap of its own (``bench.wire_tap``), for each device
in each state of the daemon (issue 15: p99 at most 20 ms, max at most 30 ms).

Run ``python -m bench.estop [--repeats N] [--quick]``. It starts the rig (``novice-rig``, the
standard scene, time scale 1), the tap on both of its serial lines, and ``noviced`` on the
tap's PTYs, then sends ``cmd/stop`` ``--repeats`` times in each state:

- ``idle``: no job;
- ``platform moving``: a 3000 mm ``move`` job, the stop 50..250 ms after the rig says it moves;
- ``arm moving``: a ``joints`` job swinging the waist, the stop 20..120 ms after it moves;
- ``training``: a ``train {"reaching": 8}`` job, the stop 0.5..3 s after it started;
- ``saving``: a second client calling ``save`` back to back, the stop at a random moment;
- ``flood``: a rogue client, a process of its own, with 200 subscriptions on the robot's keys
  sending junk commands (garbled payloads, unknown verbs, wildcard queries, bad arguments)
  as fast as ``--flood-in-flight`` queries in flight allow (about 1500 a second here), while
  the platform moves as above.

The rig's threads run at nice 10: it stands in for devices with processors of their own and
for cameras that render nothing on the daemon's machine.

Each stop is followed by ``cmd/reset``. The figures are from ``time.monotonic()`` just before
the query is sent to the moment the tap models the stop's last byte as having crossed a
9600-baud line (``wire``): the platform's STOP frame (8 bytes: 8.3 ms of line), the arm's first
Ctrl-C (1.04 ms). The rig's own receipt of the STOP frame (its ``/wire``) is kept beside it,
for comparison with the figures measured that way before. Writes ``estop.json`` (in
``--out``, default ``bench/out``; ``bench.report`` reads it with ``summarize``) and prints,
per state and device, the median, p99 and max, beside the published report's
(``docs/bench/daemon.json``) figures. Nothing is asserted.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import os
import random
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any, NamedTuple

import zenoh

from bench.daemon import ARM_SWING, MOVE_MM, Rig, _first_after, _wait_moving, percentile
from harness import DaemonProcess, RigProcess, device_config
from noviced.bus import Client
from noviced.bus.session import zenoh_config

if TYPE_CHECKING:
    from bench.results import Experiment

log = logging.getLogger("bench.estop")

OUT = Path(__file__).parent / "out"
PUBLISHED = Path(__file__).parent.parent / "docs" / "bench" / "daemon.json"
ROBOT = "estop"
STATES = ("idle", "platform moving", "arm moving", "training", "saving", "flood")
BOUND_P99_MS, BOUND_MAX_MS = 20.0, 30.0
# A p99 (nearest rank) of 40 stops is the largest of them, the same figure as the max; of 200 it
# is the third largest, so the two bounds are checked apart.
REPEATS = 200
# The rig stands in for devices with processors of their own and for cameras that render
# nothing on the daemon's machine; on two shared cores its renderer would otherwise take
# the daemon's turn. Lowered, it still answers the lines (later, if anything: never sooner).
RIG_NICE = 10


class Tap:
    """``bench.wire_tap`` as a child process, its events collected by a reader thread."""

    def __init__(self, workdir: Path, info: dict[str, Any]) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "bench.wire_tap", "--workdir", str(workdir),
             "--link", f"labmate={info['labmate']}", "--link", f"crsplus={info['crsplus']}"],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        assert self.proc.stdout is not None
        self.links: dict[str, str] = json.loads(self.proc.stdout.readline())["links"]
        self.events: list[dict[str, Any]] = []
        self._lock = threading.Lock()
        self._reader = threading.Thread(target=self._read, name="bench-tap", daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            with self._lock:
                self.events.append(json.loads(line))

    def first_after(self, link: str, what: tuple[str, ...], after: float, timeout_s: float = 2.0
                    ) -> dict[str, Any] | None:
        deadline = time.monotonic() + timeout_s
        while True:
            with self._lock:
                later = [e for e in self.events if e["link"] == link and e["what"] in what and e["read"] >= after]
            if later or time.monotonic() > deadline:
                return min(later, key=lambda e: e["wire"]) if later else None
            time.sleep(0.005)

    def close(self) -> None:
        assert self.proc.stdin is not None
        self.proc.stdin.close()
        try:
            self.proc.wait(10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        self._reader.join(5)


class Flood:
    """A rogue client: subscriptions on everything of the robot's, and junk queries."""

    def __init__(self, endpoint: str, in_flight: int, subscriptions: int = 200) -> None:
        self.session = zenoh.open(zenoh_config("client", connect=[endpoint], robot=ROBOT))
        self.subscribers = [self.session.declare_subscriber(f"novice/{ROBOT}/**", lambda _s: None)
                            for _ in range(subscriptions)]
        self.sent = 0
        self._stop = threading.Event()
        self._slots = threading.Semaphore(in_flight)
        self._rng = random.Random(7)
        self._thread = threading.Thread(target=self._run, name="bench-flood", daemon=True)
        self._thread.start()

    def _junk(self) -> tuple[str, bytes]:
        kind = self._rng.randrange(4)
        if kind == 0:
            return f"novice/{ROBOT}/cmd/status", self._rng.randbytes(self._rng.randrange(1, 64))
        if kind == 1:
            return f"novice/{ROBOT}/cmd/no_such_verb_{self._rng.randrange(1000)}", b"{}"
        if kind == 2:
            return f"novice/{ROBOT}/cmd/*", b"{}"
        return f"novice/{ROBOT}/cmd/move", b'{"mm": "far"}'

    def _run(self) -> None:
        while not self._stop.is_set():
            if not self._slots.acquire(timeout=0.1):
                continue
            key, payload = self._junk()
            try:
                answered: zenoh.handlers.Callback[zenoh.Reply] = zenoh.handlers.Callback(
                    _ignore, self._slots.release)
                self.session.get(key, handler=answered, payload=payload, timeout=2.0)
                self.sent += 1
            except Exception as exc:  # noqa: BLE001 - a flood goes on
                self._slots.release()
                log.debug("flood query: %s", exc)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(5)
        for subscriber in self.subscribers:
            subscriber.undeclare()
        self.session.close()


class RogueProcess:
    """The flood from a process of its own, as a rogue program would send it (in the bench's
    process, its reply callbacks would keep the operator's own client waiting)."""

    def __init__(self, endpoint: str, in_flight: int) -> None:
        self.proc = subprocess.Popen([sys.executable, "-m", "bench.estop", "--rogue", endpoint,
                                      "--flood-in-flight", str(in_flight)],
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        assert self.proc.stdout is not None
        if self.proc.stdout.readline().strip() != "flooding":
            raise RuntimeError("the rogue client did not start")
        self.sent = 0

    def close(self) -> None:
        assert self.proc.stdin is not None and self.proc.stdout is not None
        self.proc.stdin.close()
        self.sent = int(self.proc.stdout.readline() or 0)
        self.proc.wait(30)
        self.proc.stdout.close()


def _rogue(endpoint: str, in_flight: int) -> int:
    flood = Flood(endpoint, in_flight)
    sys.stdout.write("flooding\n")
    sys.stdout.flush()
    sys.stdin.read()
    flood.close()
    sys.stdout.write(f"{flood.sent}\n")
    return 0


def _one_stop(client: Client, tap: Tap, rig: Rig) -> dict[str, Any]:
    sent = time.monotonic()
    stop = client.call("stop", timeout=10.0)
    replied = time.monotonic()
    platform = tap.first_after("labmate", ("stop",), sent)
    arm = tap.first_after("crsplus", ("ctrl-c", "halt-line"), sent)
    receipt = _first_after(rig.wire()["labmate"]["stop"], sent)
    return {"stop_ok": bool(stop.get("ok")), "reply_ms": (replied - sent) * 1e3,
            "daemon_stop_ms": stop["stop_s"] * 1e3 if isinstance(stop.get("stop_s"), float) else None,
            "platform_wire_ms": (platform["wire"] - sent) * 1e3 if platform else None,
            "platform_written_ms": (platform["read"] - sent) * 1e3 if platform else None,
            "arm_wire_ms": (arm["wire"] - sent) * 1e3 if arm else None,
            "arm_how": arm["what"] if arm else None,
            "platform_rig_receipt_ms": (receipt - sent) * 1e3 if receipt is not None else None}


def _job(client: Client, verb: str, args: dict[str, Any]) -> threading.Thread:
    worker = threading.Thread(target=lambda: client.call(verb, args, timeout=300.0), name=f"bench-{verb}",
                              daemon=True)
    worker.start()
    return worker


def _lower_priority(pid: int, nice: int) -> None:
    """Every thread of ``pid`` to ``nice`` (Linux applies a process's nice per thread)."""
    for task in Path(f"/proc/{pid}/task").iterdir():
        try:
            os.setpriority(os.PRIO_PROCESS, int(task.name), nice)
        except OSError as exc:
            log.warning("renicing the rig's thread %s: %s", task.name, exc)


def _ignore(_reply: zenoh.Reply) -> None:
    pass


def _reset(client: Client) -> None:
    reply: dict[str, Any] = {}
    for _ in range(50):
        reply = client.call("reset", timeout=10.0)
        if reply.get("ok"):
            return
        time.sleep(0.1)  # the stopped job is still ending
    raise RuntimeError(f"reset refused: {reply}")


def state_repeats(state: str, repeats: int, client: Client, saver: Client, tap: Tap, rig: Rig, endpoint: str,
                  flood_in_flight: int, rng: random.Random) -> dict[str, Any]:
    rows: list[dict[str, Any]] = []
    flood = RogueProcess(endpoint, flood_in_flight) if state == "flood" else None
    try:
        for _ in range(repeats):
            worker: threading.Thread | None = None
            saving = threading.Event()
            saves: list[float] = []
            if state in ("platform moving", "flood"):
                rig.carry_to_start()
                worker = _job(client, "move", {"mm": -MOVE_MM})
                if not _wait_moving(rig, "platform_moving", worker):
                    continue
                time.sleep(rng.uniform(0.05, 0.25))
            elif state == "arm moving":
                waist = rig.get("/truth")["arm"]["link_deg"][0]
                target = max(ARM_SWING, key=lambda pose: abs(pose[0] - waist))
                worker = _job(client, "joints", {"deg": target})
                if not _wait_moving(rig, "arm_moving", worker):
                    continue
                time.sleep(rng.uniform(0.02, 0.12))
            elif state == "training":
                worker = _job(client, "train", {"reaching": 8})
                time.sleep(rng.uniform(0.5, 3.0))
            elif state == "saving":
                def save_loop(saving: threading.Event = saving, saves: list[float] = saves) -> None:
                    while not saving.is_set():
                        started = time.monotonic()
                        saver.call("save", timeout=30.0)
                        saves.append(time.monotonic() - started)
                worker = threading.Thread(target=save_loop, name="bench-saver", daemon=True)
                worker.start()
                time.sleep(rng.uniform(0.2, 0.6))
            else:
                time.sleep(rng.uniform(0.05, 0.25))
            row = _one_stop(client, tap, rig)
            saving.set()
            if worker is not None:
                worker.join(300.0)
            if saves:
                row["save_ms_median"] = statistics.median(saves) * 1e3
            rows.append(row)
            _reset(client)
            if state == "arm moving" or state == "training":
                client.call("joints", {"deg": [0.0, 90.0, 0.0, 0.0, 0.0]}, timeout=120.0)
                _reset(client)
    finally:
        if flood is not None:
            flood.close()
    out: dict[str, Any] = {"state": state, "rows": rows, "summary": _summary(rows)}
    if flood is not None:
        out["flood_queries_sent"] = flood.sent
    return out


def _summary(rows: list[dict[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {"stops": len(rows)}
    for field in ("platform_wire_ms", "arm_wire_ms", "platform_written_ms", "platform_rig_receipt_ms", "reply_ms"):
        values = [r[field] for r in rows if r.get(field) is not None]
        out[field] = ({"median": statistics.median(values), "p99": percentile(values, 0.99), "max": max(values),
                       "n": len(values), "missing": len(rows) - len(values)} if values else None)
    return out


def published() -> dict[str, Any]:
    """The e-stop figures of the published daemon bench (the emulators' receipts)."""
    try:
        data = json.loads(PUBLISHED.read_text())
    except (OSError, ValueError):
        return {}
    out = {}
    for device, block in (data.get("estop") or {}).items():
        summary = block.get("summary") or {}
        out[device] = {"platform_stop_frame_ms": summary.get("platform_stop_frame_ms"),
                       "arm_halt_ms": summary.get("arm_halt_ms"),
                       "loadavg_start": (data.get("machine") or {}).get("loadavg_start")}
    return out


class TappedDaemon(NamedTuple):
    """A daemon on the tap's lines, the tap, and the rig behind it."""

    daemon: DaemonProcess
    tap: Tap
    rig: Rig
    rig_pid: int


@contextlib.contextmanager
def tapped_daemon(work: Path, time_scale: float = 1.0, extra_config: str = "") -> Iterator[TappedDaemon]:
    """The rig (at nice ``RIG_NICE``), the tap on both of its lines, and ``noviced`` on the
    tap's PTYs with ``extra_config`` (TOML) beside the device tables; each closed again."""
    with RigProcess(["--time-scale", f"{time_scale:g}"]) as rig_process:
        _lower_priority(rig_process.info["pid"], RIG_NICE)
        tap = Tap(work, rig_process.info)
        try:
            tapped = {**rig_process.info, **tap.links}
            daemon = DaemonProcess(work, robot=ROBOT, args=(), config_text=device_config(tapped) + extra_config)
            try:
                daemon.wait_ready()
                yield TappedDaemon(daemon, tap, Rig(rig_process.info["control"]), int(rig_process.info["pid"]))
            finally:
                daemon.close()
        finally:
            tap.close()


def run(repeats: int, flood_in_flight: int, states: tuple[str, ...]) -> dict[str, Any]:
    rng = random.Random(3)
    results: dict[str, Any] = {"repeats": repeats, "bound_ms": {"p99": BOUND_P99_MS, "max": BOUND_MAX_MS},
                               "line_floor_ms": {"platform STOP frame (8 bytes at 9600 8N1)": 8 * 10 / 9.6,
                                                 "arm Ctrl-C (1 byte)": 10 / 9.6},
                               "published": published(), "states": {}}
    with tempfile.TemporaryDirectory(prefix="bench-estop-") as tmp, tapped_daemon(Path(tmp)) as under_test:
        client = under_test.daemon.client()
        saver = Client(ROBOT, connect=under_test.daemon.endpoint)
        try:
            for state in states:
                started = time.monotonic()
                result = state_repeats(state, repeats, client, saver, under_test.tap, under_test.rig,
                                       under_test.daemon.endpoint, flood_in_flight, rng)
                result["seconds"] = time.monotonic() - started
                results["states"][state] = result
                log.info("%s: %s", state, result["summary"])
        finally:
            saver.close()
    return results


DEVICES = (("platform_wire_ms", "platform STOP frame"), ("arm_wire_ms", "arm halt (first Ctrl-C)"))


def summarize(raw: dict[str, Any], out_dir: Path) -> Experiment:
    """The report's view (``bench.report``): median, p99 and max for each device in each state."""
    from bench.results import Experiment

    exp = Experiment("estop", "The e-stop to the wire, tap-timed, in every state of the daemon",
                     "— (the paper's robot had no daemon)", [])
    exp.basis = (f"no seed (one run of one daemon): {raw['repeats']} stops in each state, timed from sending "
                 "cmd/stop to the last byte's modelled end on a 9600-baud line, by a tap process on each line")
    exp.over = f"1 run (no seed): {raw['repeats']} stops"
    for state, block in raw["states"].items():
        for key, what in DEVICES:
            figures = block["summary"].get(key) or {}
            for stat in ("median", "p99", "max"):
                exp.add(f"e-stop to the wire (tap), {what}, {state}, {stat}", [figures.get(stat)], "ms",
                        headline=stat == "p99" and state in ("platform moving", "flood"))
    floor = raw["line_floor_ms"]
    exp.notes.append(f"Bound: p99 at most {raw['bound_ms']['p99']:g} ms and max at most {raw['bound_ms']['max']:g} ms. "
                     "The line's own floor: " + "; ".join(f"{k} {v:.2f} ms" for k, v in floor.items())
                     + " (a STOP written behind a frame already on the line waits for it: up to 14.6 ms more "
                     "behind a MOVE). The rig runs at nice 10 (it stands in for hardware of its own).")
    exp.plots.append(_plot(raw, out_dir))
    return exp


def _plot(raw: dict[str, Any], out_dir: Path) -> str:
    from bench.plots import pyplot, save

    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(8, 3.4), sharey=True)
    for ax, (key, what) in zip(axes, DEVICES, strict=True):
        labels, data = [], []
        for state, block in raw["states"].items():
            values = [r[key] for r in block["rows"] if r.get(key) is not None]
            if values:
                labels.append(state.replace(" ", "\n"))
                data.append(values)
        ax.boxplot(data)
        ax.axhline(raw["bound_ms"]["p99"], color="tab:red", lw=0.8, ls="--", label="p99 bound")
        ax.set_xticks(range(1, len(labels) + 1), labels, fontsize=7)
        ax.set_title(what, fontsize=9)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("ms from cmd/stop to the wire (tap)")
    axes[0].legend(fontsize=7)
    return save(fig, out_dir, "estop.png")


def _fmt(figures: dict[str, Any] | None) -> str:
    if not figures:
        return "      -        -        -"
    return f"{figures['median']:7.1f}  {figures['p99']:7.1f}  {figures['max']:7.1f}"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeats", type=int, default=REPEATS, help=f"stops in each state (default {REPEATS})")
    parser.add_argument("--quick", action="store_true", help="10 stops in each state")
    parser.add_argument("--flood-in-flight", type=int, default=64, help="the rogue client's queries in flight")
    parser.add_argument("--states", default=",".join(STATES), help="comma-separated subset of: " + ", ".join(STATES))
    parser.add_argument("--out", type=Path, default=OUT, help="where estop.json goes (default bench/out)")
    parser.add_argument("--rogue", metavar="ENDPOINT", help=argparse.SUPPRESS)  # the flood's own process
    args = parser.parse_args(argv)
    if args.rogue:
        return _rogue(args.rogue, args.flood_in_flight)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    states = tuple(s.strip() for s in args.states.split(","))
    if unknown := set(states) - set(STATES):
        parser.error(f"unknown states: {sorted(unknown)}")
    result = run(10 if args.quick else args.repeats, args.flood_in_flight, states)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "estop.json").write_text(json.dumps(result, indent=2) + "\n")
    out = sys.stdout
    out.write(f"e-stop to the wire (ms from sending cmd/stop; tap-timed at 9600 baud), bound p99 <= "
              f"{BOUND_P99_MS:g}, max <= {BOUND_MAX_MS:g}\n")
    out.write(f"{'state':<16} {'platform STOP frame':>26}   {'arm halt (first Ctrl-C)':>26}   "
              f"{'rig receipt (old way)':>26}\n")
    out.write(f"{'':<16} {'median      p99      max':>26}   {'median      p99      max':>26}   "
              f"{'median      p99      max':>26}\n")
    for state, data in result["states"].items():
        s = data["summary"]
        out.write(f"{state:<16} {_fmt(s['platform_wire_ms']):>26}   {_fmt(s['arm_wire_ms']):>26}   "
                  f"{_fmt(s['platform_rig_receipt_ms']):>26}\n")
    for device, figures in result["published"].items():
        p, a = figures["platform_stop_frame_ms"] or {}, figures["arm_halt_ms"] or {}
        out.write(f"published ({device} moving; the rig's receipts): platform median {p.get('median', 0):.1f} "
                  f"max {p.get('max', 0):.1f}, arm median {a.get('median', 0):.1f} max {a.get('max', 0):.1f}\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
