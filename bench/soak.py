"""A long day of faults: repeated docks for ``--robot-hours`` of robot time (default 2) at the
rig's time scale 10, with a random fault every 3 to 5 robot minutes (issue 15's soak).

Run ``python -m bench.soak --data-dir STORE [--robot-hours H] [--faults KIND,...]``. It starts ``novice-router`` and
``noviced --sim`` as a Zenoh client of it, on a copy of the trained store ``STORE``, then docks
again and again (the scene reset between docks, seeds 3, 4, 6, 7, 10, 12 in turn) while a
fault injector picks, each time, one of:

- ``noise``: 1 % of bytes corrupted and 1 % dropped on both serial lines, for 20 wall seconds;
- ``unplug``: the arm or the platform unplugged for 2 s, then plugged back in;
- ``camera``: the left camera's stream stalled for 3 s;
- ``router``: the router killed with SIGKILL and started again on its endpoint after 1 s;
- ``kill``: the daemon (and with it its rig) killed with SIGKILL and started again on the same
  data directory.

It reports the docks done and failed (each failure with its reason); the faults, each with
whether the daemon answered and had every device up again within 60 s; the daemon's RSS, open
file descriptors and threads, sampled every 10 wall seconds, their first and last values for
each daemon life and the growth over the longest one; and the reaching samples the store holds
after each kill, which may only grow (samples lost: a sample that was in the store and is no
longer). Robot time is the rig's clock, summed over its lives. Writes ``soak.json``
(``--out``); nothing is asserted.
"""

from __future__ import annotations

import argparse
import itertools
import json
import logging
import os
import random
import shutil
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

from bench.reliability import _reaching_stamps
from harness import DaemonProcess, HarnessError, RouterProcess, free_port
from harness.daemon import process_alive
from noviced.bus import BusError, Client
from noviced.jobs import QUEUED, RUNNING, STOPPING

if TYPE_CHECKING:
    from bench.results import Experiment

log = logging.getLogger("bench.soak")

OUT = Path(__file__).parent / "out"
TIME_SCALE = 10.0
SEEDS = (3, 4, 6, 7, 10, 12)
FAULTS = ("noise", "unplug", "camera", "router", "kill")
ROBOT = "soak"


def _sample(pid: int) -> dict[str, float] | None:
    try:
        status = Path(f"/proc/{pid}/status").read_text()
        fds = len(os.listdir(f"/proc/{pid}/fd"))
    except OSError:
        return None
    fields = dict(line.split(":", 1) for line in status.splitlines() if ":" in line)
    return {"t": time.monotonic(), "rss_mb": int(fields["VmRSS"].split()[0]) / 1024.0, "fds": fds,
            "threads": int(fields["Threads"])}


class Soak:
    def __init__(self, workdir: Path, store: Path) -> None:
        self.workdir = workdir
        self.data_dir = workdir / "data"
        shutil.copytree(store, self.data_dir)
        self.endpoint = f"tcp/127.0.0.1:{free_port()}"
        self.router = RouterProcess(self.endpoint)
        self.lives: list[dict[str, Any]] = []  # one per daemon process: pid, samples, robot seconds
        self.daemon: DaemonProcess | None = None
        self.lock = threading.Lock()  # the daemon being replaced
        self._time_lock = threading.Lock()  # robot_s_before and the lives' robot seconds
        self.robot_s_before = 0.0  # robot time of the rigs of earlier lives
        self._start_daemon()

    def _start_daemon(self) -> None:
        daemon = DaemonProcess(self.workdir, robot=ROBOT, router=self.endpoint, data_dir=self.data_dir,
                               config_text=f"[sim]\ntime_scale = {TIME_SCALE}\nseed = {SEEDS[0]}\n")
        daemon.wait_ready(180)
        self.daemon = daemon
        self.lives.append({"pid": daemon.proc.pid, "samples": [], "robot_s": 0.0})

    def client(self) -> Client:
        assert self.daemon is not None
        return self.daemon.client()

    def robot_s(self) -> float:
        """Robot seconds so far: the rigs of earlier lives, and the current one's clock (a
        life that was killed counts no more, its rig's clock having joined the earlier ones)."""
        with self._time_lock:
            life = self.lives[-1]
            if not life.get("dead"):
                try:
                    assert self.daemon is not None
                    life["robot_s"] = float(self.daemon.truth()["time_s"])
                except (BusError, HarnessError, OSError, KeyError, AssertionError):
                    pass
            return self.robot_s_before + (0.0 if life.get("dead") else life["robot_s"])

    def sample(self) -> None:
        life = self.lives[-1]
        taken = _sample(life["pid"])
        if taken is not None:
            life["samples"].append(taken)

    def fault(self, kind: str, rng: random.Random) -> dict[str, Any]:
        assert self.daemon is not None
        rig = self.daemon.rig()
        started = time.monotonic()
        row: dict[str, Any] = {"fault": kind, "robot_s": self.robot_s()}
        if kind == "noise":
            for device in ("labmate", "crsplus"):
                rig.post("/fault/line", device=device, corrupt=0.01, drop=0.01)
            time.sleep(20.0)
            for device in ("labmate", "crsplus"):
                rig.post("/fault/line", device=device)
        elif kind == "unplug":
            device = rng.choice(("labmate", "crsplus"))
            row["device"] = device
            rig.post("/fault/unplug", device=device)
            time.sleep(2.0)
            rig.post("/fault/replug", device=device)
        elif kind == "camera":
            rig.post("/fault/camera/freeze", camera="left", mode="stall")
            time.sleep(3.0)
            rig.post("/fault/camera/freeze", camera="left", mode=None)
        elif kind == "router":
            self.router.kill()
            time.sleep(1.0)
            self.router = RouterProcess(self.endpoint)
        else:
            with self.lock:
                self.robot_s()
                rig_pid = int(self.daemon.status()["rig"]["pid"])
                with self._time_lock:
                    self.lives[-1]["dead"] = True
                    self.robot_s_before += self.lives[-1]["robot_s"]
                self.daemon.kill()
                self.daemon.close()
                deadline = time.monotonic() + 20.0
                while process_alive(rig_pid) and time.monotonic() < deadline:
                    time.sleep(0.1)
                row["rig_left_running"] = process_alive(rig_pid)
                stamps, problems = _reaching_stamps(self.data_dir)
                row["store_reaching_samples"] = stamps
                row["store_problems"] = problems
                self._start_daemon()
        row["survived"] = self.recovered(60.0)
        row["wall_s"] = time.monotonic() - started
        return row

    def recovered(self, timeout_s: float, idle: bool = False) -> bool:
        """Whether the daemon answers with every device up within ``timeout_s``; ``idle``:
        and no job running (a dock whose reply a router restart lost goes on in the daemon, and
        the next one would be refused, or its scene reset under it)."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            try:
                status = self.client().call("status", timeout=2.0)
                if (status.get("ok") and all(d["state"] == "up" for d in status["devices"].values())
                        and not (idle and status["job"]["state"] in (QUEUED, RUNNING, STOPPING))):
                    return True
            except BusError:
                pass
            time.sleep(0.5)
        return False

    def close(self) -> None:
        if self.daemon is not None:
            self.daemon.close()
        self.router.close()


def run(store: Path, robot_hours: float, seed: int = 0, kinds: tuple[str, ...] = FAULTS) -> dict[str, Any]:
    rng = random.Random(seed)
    docks: list[dict[str, Any]] = []
    faults: list[dict[str, Any]] = []
    target_s = robot_hours * 3600.0
    with tempfile.TemporaryDirectory(prefix="bench-soak-") as tmp:
        soak = Soak(Path(tmp), store)
        stop = threading.Event()
        begun: list[tuple[float, str]] = []  # when each fault began, and which

        def inject() -> None:
            next_at = soak.robot_s() + rng.uniform(180.0, 300.0)
            sampled = 0.0
            while not stop.wait(1.0):
                if time.monotonic() - sampled >= 10.0:
                    soak.sample()
                    sampled = time.monotonic()
                if soak.robot_s() >= next_at:
                    kind = rng.choice(kinds)
                    begun.append((time.monotonic(), kind))
                    try:
                        row = soak.fault(kind, rng)
                    except (BusError, HarnessError, OSError) as exc:
                        row = {"fault": kind, "survived": False, "error": f"{type(exc).__name__}: {exc}"}
                    faults.append(row)
                    log.info("fault: %s", row)
                    next_at = soak.robot_s() + rng.uniform(180.0, 300.0)

        injector = threading.Thread(target=inject, name="bench-soak-faults", daemon=True)
        injector.start()
        try:
            index = 0
            while soak.robot_s() < target_s:
                seed_now = SEEDS[index % len(SEEDS)]
                index += 1
                if not soak.recovered(120.0, idle=True):  # a fault or a job under way: wait, do not dock
                    continue
                row: dict[str, Any] = {"seed": seed_now, "robot_s_at_start": soak.robot_s()}
                began = time.monotonic()
                try:
                    with soak.lock:
                        client = soak.client()
                        assert soak.daemon is not None
                        soak.daemon.rig().post("/scene", seed=seed_now)
                        client.call("reset", timeout=30.0)
                    reply = client.call("dock", timeout=600.0)
                    row.update(ok=bool(reply.get("ok")), reason=(reply.get("reason") if reply.get("ok")
                                                                 else (reply.get("error") or {}).get("message")))
                except (BusError, HarnessError, OSError) as exc:
                    row.update(ok=False, reason=f"{type(exc).__name__}: {exc}")
                # The faults that began while it ran: what a failure is explained by.
                row["faults_during"] = [kind for t, kind in list(begun) if t >= began]
                docks.append(row)
                log.info("dock %d: %s", index, row)
        finally:
            stop.set()
            injector.join(120)
            soak.sample()
            robot_s_run = soak.robot_s()
            lives = soak.lives
            soak.close()
    return {"robot_hours": robot_hours, "fault_kinds": list(kinds), "robot_hours_run": robot_s_run / 3600.0,
            "time_scale": TIME_SCALE, "docks": docks, "faults": faults,
            "lives": [_life_summary(life) for life in lives], "summary": _summary(docks, faults, lives)}


def _life_summary(life: dict[str, Any]) -> dict[str, Any]:
    samples = life["samples"]
    if not samples:
        return {"pid": life["pid"], "samples": 0}
    first, last = samples[0], samples[-1]
    middle = samples[len(samples) // 2]
    return {"pid": life["pid"], "samples": len(samples), "wall_s": last["t"] - first["t"],
            **{f"{k}_first": first[k] for k in ("rss_mb", "fds", "threads")},
            # Growth that levels off is a warm-up; growth that goes on in the second half is a leak.
            **{f"{k}_middle": middle[k] for k in ("rss_mb", "fds", "threads")},
            **{f"{k}_last": last[k] for k in ("rss_mb", "fds", "threads")},
            **{f"{k}_max": max(s[k] for s in samples) for k in ("rss_mb", "fds", "threads")},
            "rss_mb_series": [[round(s["t"] - first["t"], 1), round(s["rss_mb"], 2)] for s in samples]}


def _summary(docks: list[dict[str, Any]], faults: list[dict[str, Any]], lives: list[dict[str, Any]]) -> dict[str, Any]:
    stamps = [f["store_reaching_samples"] for f in faults if "store_reaching_samples" in f]
    lost = sum(max(0, a - b) for a, b in itertools.pairwise(stamps))
    longest = max((_life_summary(life) for life in lives), key=lambda s: s.get("wall_s", 0.0))
    failures: dict[str, int] = {}
    for dock in docks:
        if not dock["ok"]:
            during = ", ".join(dock.get("faults_during") or []) or "no fault"
            key = f"{dock['reason']} (during: {during})"
            failures[key] = failures.get(key, 0) + 1
    return {"docks": len(docks), "docks_ok": sum(d["ok"] for d in docks), "failures": failures,
            "faults": len(faults), "faults_survived": sum(bool(f.get("survived")) for f in faults),
            "faults_by_kind": {k: sum(f["fault"] == k for f in faults) for k in FAULTS},
            "samples_lost": lost, "store_problems": sum(bool(f.get("store_problems")) for f in faults),
            "longest_life": longest}


def summarize(raw: dict[str, Any], out_dir: Path) -> Experiment:
    """The report's view (``bench.report``): docks, faults survived, growth, samples lost."""
    from bench.results import Experiment

    summary = raw["summary"]
    exp = Experiment("soak", f"A long day of faults: {raw['robot_hours_run']:.2f} h of robot time of docks",
                     "— (no daemon in the paper)", [])
    exp.basis = (f"no seed (one run at time scale {raw['time_scale']:g}): {summary['docks']} docks, "
                 f"{summary['faults']} faults drawn from {', '.join(raw.get('fault_kinds', FAULTS))}")
    exp.over = f"1 run: {summary['docks']} docks, {summary['faults']} faults"
    exp.add("docks completed", [summary["docks_ok"]], "docks", better="higher", headline=True,
            note=f"of {summary['docks']}")
    exp.add("faults survived (status and every device up within 60 s)", [summary["faults_survived"]], "faults",
            better="higher", headline=True, note=f"of {summary['faults']}")
    if "kill" in raw.get("fault_kinds", FAULTS):  # without kills there is nothing to lose
        exp.add("reaching samples lost across daemon kills", [summary["samples_lost"]], "samples", headline=True)
    longest = summary["longest_life"]
    for key, unit in (("rss_mb", "MB"), ("fds", "descriptors"), ("threads", "threads")):
        if f"{key}_first" in longest:
            exp.add(f"noviced {key.split('_')[0]} growth over its longest life ({longest['wall_s']:.0f} s)",
                    [longest[f"{key}_last"] - longest[f"{key}_first"]], unit, better="lower")
        if f"{key}_middle" in longest:
            exp.add(f"noviced {key.split('_')[0]} growth over the second half of that life",
                    [longest[f"{key}_last"] - longest[f"{key}_middle"]], unit, better="lower")
    for reason, count in summary["failures"].items():
        exp.notes.append(f"failed docks ({count}): {reason}")
    return exp


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--data-dir", type=Path, required=True, help="a trained store (it is copied)")
    parser.add_argument("--robot-hours", type=float, default=2.0)
    parser.add_argument("--quick", action="store_true", help="half a robot hour")
    parser.add_argument("--out", type=Path, default=OUT)
    parser.add_argument("--faults", default=",".join(FAULTS),
                        help="the faults to draw from, comma-separated (default all: " + ", ".join(FAULTS) + "); "
                             "without kill, one daemon lives the whole run, which shows its growth")
    args = parser.parse_args(argv)
    kinds = tuple(k.strip() for k in args.faults.split(",") if k.strip())
    if not kinds or set(kinds) - set(FAULTS):
        parser.error(f"--faults: choose from {', '.join(FAULTS)}")
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    result = run(args.data_dir, 0.5 if args.quick else args.robot_hours, kinds=kinds)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "soak.json").write_text(json.dumps(result, indent=2) + "\n")
    sys.stdout.write(json.dumps(result["summary"], indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
