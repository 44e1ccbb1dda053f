"""Daemon bench: state publishing, e-stop latency to the wire, control-loop lateness and the
daemon's CPU and memory, measured against a real ``noviced --sim`` subprocess.

Run ``python -m bench.daemon [--quick]`` (or ``python bench/daemon.py``). It writes a
configuration (loopback endpoint on a free port; the daemon keeps Zenoh's multicast scouting
off in every configuration, ``noviced.bus.zenoh_config``), starts ``noviced --sim`` (which
starts the rig as its own child), talks to it over Zenoh with ``noviced.bus.Client`` and reads
the rig's HTTP control interface (``/wire``: when the emulators received stop commands;
``/truth``; ``/scene``). In order:

1. idle: every ``state/*`` topic for ``--rate-s`` seconds — configured rate (``cmd/config``),
   measured rate, inter-arrival p50/p99/max and jitter (p99 - p50, and the standard
   deviation), plus the interval between the daemon's own ``time`` stamps (publisher side);
   topics configured but never published are listed as such. The idle phase lasts at least
   one lateness window (below) so its loop figures describe idleness only; CPU and RSS of the
   daemon (``/proc/<pid>``, the rig child separately) over the whole phase.
2. training: ``cmd/train {"reaching": 8}`` — loop lateness, overruns, CPU and RSS while it
   runs; ``--quick`` e-stops it after one lateness window (then ``cmd/reset``). The window is
   the daemon's ``loop.timing_window``: 1000 ticks (50 s at 20 Hz), ``--quick`` 200 (10 s).
3. after training: no command for half of ``--move-s`` — what runs by itself once networks
   exist (the background trainer refines them), so that its share can be told apart from
   the next phase's.
4. moving: back-and-forth ``move`` jobs of 3000 mm (the robot is first carried back to the
   scene's start pose through the rig's control interface) — loop, CPU, RSS.
5. e-stop: ``--repeats`` times while the platform moves (a 3000 mm ``move`` job, backwards
   from the start pose), and as often while the arm moves (a ``joints`` job swinging the waist
   240 degrees): ``cmd/stop`` is sent a random 50..250 ms (arm: 20..120 ms) after the rig says
   the device moves; the latency is from sending the query to the emulator's receipt of the
   platform's STOP frame and of the arm's halt (Ctrl-C in motion, a HALT line when idle), both
   on ``time.monotonic()`` (CLOCK_MONOTONIC, one clock for every process on the machine);
   also the time to the stop command's reply and to the stopped job's reply. Each repeat ends
   with ``cmd/reset``. A third set sends ``cmd/stop`` with nothing moving: no job holds a
   line and the rig renders nothing, so it shows what the daemon and the serial lines cost
   without a job. All three run last, after training, so the daemon's background trainer is
   refining the networks meanwhile, as it would in service. (While a device moves the rig
   renders frames, and its emulator threads can wait for the interpreter lock meanwhile: a
   receipt is stamped when the emulator gets to it. The round trips of the bench's
   ``GET /wire`` polls, served by the same process, are reported as a measure of that.)

Each phase also reports the serial links' retransmits and timeouts over it (from
``state/health``).

Loop lateness comes from ``cmd/status`` (``loop``): its percentiles are over the daemon's last
``LoopTiming`` window of ticks, so a phase's p50/p99 are read at its end once it has lasted a
whole window (the JSON says what fraction of the window fell inside the phase); overruns and
iterations are differences over the phase. Writes ``bench/out/daemon.json``. Figures are
printed; nothing is asserted. The bench's own process shares the machine's cores with the
daemon and the rig; it polls lightly (``/proc`` once a second, status every 2 s).
"""

from __future__ import annotations

import argparse
import functools
import itertools
import json
import logging
import os
import random
import signal
import statistics
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

if __package__ in (None, ""):  # run as a script: make the repository importable
    sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from bench.plots import pyplot, save
from harness import DaemonProcess, RigClient
from harness.daemon import process_alive
from noviced import config as configuration
from noviced.bus import Client

if TYPE_CHECKING:
    from bench.results import Experiment

log = logging.getLogger(__name__)

ROBOT = "novice"
STATE_TOPICS = ("pose", "arm", "vision", "job", "health")  # publish.* keys that name state topics
MOVE_MM = 3000.0
ARM_SWING = ([-120.0, 90.0, 0.0, 0.0, 0.0], [120.0, 90.0, 0.0, 0.0, 0.0])  # upright arm, waist swing
TRAIN_ARGS = {"reaching": 8}
# The daemon's lateness window (ticks): loop.timing_window's default, read rather than retyped.
LOOP_WINDOW_TICKS = configuration.default().loop.timing_window
QUICK_WINDOW_TICKS = 200  # --quick: the daemon's loop.timing_window (10 s at 20 Hz), so each phase can be short


def percentile(samples: list[float], fraction: float) -> float:
    ordered = sorted(samples)
    return ordered[min(len(ordered) - 1, int(round(fraction * (len(ordered) - 1))))]


def _ms(value: float | None) -> float | None:
    return None if value is None else value * 1e3


def _fmt(value: float | None, width: int = 8, digits: int = 1) -> str:
    return f"{'-':>{width}}" if value is None else f"{value:>{width}.{digits}f}"


# --- the daemon under test ----------------------------------------------------------------


class DaemonUnderTest(DaemonProcess):
    """``noviced --sim`` through the harness, on a free loopback port, its log in a file;
    close() stops it with SIGTERM (then SIGKILL) and makes sure its rig child is gone too."""

    def __init__(self, workdir: Path, time_scale: float, seed: int | None, window_ticks: int) -> None:
        sim = f"time_scale = {float(time_scale)}\n" + (f"seed = {int(seed)}\n" if seed is not None else "")
        # The daemon sets scouting/multicast/enabled=false itself (no key can enable it).
        super().__init__(workdir, robot=ROBOT, args=("--sim",),
                         config_text=f"[loop]\ntiming_window = {int(window_ticks)}\n[sim]\n{sim}")
        self.rig_pid: int | None = None

    def connect(self) -> Client:
        self.wait_ready(120.0)
        client = self.client()
        self.rig_pid = client.call("status")["rig"]["pid"]
        return client

    def log_tail(self, lines: int = 30) -> str:
        return "\n".join(self.log_text(100_000).splitlines()[-lines:])

    def finish(self) -> int | None:
        """Stop it (SIGTERM, then SIGKILL), its rig too; the daemon's exit code."""
        self.forget_client()
        code = self.stop(20.0)
        if self.rig_pid is not None and process_alive(self.rig_pid):
            # The daemon normally takes its rig down; a killed daemon leaves it (own session).
            log.warning("the rig (pid %d) outlived the daemon: stopping it", self.rig_pid)
            _terminate(self.rig_pid)
        self.close()
        return code


def _terminate(pid: int) -> None:
    for sig, wait_s in ((signal.SIGTERM, 15.0), (signal.SIGKILL, 5.0)):
        try:
            os.kill(pid, sig)
        except ProcessLookupError:
            return
        deadline = time.monotonic() + wait_s
        while process_alive(pid) and time.monotonic() < deadline:
            time.sleep(0.1)
        if not process_alive(pid):
            return


class Rig:
    """The rig's control interface (plain HTTP: this side imports no simrig code)."""

    def __init__(self, url: str) -> None:
        self.url = url.rstrip("/")
        self.reader = RigClient(url)
        self.wire_rtt_s: list[float] = []  # round trips of GET /wire: how responsive the rig is

    def get(self, path: str) -> Any:
        return self.reader.get(path)

    def wire(self) -> dict[str, Any]:
        started = time.monotonic()
        reply = self.reader.get("/wire")
        self.wire_rtt_s.append(time.monotonic() - started)
        return reply

    def post(self, path: str, **args: Any) -> Any:
        return self.reader.post(path, **args)

    def carry_to_start(self) -> None:
        start = self.get("/scene")["robot"]
        self.post("/perturb/robot", x_mm=start["x_mm"], y_mm=start["y_mm"], heading_deg=start["heading_deg"])


# --- /proc sampling -----------------------------------------------------------------------

CLOCK_TICK_S = 1.0 / os.sysconf("SC_CLK_TCK")


def proc_sample(pid: int) -> dict[str, float] | None:
    """CPU seconds (utime + stime, all threads), RSS and thread count of ``pid`` now."""
    try:
        with open(f"/proc/{pid}/stat", "rb") as fh:
            fields = fh.read().rsplit(b")", 1)[1].split()
        with open(f"/proc/{pid}/status") as fh:
            status = dict(line.split(":", 1) for line in fh if ":" in line)
    except OSError:
        return None
    return {"t": time.monotonic(), "cpu_s": (int(fields[11]) + int(fields[12])) * CLOCK_TICK_S,
            "rss_mb": int(status["VmRSS"].split()[0]) / 1024.0, "threads": int(status["Threads"])}


class ProcWatch:
    """Samples processes once a second on a thread of its own, between start() and stop()."""

    def __init__(self, pids: dict[str, int], every_s: float = 1.0) -> None:
        self.pids = pids
        self.every_s = every_s
        self.samples: dict[str, list[dict[str, float]]] = {name: [] for name in pids}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="bench-procwatch", daemon=True)

    def _take(self) -> None:
        for name, pid in self.pids.items():
            sample = proc_sample(pid)
            if sample is not None:
                self.samples[name].append(sample)

    def _run(self) -> None:
        while not self._stop.wait(self.every_s):
            self._take()

    def start(self) -> ProcWatch:
        self._take()
        self._thread.start()
        return self

    def stop(self) -> dict[str, dict[str, Any]]:
        self._stop.set()
        self._thread.join()
        self._take()
        out: dict[str, dict[str, Any]] = {}
        for name, samples in self.samples.items():
            if len(samples) < 2:
                out[name] = {"error": "process not readable"}
                continue
            first, last = samples[0], samples[-1]
            wall = last["t"] - first["t"]
            steps = [(b["cpu_s"] - a["cpu_s"]) / (b["t"] - a["t"]) * 100 for a, b in itertools.pairwise(samples)
                     if b["t"] > a["t"]]
            rss = [s["rss_mb"] for s in samples]
            out[name] = {"wall_s": wall, "cpu_pct_of_one_core": (last["cpu_s"] - first["cpu_s"]) / wall * 100,
                         "cpu_pct_max_1s": max(steps) if steps else None,
                         "rss_mb_start": rss[0], "rss_mb_end": rss[-1], "rss_mb_max": max(rss),
                         "threads_max": max(s["threads"] for s in samples)}
        return out


class HealthWatch:
    """The latest ``state/health`` sample, for the serial links' counters (retransmits,
    timeouts) at a phase's start and end."""

    def __init__(self, client: Client) -> None:
        self.latest: dict[str, Any] | None = None
        self.count = 0
        self._subscription = client.subscribe("state/health", self._on_sample)

    def _on_sample(self, _topic: str, value: Any) -> None:
        if isinstance(value, dict):
            self.latest, self.count = value, self.count + 1

    def fresh(self, timeout_s: float = 3.0) -> dict[str, Any] | None:
        """A sample published after this call (health comes at its own rate)."""
        seen, deadline = self.count, time.monotonic() + timeout_s
        while self.count == seen and time.monotonic() < deadline:
            time.sleep(0.02)
        return self.latest

    def close(self) -> None:
        self._subscription.close()


def link_delta(before: dict[str, Any] | None, after: dict[str, Any] | None) -> dict[str, Any] | None:
    """Per serial link: frames sent, retransmits, timeouts, CRC and echo errors in between."""
    if not before or not after or "links" not in before or "links" not in after:
        return None
    out = {}
    for link, stats in after["links"].items():
        prior = before["links"].get(link) or {}
        out[link] = {key: stats[key] - prior.get(key, 0) for key in
                     ("frames_sent", "retransmits", "timeouts", "crc_errors", "echo_errors")
                     if isinstance(stats.get(key), (int, float))}
        out[link]["rtt_max_s_lifetime"] = stats.get("rtt_max_s")
    return out


# --- 1. state publishing --------------------------------------------------------------------


def measure_rates(client: Client, configured: dict[str, float], seconds: float) -> dict[str, Any]:
    arrivals: dict[str, list[float]] = {}
    stamps: dict[str, list[float]] = {}
    counting = threading.Event()

    def record(topic: str, value: Any) -> None:
        if not counting.is_set():
            return
        now = time.monotonic()
        name = topic.split("/", 1)[1] if topic.startswith("state/") else topic
        arrivals.setdefault(name, []).append(now)
        if isinstance(value, dict) and isinstance(value.get("time"), (int, float)):
            stamps.setdefault(name, []).append(float(value["time"]))

    subscription = client.subscribe("state/*", record, capacity=4096)
    try:
        time.sleep(1.0)  # the subscription reaches the router; samples then flow
        counting.set()
        started = time.monotonic()
        time.sleep(seconds)
        counting.clear()
        window = time.monotonic() - started
    finally:
        subscription.close()
    topics: dict[str, Any] = {}
    for name in sorted(set(configured) | set(arrivals), key=lambda n: (n not in STATE_TOPICS, n)):
        times = arrivals.get(name, [])
        row: dict[str, Any] = {"configured_hz": configured.get(name), "samples": len(times)}
        if len(times) >= 3:
            gaps = [b - a for a, b in itertools.pairwise(times)]
            p50, p99 = percentile(gaps, 0.5), percentile(gaps, 0.99)
            row.update(measured_hz=(len(times) - 1) / (times[-1] - times[0]),
                       interarrival_ms={"p50": p50 * 1e3, "p99": p99 * 1e3, "max": max(gaps) * 1e3,
                                        "min": min(gaps) * 1e3},
                       jitter_ms={"p99_minus_p50": (p99 - p50) * 1e3, "std": statistics.pstdev(gaps) * 1e3})
            sent = stamps.get(name, [])
            if len(sent) >= 3:
                sent_gaps = [b - a for a, b in itertools.pairwise(sent)]
                row["sent_interval_ms"] = {"p50": percentile(sent_gaps, 0.5) * 1e3,
                                           "p99": percentile(sent_gaps, 0.99) * 1e3, "max": max(sent_gaps) * 1e3}
        elif not times:
            row["note"] = "published nothing"
        topics[name] = row
    return {"window_s": window, "topics": topics}


# --- loop timing ------------------------------------------------------------------------------


class LoopPhase:
    """Status samples of the control loop from a phase's start to its end."""

    def __init__(self, client: Client) -> None:
        self.client = client
        self.start = self._loop()
        self.window_ticks = int(self.start["recent_window_ticks"])  # the daemon's loop.timing_window
        self.samples: list[dict[str, float]] = []

    def _loop(self) -> dict[str, float]:
        loop = dict(self.client.call("status", timeout=10.0, check=True)["loop"])
        loop["at"] = time.monotonic()
        return loop

    def sample(self) -> dict[str, float]:
        loop = self._loop()
        self.samples.append(loop)
        return loop

    def result(self) -> dict[str, Any]:
        end = self.samples[-1] if self.samples else self.sample()
        start = self.start
        ticks = end["iterations"] - start["iterations"]
        window = self.window_ticks
        whole = [s for s in self.samples if s["iterations"] - start["iterations"] >= window]
        out: dict[str, Any] = {
            "phase_s": end["at"] - start["at"], "iterations": ticks,
            "overruns": end["overruns"] - start["overruns"],
            "window_ticks": window, "window_in_phase": min(1.0, ticks / window),
            "late_p50_ms": end["recent_late_p50_s"] * 1e3, "late_p99_ms": end["recent_late_p99_s"] * 1e3,
            "late_max_ms": end["recent_late_max_s"] * 1e3,
            "lifetime_max_late_ms": end["max_late_s"] * 1e3,
            "lifetime_max_late_rose_in_phase": end["max_late_s"] > start["max_late_s"],
            "mean_period_ms_lifetime": end["mean_period_s"] * 1e3, "period_ms": end["period_s"] * 1e3,
        }
        if whole:
            # Every window read here lies inside the phase: the worst of them.
            out["worst_window_p99_ms"] = max(s["recent_late_p99_s"] for s in whole) * 1e3
            out["worst_window_max_ms"] = max(s["recent_late_max_s"] for s in whole) * 1e3
        return out


def command_rtt(client: Client, calls: int) -> dict[str, Any]:
    """Round trips of commands to the real daemon, idle: ``status`` (answered on the
    dispatcher thread) and a ``move`` refused for its argument (answered by a job's worker
    thread; nothing moves), ms."""
    rows: dict[str, Any] = {}
    for name, verb, args in (("status (inline)", "status", {}), ("refused move (worker)", "move", {"mm": "x"})):
        for _ in range(min(20, calls)):  # warm-up: the first queries set up routes
            client.call(verb, args)
        samples = []
        for _ in range(calls):
            started = time.perf_counter()
            client.call(verb, args)
            samples.append((time.perf_counter() - started) * 1e3)
        rows[name] = {"calls": calls, "p50_ms": percentile(samples, 0.5), "p99_ms": percentile(samples, 0.99),
                      "max_ms": max(samples)}
    return rows


def _phase_until(client: Client, loop: LoopPhase, until: Callable[[], bool], every_s: float = 2.0) -> None:
    while not until():
        deadline = time.monotonic() + every_s
        loop.sample()
        while time.monotonic() < deadline and not until():
            time.sleep(0.05)


# --- phases -----------------------------------------------------------------------------------


def idle_phase(client: Client, pids: dict[str, int], configured: dict[str, float], rate_s: float,
               min_s: float) -> dict[str, Any]:
    loop = LoopPhase(client)
    watch = ProcWatch(pids).start()
    started = time.monotonic()
    rates = measure_rates(client, configured, rate_s)
    need = max(min_s, loop.window_ticks * loop.start["period_s"] + 2.0)
    _phase_until(client, loop, lambda: time.monotonic() - started >= need
                 and (not loop.samples or loop.samples[-1]["iterations"] - loop.start["iterations"]
                      >= loop.window_ticks))
    loop.sample()
    return {"rates": rates, "loop": loop.result(), "process": watch.stop()}


def train_phase(client: Client, pids: dict[str, int], stop_after_s: float | None,
                timeout_s: float) -> dict[str, Any]:
    loop = LoopPhase(client)
    progress: list[tuple[float, str | None, int | None, int | None]] = []
    outcome: dict[str, Any] = {}
    started = time.monotonic()

    def train() -> None:
        try:
            outcome["reply"] = client.call(
                "train", TRAIN_ARGS, timeout=timeout_s,
                on_progress=lambda m: progress.append((time.monotonic() - started, m.get("procedure"),
                                                       m.get("done"), m.get("wanted"))))
        except Exception as exc:  # noqa: BLE001 - reported
            outcome["exception"] = f"{type(exc).__name__}: {exc}"

    watch = ProcWatch(pids).start()
    worker = threading.Thread(target=train, name="bench-train", daemon=True)
    worker.start()
    stop_reply = None
    try:
        if stop_after_s is not None:
            _phase_until(client, loop, lambda: not worker.is_alive() or time.monotonic() - started >= stop_after_s)
        else:
            _phase_until(client, loop, lambda: not worker.is_alive())
        if worker.is_alive():
            loop.sample()  # the phase ends here, with the job still running
            stop_reply = client.call("stop", timeout=10.0)
        else:
            # The last status sample was taken while the job ran (or just as it ended).
            pass
    finally:
        worker.join(timeout_s)
        process = watch.stop()
    wall = time.monotonic() - started
    if stop_reply is not None:
        client.call("reset", timeout=10.0, check=True)
    reply = outcome.get("reply") or {}
    procedures: dict[str, dict[str, Any]] = {}
    for at, name, done, wanted in progress:
        entry = procedures.setdefault(str(name), {"first_s": at, "done": done, "wanted": wanted})
        entry.update(last_s=at, done=done, wanted=wanted)
    return {"args": TRAIN_ARGS, "wall_s": wall, "stopped_by_bench": stop_reply is not None,
            "finished": bool(reply.get("ok")),
            "error": (reply.get("error") or {}).get("code") if reply else outcome.get("exception"),
            "procedures": procedures, "loop": loop.result(), "process": process}


def quiet_phase(client: Client, pids: dict[str, int], seconds: float) -> dict[str, Any]:
    """No command for ``seconds``: CPU, RSS and loop (what runs in the background by itself)."""
    loop = LoopPhase(client)
    watch = ProcWatch(pids).start()
    started = time.monotonic()
    _phase_until(client, loop, lambda: time.monotonic() - started >= seconds)
    loop.sample()
    return {"loop": loop.result(), "process": watch.stop()}


def move_phase(client: Client, rig: Rig, pids: dict[str, int], seconds: float) -> dict[str, Any]:
    rig.carry_to_start()
    loop = LoopPhase(client)
    watch = ProcWatch(pids).start()
    started = time.monotonic()
    moves, failed, sign = 0, [], -1.0  # backwards first: away from the table
    next_sample = started
    while time.monotonic() - started < seconds:
        reply = client.call("move", {"mm": sign * MOVE_MM}, timeout=120.0)
        moves += 1
        if not reply.get("ok"):
            failed.append(reply.get("error"))
        sign = -sign
        if time.monotonic() >= next_sample:
            loop.sample()
            next_sample = time.monotonic() + 2.0
    loop.sample()
    process = watch.stop()
    return {"moves": moves, "move_mm": MOVE_MM, "failed": failed, "wall_s": time.monotonic() - started,
            "loop": loop.result(), "process": process}


# --- e-stop latency ---------------------------------------------------------------------------


def _wait_moving(rig: Rig, key: str, worker: threading.Thread, timeout_s: float = 15.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and worker.is_alive():
        if rig.wire()[key]:
            return True
        time.sleep(0.005)
    return False


def _wire_after(rig: Rig, sent: float, timeout_s: float = 2.0) -> dict[str, Any]:
    """/wire once both emulators hold a receipt from after ``sent`` (or after ``timeout_s``)."""
    deadline = time.monotonic() + timeout_s
    while True:
        wire = rig.wire()
        done = (_first_after(wire["labmate"]["stop"], sent) is not None
                and any(h["t"] >= sent for h in wire["crsplus"]["halt"]))
        if done or time.monotonic() > deadline:
            return wire
        time.sleep(0.005)


def _first_after(times: list[float], after: float) -> float | None:
    later = [t for t in times if t >= after]
    return min(later) if later else None


def estop_repeats(client: Client, rig: Rig, device: str, repeats: int, rng: random.Random) -> dict[str, Any]:
    """``device`` is ``platform`` (a long move), ``arm`` (a joints swing) or ``nothing`` (no job:
    what the daemon and the lines cost without a job, or the rig rendering, in the way)."""
    rows: list[dict[str, Any]] = []
    missed = 0
    rig.wire_rtt_s.clear()
    for index in range(repeats):
        verb: str | None
        args: dict[str, Any]
        if device == "nothing":
            verb, args, key, delay = None, {}, "platform_moving", rng.uniform(0.05, 0.25)
        elif device == "platform":
            rig.carry_to_start()
            verb, args, key, delay = "move", {"mm": -MOVE_MM}, "platform_moving", rng.uniform(0.05, 0.25)
        else:
            waist = rig.get("/truth")["arm"]["link_deg"][0]
            target = max(ARM_SWING, key=lambda pose: abs(pose[0] - waist))
            verb, args, key, delay = "joints", {"deg": target}, "arm_moving", rng.uniform(0.02, 0.12)
        job: dict[str, Any] = {}

        def run(verb: str | None = verb, args: dict = args, job: dict = job) -> None:
            if verb is None:  # not started for "nothing"
                return
            try:
                job["reply"] = client.call(verb, args, timeout=120.0)
            except Exception as exc:  # noqa: BLE001 - reported
                job["exception"] = f"{type(exc).__name__}: {exc}"
            job["ended"] = time.monotonic()

        worker = threading.Thread(target=run if verb else lambda: None, name=f"bench-{verb}", daemon=True)
        worker.start()
        try:
            if verb and not _wait_moving(rig, key, worker):
                missed += 1
                continue
            time.sleep(delay)
            sent = time.monotonic()
            stop = client.call("stop", timeout=10.0)
            replied = time.monotonic()
            # Read the receipts now: the emulators keep only the latest few, and a driver may
            # go on repeating its halt until the device answers.
            wire = _wire_after(rig, sent)
        finally:
            worker.join(120.0)
        platform_at = _first_after(wire["labmate"]["stop"], sent)
        halts = [h for h in wire["crsplus"]["halt"] if h["t"] >= sent]
        halt = min(halts, key=lambda h: h["t"]) if halts else None
        job_reply = job.get("reply") or {}
        moving_after = rig.wire()
        rows.append({
            "delay_after_moving_s": delay, "stop_ok": bool(stop.get("ok")),
            "reply_ms": (replied - sent) * 1e3,
            "daemon_stop_ms": _ms(stop.get("stop_s")),
            "platform_stop_frame_ms": _ms(platform_at - sent) if platform_at is not None else None,
            "arm_halt_ms": _ms(halt["t"] - sent) if halt else None,
            "arm_halt_how": halt["how"] if halt else None,
            "still_moving_after_reply": bool(wire[key]),
            "still_moving_after_job": bool(moving_after[key]),
            "job_ended_after_stop_ms": _ms(job["ended"] - sent) if verb and "ended" in job else None,
            "job_error": ((job_reply.get("error") or {}).get("code") if job_reply else job.get("exception"))
            if verb else "no job",
        })
        reset = client.call("reset", timeout=10.0)
        if not reset.get("ok"):
            rows[-1]["reset_error"] = reset.get("error")
        log.debug("e-stop %s %d/%d: %s", device, index + 1, repeats, rows[-1])
    rtt = rig.wire_rtt_s
    # The rig serves /wire from the same process as the emulators: slow round trips mean its
    # threads waited (for the interpreter lock, while it renders), and so did the emulators.
    rig_rtt = ({"n": len(rtt), "p50": percentile(rtt, 0.5) * 1e3, "p99": percentile(rtt, 0.99) * 1e3,
                "max": max(rtt) * 1e3} if rtt else None)
    return {"device_moving": device, "repeats": len(rows), "not_caught_moving": missed, "rows": rows,
            "summary": _estop_summary(rows), "rig_wire_rtt_ms": rig_rtt}


def _estop_summary(rows: list[dict[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for field in ("platform_stop_frame_ms", "arm_halt_ms", "reply_ms", "daemon_stop_ms",
                  "job_ended_after_stop_ms"):
        values = [r[field] for r in rows if r[field] is not None]
        out[field] = ({"median": statistics.median(values), "max": max(values), "min": min(values),
                       "n": len(values)} if values else None)
    hows: dict[str, int] = {}
    for row in rows:
        hows[str(row["arm_halt_how"])] = hows.get(str(row["arm_halt_how"]), 0) + 1
    out["arm_halt_how"] = hows
    out["still_moving_after_reply"] = sum(r["still_moving_after_reply"] for r in rows)
    out["still_moving_after_job"] = sum(r["still_moving_after_job"] for r in rows)
    out["job_errors"] = sorted({str(r["job_error"]) for r in rows})
    return out


# --- the whole run ------------------------------------------------------------------------------


def run(quick: bool, repeats: int, rate_s: float, idle_s: float, move_s: float, time_scale: float,
        seed: int | None, workdir: Path) -> dict[str, Any]:
    after_s = move_s / 2
    rng = random.Random(1)
    window_ticks = QUICK_WINDOW_TICKS if quick else LOOP_WINDOW_TICKS
    daemon = DaemonUnderTest(workdir, time_scale, seed, window_ticks)
    results: dict[str, Any] = {"mode": "quick" if quick else "full", "time_scale": time_scale,
                               "machine": {"cpus": os.cpu_count(), "loadavg_start": os.getloadavg()}}
    started = time.monotonic()
    try:
        t0 = time.monotonic()
        client = daemon.connect()
        results["startup_to_first_status_s"] = time.monotonic() - t0
        status = client.call("status", check=True)
        config = client.call("config", check=True)["config"]
        rig = Rig(status["rig"]["control"])
        pids = {"noviced": daemon.proc.pid, "rig": int(status["rig"]["pid"])}
        configured = {name: float(hz) for name, hz in config["publish"].items() if name in STATE_TOPICS}
        results["config"] = {"loop_rate_hz": config["loop"]["rate_hz"], "publish": config["publish"],
                             "zenoh": config["zenoh"], "pids": pids}
        health = HealthWatch(client)

        def phase(measure: Callable[[], Any]) -> Any:
            before = health.fresh()
            out = measure()
            out_links = link_delta(before, health.fresh())
            if isinstance(out, dict):
                out["links"] = out_links
            return out

        log.info("idle: state topics for %.0f s, loop and CPU for at least one lateness window", rate_s)
        results["idle"] = phase(lambda: idle_phase(client, pids, configured, rate_s, idle_s))
        results["command_rtt"] = command_rtt(client, 200 if quick else 1000)
        window_s = window_ticks / config["loop"]["rate_hz"]
        stop_after_s = max(20.0, window_s + 3) if quick else None
        log.info("training %s%s", TRAIN_ARGS, f" (e-stopped after {stop_after_s:.0f} s)" if quick else "")
        results["training"] = phase(lambda: train_phase(client, pids, stop_after_s, 1800.0))
        log.info("after training: %.0f s without a command", after_s)
        results["after_training"] = phase(lambda: quiet_phase(client, pids, after_s))
        log.info("moving: back-and-forth %.0f mm moves for %.0f s", MOVE_MM, move_s)
        results["moving"] = phase(lambda: move_phase(client, rig, pids, move_s))
        log.info("e-stop: %d repeats each with the platform moving, the arm moving, nothing moving", repeats)
        results["estop"] = {device: phase(functools.partial(estop_repeats, client, rig, device, repeats, rng))
                            for device in ("platform", "arm", "nothing")}
        health.close()
        results["final_status_loop"] = client.call("status")["loop"]
    except BaseException:
        sys.stderr.write(f"bench.daemon failed; the daemon's log ends:\n{daemon.log_tail()}\n")
        raise
    finally:
        results["daemon_exit"] = daemon.finish()
        results["wall_s"] = time.monotonic() - started
    return results


# --- report -------------------------------------------------------------------------------------


def report(results: dict[str, Any]) -> None:
    idle, training, moving = results["idle"], results["training"], results["moving"]
    after = results["after_training"]
    phases = (("idle", idle), ("training", training), ("after", after), ("moving", moving))
    print(f"noviced --sim (time scale {results['time_scale']:g}, loop {results['config']['loop_rate_hz']:g} Hz), "
          f"{results['mode']} run; first status {results['startup_to_first_status_s']:.1f} s after start")
    rates = idle["rates"]
    print(f"\n1. state topics, idle, {rates['window_s']:.0f} s (inter-arrival at the subscriber, ms; "
          "jitter = p99 - p50; sent = the daemon's own time stamps)")
    print(f"   {'topic':<8} {'conf Hz':>7} {'meas Hz':>8} {'n':>5} {'p50':>7} {'p99':>7} {'max':>7} "
          f"{'jitter':>7} {'std':>6} {'sent p99':>8} {'sent max':>8}")
    for name, row in rates["topics"].items():
        if "measured_hz" not in row:
            print(f"   {name:<8} {_fmt(row['configured_hz'], 7)} {'-':>8} {row['samples']:>5}   "
                  f"({row.get('note', 'too few samples')})")
            continue
        ia, jit, sent = row["interarrival_ms"], row["jitter_ms"], row.get("sent_interval_ms") or {}
        print(f"   {name:<8} {_fmt(row['configured_hz'], 7)} {row['measured_hz']:>8.2f} {row['samples']:>5} "
              f"{ia['p50']:>7.1f} {ia['p99']:>7.1f} {ia['max']:>7.1f} {jit['p99_minus_p50']:>7.1f} "
              f"{jit['std']:>6.1f} {_fmt(sent.get('p99'))} {_fmt(sent.get('max'))}")

    print("\n   command round trips to the daemon, idle (ms):")
    for name, row in results.get("command_rtt", {}).items():
        print(f"   {name:<24} {row['calls']:>5} calls  p50 {row['p50_ms']:6.2f}  p99 {row['p99_ms']:6.2f}  "
              f"max {row['max_ms']:6.2f}")

    print("\n2. e-stop: cmd/stop sent -> the emulator received it (ms; median / max over repeats)")
    print(f"   {'while moving':<14} {'n':>3} {'platform STOP frame':>20} {'arm halt':>16} "
          f"{'stop reply':>16} {'in daemon':>16} {'job ended':>18}  arm halt received as")
    for device, block in results["estop"].items():
        s = block["summary"]

        def pair(entry: dict[str, Any] | None) -> str:
            return f"{'-':>7} / {'-':>7}" if not entry else f"{entry['median']:>7.1f} / {entry['max']:>7.1f}"

        hows = ", ".join(f"{k} x{v}" for k, v in s["arm_halt_how"].items())
        print(f"   {device:<14} {block['repeats']:>3} {pair(s['platform_stop_frame_ms']):>20} "
              f"{pair(s['arm_halt_ms']):>16} {pair(s['reply_ms']):>16} {pair(s['daemon_stop_ms']):>16} "
              f"{pair(s['job_ended_after_stop_ms']):>18}  {hows}")
        extra = []
        if block["not_caught_moving"]:
            extra.append(f"{block['not_caught_moving']} repeats never seen moving (skipped)")
        if s["still_moving_after_reply"]:
            extra.append(f"{s['still_moving_after_reply']} still moving when the reply came")
        if s["still_moving_after_job"]:
            extra.append(f"{s['still_moving_after_job']} still moving after the job ended")
        extra.extend(_link_note(block.get("links")))
        if block.get("rig_wire_rtt_ms"):
            w = block["rig_wire_rtt_ms"]
            extra.append(f"rig GET /wire p50 {w['p50']:.1f} / p99 {w['p99']:.1f} / max {w['max']:.1f} ms")
        if extra:
            print(f"   {'':<14} ({'; '.join(extra)})")

    print("\n3. control loop lateness (ms past the tick's schedule; p50/p99/max over the daemon's last "
          f"{idle['loop']['window_ticks']} ticks, read at the phase's end) and overruns in the phase")
    print(f"   {'phase':<10} {'s':>5} {'ticks':>6} {'window':>7} {'p50':>7} {'p99':>7} {'max':>7} "
          f"{'worst p99':>9} {'overruns':>8}")
    for name, phase in phases:
        lp = phase["loop"]
        print(f"   {name:<10} {lp['phase_s']:>5.0f} {lp['iterations']:>6} {lp['window_in_phase'] * 100:>6.0f}% "
              f"{lp['late_p50_ms']:>7.2f} {lp['late_p99_ms']:>7.2f} {lp['late_max_ms']:>7.2f} "
              f"{_fmt(lp.get('worst_window_p99_ms'), 9, 2)} {lp['overruns']:>8}")
    t = training
    state = ("finished" if t["finished"] else
             f"e-stopped by the bench after {t['wall_s']:.0f} s" if t["stopped_by_bench"] else f"failed: {t['error']}")
    reached = ", ".join(f"{n} {p['done']}/{p['wanted']}" for n, p in t["procedures"].items())
    print(f"   training {t['args']}: {state}; procedures: {reached or 'no progress reported'}")
    for name, ph in phases:
        notes = _link_note(ph.get("links"))
        if notes:
            print(f"   serial links, {name}: {'; '.join(notes)}")

    print("   (after = no command, right after training: the background trainer's share)")
    print("\n4. CPU (% of one core, mean over the phase / worst 1 s) and RSS (MB, max)")
    print(f"   {'phase':<10} {'s':>5} {'noviced CPU':>14} {'RSS':>7} {'thr':>4} {'rig CPU':>14} {'RSS':>7}")
    for name, phase in phases:
        d, r = phase["process"]["noviced"], phase["process"]["rig"]
        if "error" in d:
            print(f"   {name:<10} noviced: {d['error']}")
            continue
        rig_cpu = (f"{r['cpu_pct_of_one_core']:>6.1f} / {r['cpu_pct_max_1s']:>5.0f}" if "error" not in r
                   else r["error"])
        print(f"   {name:<10} {d['wall_s']:>5.0f} {d['cpu_pct_of_one_core']:>6.1f} / {d['cpu_pct_max_1s']:>5.0f} "
              f"{d['rss_mb_max']:>7.1f} {d['threads_max']:>4} {rig_cpu:>14} {r.get('rss_mb_max', float('nan')):>7.1f}")
    print(f"\n(daemon exit code {results['daemon_exit']}; bench {results['wall_s']:.0f} s)")


def _link_note(links: dict[str, Any] | None) -> list[str]:
    notes = []
    for name, delta in (links or {}).items():
        lost = {k: v for k, v in delta.items() if k in ("retransmits", "timeouts", "crc_errors", "echo_errors") and v}
        if lost:
            notes.append(f"{name}: " + ", ".join(f"{v} {k.replace('_', ' ')}" for k, v in lost.items())
                         + f" in {delta.get('frames_sent', '?')} frames")
    return notes


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.daemon", description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true",
                        help="5 e-stop repeats each, 10 s of rates, a 200-tick lateness window, training "
                             "e-stopped after 20 s (~1.5 min)")
    parser.add_argument("--repeats", type=int, help="e-stop repeats per device (default 20, quick 5)")
    parser.add_argument("--rate-s", type=float, help="seconds of state topics (default 30, quick 10)")
    parser.add_argument("--idle-s", type=float, help="least idle phase, s (default 60; at least one window)")
    parser.add_argument("--move-s", type=float, help="seconds of back-and-forth moves (default 30, quick 10)")
    parser.add_argument("--time-scale", type=float, default=10.0, help="robot seconds per wall second")
    parser.add_argument("--seed", type=int, help="scene seed (default: the standard scene)")
    parser.add_argument("--out", type=Path, default=Path("bench/out"))
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s")
    # SIGTERM (run_all stopped, a timeout) unwinds like Ctrl-C: the daemon and its rig are stopped.
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))
    quick = args.quick
    repeats = args.repeats or (5 if quick else 20)
    rate_s = args.rate_s or (10.0 if quick else 30.0)
    idle_s = args.idle_s or (0.0 if quick else 60.0)
    move_s = args.move_s or (10.0 if quick else 30.0)
    with tempfile.TemporaryDirectory(prefix="bench-daemon-") as tmp:
        results = run(quick, repeats, rate_s, idle_s, move_s, args.time_scale, args.seed, Path(tmp))
    args.out.mkdir(parents=True, exist_ok=True)
    where = args.out / "daemon.json"
    where.write_text(json.dumps(results, indent=2, default=str))
    report(results)
    print(f"written: {where}")
    return 0


if __name__ == "__main__":
    sys.exit(main())


def summarize(raw: dict[str, Any], out_dir: Path) -> Experiment:
    """The report's view (``bench.report``): the daemon's speed figures."""
    from bench.results import Experiment

    exp = Experiment("daemon", "The daemon: state publishing, command round trips, e-stop, loop, CPU and memory",
                     "— (the paper's robot had no daemon)", [])
    exp.basis = "no seed (one run of one daemon): each figure a median, percentile or rate over that run's samples"
    exp.over = "1 run (no seed)"
    for topic, row in raw["idle"]["rates"]["topics"].items():
        if "measured_hz" in row:
            exp.add(f"state/{topic} rate (configured {row['configured_hz']:g} Hz)", [row["measured_hz"]], "Hz")
            exp.add(f"state/{topic} jitter (inter-arrival p99 - p50)", [row["jitter_ms"]["p99_minus_p50"]], "ms")
    for name, row in raw.get("command_rtt", {}).items():
        exp.add(f"command round trip, {name}, p50", [row["p50_ms"]], "ms", headline=name.startswith("status"))
        exp.add(f"command round trip, {name}, p99", [row["p99_ms"]], "ms")
    for device, block in raw["estop"].items():
        rows = block["rows"]
        for key, what in (("platform_stop_frame_ms", "platform STOP frame"), ("arm_halt_ms", "arm halt")):
            values = [r.get(key) for r in rows]
            # Stamped by the rig's emulator when it gets to the bytes (its rendering can keep it
            # waiting): bench.estop times the wire itself, with a tap of its own.
            exp.add(f"e-stop to the rig's receipt, {what}, while {device} moves, median",
                    [percentile([v for v in values if v is not None], 0.5)] if any(v is not None for v in values)
                    else [], "ms", was=f"e-stop to the wire, {what}, while {device} moves, median")
            exp.add(f"e-stop to the rig's receipt, {what}, while {device} moves, max",
                    [max((v for v in values if v is not None), default=None)], "ms",
                    was=f"e-stop to the wire, {what}, while {device} moves, max")
    for phase in ("idle", "training", "after_training", "moving"):
        block = raw[phase]
        loop = block.get("loop") or {}
        exp.add(f"control loop lateness p99, {phase.replace('_', ' ')}", [loop.get("late_p99_ms")], "ms",
                headline=phase == "training")
        exp.add(f"control loop overruns, {phase.replace('_', ' ')}", [loop.get("overruns")], "ticks")
        noviced = (block.get("process") or {}).get("noviced") or {}
        exp.add(f"noviced CPU, {phase.replace('_', ' ')}", [noviced.get("cpu_pct_of_one_core")], "% of a core",
                headline=phase == "idle")
        exp.add(f"noviced RSS, {phase.replace('_', ' ')}", [noviced.get("rss_mb_max")], "MB")
    exp.notes.append(f"One noviced --sim ({raw['mode']} run, time scale {raw['time_scale']:g}, loop "
                     f"{raw['config']['loop_rate_hz']:g} Hz) on a {raw['machine']['cpus']}-core machine; e-stop "
                     "latency here is from sending cmd/stop to the rig's emulator stamping the frame (rig rendering "
                     "inflates the figures while something moves); the estop experiment times the wire itself.")
    exp.plots.append(_plot_estop(raw, out_dir))
    return exp


def _plot_estop(raw: dict[str, Any], out_dir: Path) -> str:
    plt = pyplot()

    fig, ax = plt.subplots(figsize=(6, 3.4))
    labels, data = [], []
    for device, block in raw["estop"].items():
        for key, what in (("platform_stop_frame_ms", "STOP"), ("arm_halt_ms", "halt")):
            values = [r[key] for r in block["rows"] if r.get(key) is not None]
            if values:
                labels.append(f"{what}\n({device} moving)")
                data.append(values)
    ax.boxplot(data)
    ax.set_xticks(range(1, len(labels) + 1), labels, fontsize=7)
    ax.set_ylabel("ms from cmd/stop to the rig's receipt")
    ax.set_title("E-stop latency")
    ax.grid(alpha=0.3)
    return save(fig, out_dir, "daemon-estop.png")
