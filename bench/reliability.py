"""Reliability bench (issue 6): whole jobs on noisy serial lines, the daemon killed with
SIGKILL at random moments, and bad input thrown at the parsers, counted into the report's
reliability table.

Run ``python -m bench.reliability [--quick] [--out DIR] [--data-dir STORE] [--rates R,R,...]
[--noise-only] [--kinds independent,bursts] [--job-wall-s S]``.

1. Line noise. One rig and the real drivers, the networks trained by ``bench.common``; for
   each rate r (0.1 %, 1 %, 2 %, 5 %), both directions, both lines, and two kinds of damage,
   *independent* (each byte corrupted with probability r, or dropped with probability r) and
   *bursts* (a burst of 2 to 6 bytes, each flipped, dropped or delivered twice, begins at r / 2
   of bytes: about as many bytes damaged, 2r, but bunched), whole dock-and-grasp jobs
   (``Controller.dock``) from seeded scenes. The
   drivers' retry budgets follow the line's measured quality, so a dock on a bad line is slow
   rather than stopped: one still running after ``--job-wall-s`` (default 900 s of wall) is
   ended by holding and halting both devices, and counted as not completed. Counted: jobs
   completed (target held and lifted), the drivers' retransmits, timeouts, CRC and echo
   errors, and **wrong motions**: every motion the emulators carried out (their
   ``motion_log``) is matched in order against the motions the drivers were asked for; one
   the controller never asked for (a duplicate platform move, a damaged number, an arm target
   nobody commanded) is wrong. Re-running the arm's last target after a damaged line is not
   (the arm is already there). After every job, failed or not: whether either device still
   moves once the job has returned.
2. kill -9. ``noviced`` (the real daemon, no ``--sim``) against a rig this process runs, on a
   data directory with trained networks. Each cycle starts the daemon, waits for it to be
   ready, gives it a job (reaching training, a dock, or a series of saves, in turn), kills it
   with SIGKILL at a random moment and reads the data directory as the next start will: the
   saved state must load with every checksum verifying, and the sample journal must replay
   with no problem. Samples: every reaching-training sample the daemon acknowledged (a
   progress reply, sent after the sample is journaled) must be in the store; samples lost =
   acknowledged but missing. The robot: both devices must be still once the next daemon is
   ready (it stops them when it opens them). Commands with bad payloads are thrown at each
   daemon between jobs (below).
3. Bad input: random bytes through the Labmate frame decoder, random text through the
   RAPL-II reply parsers, random edits of the example configuration through the config
   loader, and junk command payloads to the live daemon; counted: tried, refused with the
   package's own error (or an error reply), anything else (must be 0).

Output ``DIR/reliability.json``; ``summarize`` makes the report's table.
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
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from bench.common import FINGERPRINT, copy_of, ensure_trained, take_collisions
from harness import DaemonProcess, device_config
from noviced.bus import Client

if TYPE_CHECKING:
    from bench.results import Experiment

log = logging.getLogger(__name__)

KEY = "reliability"
TIME_SCALE = 10.0
RATES = (0.001, 0.01, 0.02, 0.05)
# A dock on a noisy line is slower, not stopped (the drivers' budgets follow the line's
# quality); past this much wall time the bench holds and halts both devices, and the job
# fails at its next motion ("wall limit").
JOB_WALL_S = 900.0
NOISE_SEEDS = (1, 5, 3, 6, 8)  # near-side scenes (bench.task): no navigation, ~10 s of wall each
FULL_JOBS, QUICK_JOBS = 5, 1
FULL_KILLS, QUICK_KILLS = 50, 6
ACTIONS = ("train", "dock", "save")
ROBOT = "reliability"
MM_TOL, DEG_TOL = 0.11, 0.011  # the Labmate codec's 0.1 mm / 0.01 deg steps
ARM_TOL = 0.006  # RAPL-II's 0.01 deg arguments
KINDS = ("independent", "bursts")
BURST_BYTES = 6  # a burst damages 2..6 bytes, 4 on average: begun at rate / 2, 2 x rate of bytes


# --- line noise on whole jobs --------------------------------------------------------------------


class MotionRecorder:
    """The motions the drivers were asked for (after their limit checks), by wrapping the
    public motion methods of one robot's base and arm."""

    def __init__(self, robot: Any) -> None:
        self.platform: list[tuple[Any, ...]] = []
        self.arm: list[tuple[float, ...]] = []
        base, arm = robot.base, robot.arm
        self._wrap(base, "move", lambda mm, *a, **k: ("move", float(mm)), self.platform)
        self._wrap(base, "turn", lambda deg, *a, **k: ("turn", float(deg)), self.platform)
        self._wrap(base, "set_velocity", lambda lin, ang: ("velocity", float(lin), float(ang)), self.platform)
        self._wrap(arm, "move_to", lambda joints: tuple(float(j) for j in joints), self.arm)
        self._wrap(arm, "move_by", lambda deltas: tuple(c + float(d) for c, d in zip(self._arm_now(arm), deltas)),
                   self.arm)

        def joint_target(joint: int, delta: float) -> tuple[float, ...]:
            target = list(self._arm_now(arm))
            target[joint - 1] += float(delta)
            return tuple(target)

        self._wrap(arm, "move_joint", joint_target, self.arm)

    @staticmethod
    def _arm_now(arm: Any) -> list[float]:
        return list(arm.known_posture() or arm.commanded())

    @staticmethod
    def _wrap(device: Any, name: str, describe: Callable[..., tuple[Any, ...]], into: list[tuple[Any, ...]]) -> None:
        from drivers import LimitViolation, MotionInhibited

        method = getattr(device, name)

        def recorded(*args: Any, **kwargs: Any) -> Any:
            entry = describe(*args, **kwargs)
            into.append(entry)
            try:
                return method(*args, **kwargs)
            except (LimitViolation, MotionInhibited):
                into.remove(entry)  # refused before the wire: never asked of the device
                raise

        setattr(device, name, recorded)


def _same(a: tuple[Any, ...], b: tuple[Any, ...], tol: float) -> bool:
    return len(a) == len(b) and all(x == y if isinstance(x, str) else abs(float(x) - float(y)) <= tol
                                    for x, y in zip(a, b))


def wrong_motions(asked: list[tuple[Any, ...]], done: list[tuple[Any, ...]], tol: float,
                  repeat_ok: bool) -> int:
    """Motions in ``done`` (what the device carried out, in order) that do not match the next
    of ``asked`` (what the host asked for, in order; some may never have arrived). With
    ``repeat_ok`` a repeat of the last matched target is no motion at all (an arm already there)."""
    wrong, i, last = 0, 0, None
    for motion in done:
        if repeat_ok and last is not None and _same(motion, last, tol):
            continue
        j = next((k for k in range(i, len(asked)) if _same(motion, asked[k], tol)), None)
        if j is None:
            wrong += 1
            continue
        i, last = j + 1, motion
    return wrong


def _stats_delta(before: Any, after: Any) -> dict[str, int]:
    keys = ("frames_sent", "retransmits", "crc_errors", "timeouts", "echo_errors", "duplicates")
    return {k: int(getattr(after, k) - getattr(before, k)) for k in keys}


def _wait_still(rig: Any, seconds: float) -> bool:
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        truth = rig.truth()
        if not truth["platform"]["moving"] and not truth["arm"]["moving"]:
            return True
        time.sleep(0.1)
    return False


def noise_jobs(store: Path, rates: tuple[float, ...], jobs: int, wall_s: float = JOB_WALL_S,
               kinds: tuple[str, ...] = KINDS,
               on_row: Callable[[list[dict[str, Any]]], None] | None = None) -> list[dict[str, Any]]:
    """Dock ``jobs`` scenes at each rate and kind of line damage; ``on_row`` is given the rows so
    far after each dock, so that a run cut short keeps what it measured."""
    from noviced.master import Controller
    from noviced.robot import open_robot
    from simrig.rig import Rig
    from simrig.scene import Scene

    rows: list[dict[str, Any]] = []
    data_dir = copy_of(store)
    with Rig(Scene.from_seed(NOISE_SEEDS[0]), time_scale=TIME_SCALE) as rig:
        with open_robot(rig.info(), speed_pct=100) as robot:
            recorder = MotionRecorder(robot)
            with Controller(robot, data_dir, fingerprint=FINGERPRINT, seed=0) as controller:
                if not controller.load():
                    raise RuntimeError(f"{data_dir}: no networks to load")
                for rate in rates:
                    for kind in kinds:
                        for job in range(jobs):
                            rows.append(_noisy_dock(rig, robot, controller, recorder, rate,
                                                    NOISE_SEEDS[job % len(NOISE_SEEDS)], wall_s, kind))
                            r = rows[-1]
                            log.info("noise %.1f %% %s, seed %d: %s, %d wrong motions, retransmits %s, %.0f s",
                                     rate * 100, kind, r["seed"],
                                     "grasped" if r["completed"] else f"failed ({r['reason']})",
                                     r["wrong_motions"], r["retransmits"], r["wall_s"])
                            if on_row is not None:
                                on_row(rows)
    return rows


def line_faults(rate: float, kind: str) -> dict[str, Any]:
    """``Rig.set_line_faults`` arguments for noise level ``rate`` of ``kind`` (see the module doc)."""
    if kind == "independent":
        return {"corrupt": rate, "drop": rate}
    if kind == "bursts":
        return {"burst": rate / 2, "burst_bytes": BURST_BYTES}
    raise ValueError(f"noise kind {kind!r}: one of {', '.join(KINDS)}")


def _noisy_dock(rig: Any, robot: Any, controller: Any, recorder: MotionRecorder, rate: float,
                seed: int, wall_s: float = JOB_WALL_S, kind: str = "independent") -> dict[str, Any]:
    from drivers import DriverError
    from simrig.scene import Scene

    for device in ("labmate", "crsplus"):
        rig.set_line_faults(device, corrupt=0.0, drop=0.0)
    rig.reset_scene(Scene.from_seed(seed))
    robot.base.clear_faults()
    robot.arm.clear_faults()  # a collision stop latched after the last job, acknowledged as an operator would
    controller.robot.park()
    take_collisions(rig)  # parking is the bench's, not the job's
    emulators = rig.emulators
    platform_done = len(emulators["labmate"].motion_log)
    arm_done = len(emulators["crsplus"].motion_log)
    recorder.platform.clear()
    recorder.arm.clear()
    base_before, arm_before = robot.base.link_stats(), robot.arm.link_stats()
    crc_before = emulators["labmate"].crc_errors
    injected_before = {name: dict(vars(link.faults)) for name, link in rig.links.items()}
    for device in ("labmate", "crsplus"):
        rig.set_line_faults(device, direction="both", **line_faults(rate, kind))
    started = time.monotonic()
    reason, ok = "", False
    limit = threading.Timer(wall_s, _wall_limit, args=(robot,))
    limit.start()
    try:
        result = controller.dock()
        ok, reason = bool(result.ok), result.reason
    except DriverError as exc:
        reason = f"{type(exc).__name__}: {exc}"
    finally:
        limit.cancel()
        limited = limit.finished.is_set() and robot.arm.inhibited == WALL_LIMIT
        for device in (robot.base, robot.arm):
            device.release()
    if limited:
        reason = f"wall limit ({wall_s:.0f} s): {reason}"
    wall = time.monotonic() - started
    for device in ("labmate", "crsplus"):
        rig.set_line_faults(device)
    still = _wait_still(rig, 5.0)
    collisions = take_collisions(rig)
    held = bool(rig.truth()["target"]["held_and_lifted"])
    base_delta = _stats_delta(base_before, robot.base.link_stats())
    arm_delta = _stats_delta(arm_before, robot.arm.link_stats())
    injected = {name: {k: v - injected_before[name].get(k, 0) for k, v in vars(link.faults).items()}
                for name, link in rig.links.items()}
    platform_log = list(emulators["labmate"].motion_log)[platform_done:]
    arm_log = list(emulators["crsplus"].motion_log)[arm_done:]
    wrong_platform = sum(wrong_motions([m for m in recorder.platform if m[0] == motion],
                                       [m for m in platform_log if m[0] == motion],
                                       MM_TOL if motion != "turn" else DEG_TOL, repeat_ok=False)
                         for motion in ("move", "turn", "velocity"))
    wrong_arm = wrong_motions(recorder.arm, arm_log, ARM_TOL, repeat_ok=True)
    return {"rate": rate, "kind": kind, "seed": seed, "completed": ok and held, "ok": ok, "held": held,
            "reason": reason,
            "wall_s": wall, "wall_limited": limited, "still_after_job": still, "collisions": collisions,
            "platform_motions": {"asked": len(recorder.platform), "done": len(platform_log)},
            "arm_motions": {"asked": len(recorder.arm), "done": len(arm_log)},
            "wrong_motions": wrong_platform + wrong_arm, "wrong_platform": wrong_platform, "wrong_arm": wrong_arm,
            "retransmits": base_delta["retransmits"] + arm_delta["retransmits"],
            "corruptions_detected": base_delta["crc_errors"] + arm_delta["crc_errors"] + arm_delta["echo_errors"]
            + emulators["labmate"].crc_errors - crc_before,
            "timeouts": base_delta["timeouts"] + arm_delta["timeouts"],
            "links": {"labmate": base_delta, "crsplus": arm_delta}, "injected": injected}


WALL_LIMIT = "the bench's wall limit"


def _wall_limit(robot: Any) -> None:
    """End a dock that ran out of wall time: its next motion is refused, and a line being
    typed or a move running is halted."""
    from drivers import DriverError

    log.warning("noise: the dock ran out of wall time; holding and halting both devices")
    for device in (robot.base, robot.arm):
        device.inhibit(WALL_LIMIT)
    for stop in (robot.base.stop, robot.arm.halt):
        try:
            stop()
        except DriverError as exc:
            log.warning("noise: stopping at the wall limit: %s", exc)


# --- kill -9 -------------------------------------------------------------------------------------


def killed_daemon(info: dict[str, Any], data_dir: Path, workdir: Path) -> DaemonProcess:
    """``noviced`` on a running rig's devices and ``data_dir``, as a process to be killed."""
    return DaemonProcess(workdir, robot=ROBOT, data_dir=data_dir, args=(), config_text=device_config(info))


def _ready(daemon: DaemonProcess, timeout_s: float) -> Client:
    daemon.wait_ready(timeout_s)
    return daemon.client()


def _kill(daemon: DaemonProcess) -> None:
    daemon.kill()
    daemon.close()


def _reaching_stamps(data_dir: Path) -> tuple[int, list[str]]:
    """What the next start will load: (reaching samples ever added, problems)."""
    from noviced.store import NoStoredState, Store, StoreError

    store = Store(data_dir, FINGERPRINT)
    try:
        nets = store.load()
    except NoStoredState:
        return 0, ["no stored state"]
    except StoreError as exc:
        return 0, [f"store: {exc}"]
    replay = store.journal.replay(list(nets.values()))
    store.journal.close()
    return nets["reaching"].training_set.next_stamp - 1, list(replay.problems)


def _junk_payloads(client: Any, rng: random.Random, count: int) -> dict[str, int]:
    """Bad payloads and arguments to motion verbs of a live daemon; each must be refused."""
    from noviced.bus import BusError

    junk = [b"\xff\xfe", b"{", b"[1, 2]", b'"move"', b'{"mm": "far"}', b'{"mm": NaN}', b'{"mm": 1e999}',
            b'{"mm": 99999999}', b'{"deg": [1, 2]}', b'{"mm": 10, "extra": 1}', b"[" * 10000]
    tried = refused = other = 0
    for _ in range(count):
        verb = rng.choice(("move", "turn", "joints", "grip", "adjust", "train"))
        raw = rng.choice(junk) if rng.random() < 0.7 else bytes(rng.randrange(256) for _ in range(rng.randrange(1, 40)))
        tried += 1
        try:
            reply = client.call(verb, timeout=5.0, raw=raw)
        except BusError:
            other += 1
            continue
        if reply.get("ok") is False and reply.get("error", {}).get("code") in ("bad_payload", "bad_args",
                                                                               "out_of_range"):
            refused += 1
        else:
            other += 1
    return {"tried": tried, "refused": refused, "other": other}


def kill_cycles(store: Path, kills: int, seed: int = 0) -> list[dict[str, Any]]:
    from simrig.rig import Rig
    from simrig.scene import Scene

    rng = random.Random(seed)
    rows: list[dict[str, Any]] = []
    data_dir = copy_of(store)
    with tempfile.TemporaryDirectory(prefix="bench-reliability-") as tmp, \
            Rig(Scene.from_seed(1), time_scale=TIME_SCALE) as rig:
        info = rig.info()
        stamps, _ = _reaching_stamps(data_dir)
        for cycle in range(kills):
            action = ACTIONS[cycle % len(ACTIONS)]
            daemon = killed_daemon(info, data_dir, Path(tmp))
            row: dict[str, Any] = {"cycle": cycle, "action": action}
            job: threading.Thread | None = None
            acked: list[int] = []
            try:
                started = time.monotonic()
                client = _ready(daemon, 120.0)
                row["ready_s"] = time.monotonic() - started
                truth = rig.truth()
                row["still_at_ready"] = not truth["platform"]["moving"] and not truth["arm"]["moving"]
                row["bad_commands"] = _junk_payloads(client, rng, 6)
                rig.reset_scene(Scene.from_seed(1))
                job = threading.Thread(target=_job, args=(client, action, acked), name=f"reliability-{action}",
                                       daemon=True)
                job.start()
                # Training: late enough, often, for acknowledged samples to be at stake.
                time.sleep(rng.uniform(2.0, 12.0) if action == "train" else rng.uniform(0.5, 6.0))
                row["job_running_at_kill"] = job.is_alive()
            except Exception as exc:  # noqa: BLE001 - a cycle that failed is a measurement
                row["error"] = f"{type(exc).__name__}: {exc}"
            finally:
                _kill(daemon)
                if job is not None:
                    job.join(30.0)  # its call ends once the daemon is gone and the client closed
            found, problems = _reaching_stamps(data_dir)
            row.update(problems=problems, reaching_samples_acked=max(acked, default=0),
                       reaching_samples_found=found - stamps)
            row["samples_lost"] = max(0, row["reaching_samples_acked"] - row["reaching_samples_found"])
            stamps = found
            rows.append(row)
            log.info("kill %d/%d during %s: ready in %.1f s, still %s, %d acked / %d stored samples, problems %s",
                     cycle + 1, kills, action, row.get("ready_s", float("nan")), row.get("still_at_ready"),
                     row["reaching_samples_acked"], row["reaching_samples_found"], problems or "none")
        # One more start: the robot still and the store loaded after the last kill.
        daemon = killed_daemon(info, data_dir, Path(tmp))
        try:
            _ready(daemon, 120.0)
            truth = rig.truth()
            rows.append({"cycle": kills, "action": "final start", "problems": [],
                         "still_at_ready": not truth["platform"]["moving"] and not truth["arm"]["moving"]})
        finally:
            _kill(daemon)
    return rows


def _job(client: Any, action: str, acked: list[int]) -> None:
    """Runs until the daemon dies under it."""
    from noviced.bus import BusError

    def progress(message: dict[str, Any]) -> None:
        if message.get("procedure") == "reaching":
            acked.append(int(message.get("done", 0)))

    try:
        if action == "train":
            client.call("train", {"networks": ["reaching"], "reaching": 30}, timeout=600.0, on_progress=progress)
        elif action == "dock":
            client.call("dock", {}, timeout=600.0)
        else:
            while True:
                client.call("save", {}, timeout=30.0)
    except BusError:
        pass


# --- bad input to the parsers --------------------------------------------------------------------


def bad_inputs(count: int, seed: int = 0) -> dict[str, dict[str, int]]:
    """Random input through each parser; ``refused`` = the package's own error (or, for the
    decoder, nothing decoded), ``other`` = anything else escaped (must be 0)."""
    from drivers import DriverError
    from drivers.crsplus import rapl
    from drivers.labmate import codec
    from noviced import config as configuration

    rng = random.Random(seed)
    out: dict[str, dict[str, int]] = {}

    def tally(name: str, attempt: Callable[[], bool], errors: tuple[type[BaseException], ...]) -> None:
        row = out.setdefault(name, {"tried": 0, "refused": 0, "accepted": 0, "other": 0})
        row["tried"] += 1
        try:
            row["accepted" if attempt() else "refused"] += 1
        except errors:
            row["refused"] += 1
        except Exception:  # noqa: BLE001 - counted: this is what must never happen
            row["other"] += 1

    decoder = codec.FrameDecoder()
    for _ in range(count):
        junk = bytes(rng.randrange(256) for _ in range(rng.randrange(1, 64)))
        tally("Labmate frame decoder (random bytes)", lambda: bool(decoder.feed(junk)), (DriverError,))  # noqa: B023 - called at once, within this iteration
    parsers = (rapl.parse_error_line, rapl.parse_pulses_row, rapl.parse_joints_row, rapl.parse_world_row,
               rapl.parse_status, rapl.parse_speed)
    alphabet = "0123456789 .-+ABCDEFGHIJKLMNOPQRSTUVWXYZ>:\r\n\t"
    for _ in range(count):
        parser = rng.choice(parsers)
        text = "".join(rng.choice(alphabet) for _ in range(rng.randrange(0, 60)))
        tally("RAPL-II reply parsers (random text)", lambda: parser(text) is not None, (DriverError,))  # noqa: B023 - called at once, within this iteration
    example = (Path(__file__).resolve().parent.parent / "systemd" / "noviced.example.toml").read_text()
    lines = example.splitlines()
    with tempfile.TemporaryDirectory(prefix="bench-config-") as tmp:
        path = Path(tmp) / "noviced.toml"
        for _ in range(max(1, count // 10)):
            edited = list(lines)
            for _ in range(rng.randrange(1, 4)):
                i = rng.randrange(len(edited))
                line = edited[i]
                if line and rng.random() < 0.5:
                    j = rng.randrange(len(line))
                    edited[i] = line[:j] + rng.choice("=[]\"'#x9-.") + line[j + 1:]
                else:
                    edited[i] = rng.choice(["rate_hz = -1", "port = 7", "[nonsense]", "mode = \"peer", "x = 1",
                                            "listen = [\"tcp/0.0.0.0:7447\"]", ""])
            path.write_text("\n".join(edited))
            tally("configuration loader (edited example)", lambda: configuration.load(path) is not None,
                  (configuration.ConfigError,))
    return out


# --- the whole run -------------------------------------------------------------------------------


def run(quick: bool, store: Path, rates: tuple[float, ...] = RATES, noise_only: bool = False,
        job_wall_s: float = JOB_WALL_S, kinds: tuple[str, ...] = KINDS,
        partial: Path | None = None) -> dict[str, Any]:
    """The whole bench; with ``partial``, the noise rows so far are written there after each dock."""
    started = time.monotonic()
    ensure_trained(store)
    jobs, kills = (QUICK_JOBS, QUICK_KILLS) if quick else (FULL_JOBS, FULL_KILLS)
    raw: dict[str, Any] = {"bench": KEY, "schema": 1, "quick": quick, "seeds": [0], "rates": list(rates),
                           "kinds": list(kinds), "time_scale": TIME_SCALE, "job_wall_s": job_wall_s}
    log.info("line noise: %d dock job(s) at each of %s, %s", jobs, ", ".join(f"{r:.1%}" for r in rates),
             " and ".join(kinds))

    def keep(rows: list[dict[str, Any]]) -> None:
        if partial is not None:
            partial.write_text(json.dumps({**raw, "noise": rows, "partial": True}, indent=2, default=str))

    raw["noise"] = noise_jobs(store, rates, jobs, job_wall_s, kinds, keep)
    if not noise_only:
        log.info("kill -9: %d cycles", kills)
        raw["kills"] = kill_cycles(store, kills)
        raw["bad_inputs"] = bad_inputs(2000 if quick else 10000)
    raw["wall_s"] = time.monotonic() - started
    return raw


def summarize(raw: dict[str, Any], out_dir: Path) -> Experiment:
    """The report's reliability table."""
    from bench.results import Experiment, collisions_with, seeds_text

    exp = Experiment(KEY, "Reliability: line noise on whole jobs, kill -9, bad input", "- (issue 6)", raw["seeds"])
    kills = [r for r in raw.get("kills", []) if r["action"] != "final start"]
    scenes = sorted({int(r["seed"]) for r in raw["noise"]})
    kinds = raw.get("kinds", ["independent"])
    per_rate = sorted({sum(1 for r in raw["noise"] if r["rate"] == rate and r.get("kind", "independent") == kind)
                       for rate in raw["rates"] for kind in kinds})
    exp.basis = (f"{seeds_text(raw['seeds'])}: {' or '.join(map(str, per_rate))} dock jobs per noise level and kind "
                 f"(scenes {', '.join(map(str, scenes))}), {len(kills)} kill -9 cycles, and the bad inputs each row "
                 "says; each figure a count over them, so no spread")
    exp.over = f"{seeds_text(raw['seeds'])}"
    exp.notes.extend(raw.get("notes", []))  # where the parts of a composed file come from
    for rate, kind in ((rate, kind) for rate in raw["rates"] for kind in kinds):
        rows = [r for r in raw["noise"] if r["rate"] == rate and r.get("kind", "independent") == kind]
        name = (f"line noise {rate:.1%} corrupt + {rate:.1%} drop, both lines" if kind == "independent" else
                f"line noise {rate:.1%} in bursts (2-{BURST_BYTES} bytes, begun at {rate / 2:.2%} of bytes), "
                "both lines")
        exp.add(f"{name}: dock jobs run", [len(rows)], "jobs")
        exp.add(f"{name}: jobs completed (target held)", [sum(r["completed"] for r in rows)], "jobs")
        exp.add(f"{name}: wrong motions", [sum(r["wrong_motions"] for r in rows)], "motions",
                headline=rate == max(raw["rates"]), over=f"{seeds_text(raw['seeds'])}: {len(rows)} dock jobs")
        limit_s = raw.get("job_wall_s", JOB_WALL_S)
        exp.add(f"{name}: wall time per dock, median", [statistics.median(r["wall_s"] for r in rows)] if rows else [],
                "s", note=f"time scale {raw['time_scale']:g}; a dock is ended after {limit_s:g} s")
        exp.add(f"{name}: retransmits", [sum(r["retransmits"] for r in rows)], "frames or lines")
        exp.add(f"{name}: corruptions detected (CRC, echo)", [sum(r["corruptions_detected"] for r in rows)], "count")
        exp.add(f"{name}: a device still moving after its job ended", [sum(not r["still_after_job"] for r in rows)],
                "jobs")
        if any("collisions" in r for r in rows):
            exp.add(f"{name}: arm collisions with the table or the platform (rig truth)",
                    [sum(collisions_with(r.get("collisions")) for r in rows)], "collisions")
        for r in rows:
            if not r["completed"]:
                exp.notes.append(f"noise {rate:.1%} {kind}, scene {r['seed']}: not completed: "
                                 f"{r['reason'] or 'not held'}")
    if "kills" not in raw:  # a --noise-only run
        return exp
    starts = [r for r in raw["kills"] if "still_at_ready" in r]
    exp.add("kill -9 of the daemon: restarts", [len(kills)], "kills", note=", ".join(
        f"{a}: {sum(r['action'] == a for r in kills)}" for a in ACTIONS))
    killed = f"{seeds_text(raw['seeds'])}: {len(kills)} kills"
    exp.add("kill -9: restarts whose store or journal did not load cleanly", [sum(bool(r["problems"]) for r in kills)],
            "restarts", headline=True, over=killed)
    exp.add("kill -9: acknowledged training samples lost", [sum(r.get("samples_lost", 0) for r in kills)], "samples",
            headline=True, note=f"{sum(r.get('reaching_samples_acked', 0) for r in kills)} acknowledged", over=killed)
    exp.add("kill -9: a device moving once the next daemon was ready", [sum(not r["still_at_ready"] for r in starts)],
            "starts")
    errors = [r["error"] for r in kills if r.get("error")]
    if errors:
        exp.notes.append(f"{len(errors)} cycle(s) did not get as far as their job: {errors[0]}")
    commands = [r["bad_commands"] for r in kills if "bad_commands" in r]
    exp.add("bad command payloads to the live daemon: tried", [sum(c["tried"] for c in commands)], "commands")
    exp.add("bad command payloads: not refused with an error reply", [sum(c["other"] for c in commands)], "commands")
    for parser, row in raw["bad_inputs"].items():
        exp.add(f"{parser}: tried", [row["tried"]], "inputs",
                note=f"{row['refused']} refused, {row['accepted']} parsed as valid")
        exp.add(f"{parser}: anything but the package's own error", [row["other"]], "inputs")
    return exp


def _rates(text: str) -> tuple[float, ...]:
    try:
        rates = tuple(float(part) for part in text.split(","))
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"{text!r}: comma-separated fractions, such as 0.01,0.05") from exc
    if not rates or any(not 0.0 <= r < 0.5 for r in rates):
        raise argparse.ArgumentTypeError(f"{text!r}: each rate in [0, 0.5)")
    return rates


def _kinds(text: str) -> tuple[str, ...]:
    kinds = tuple(part.strip() for part in text.split(","))
    if not kinds or any(k not in KINDS for k in kinds):
        raise argparse.ArgumentTypeError(f"{text!r}: comma-separated, each one of {', '.join(KINDS)}")
    return kinds


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.reliability", description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true",
                        help=f"{QUICK_JOBS} dock per noise rate, {QUICK_KILLS} kills (full: {FULL_JOBS}, {FULL_KILLS})")
    parser.add_argument("--out", type=Path, default=Path("bench/out"))
    parser.add_argument("--data-dir", type=Path, help="the shared trained store (default OUT/store)")
    parser.add_argument("--rates", type=_rates, default=RATES,
                        help="line noise levels, comma-separated fractions (default "
                             f"{','.join(map(str, RATES))}): each corrupts and drops that share of bytes")
    parser.add_argument("--noise-only", action="store_true", help="only the line-noise docks (no kill -9, no bad "
                                                                  "input): the report needs the whole run")
    parser.add_argument("--kinds", type=_kinds, default=KINDS,
                        help=f"kinds of damage, comma-separated (default {','.join(KINDS)})")
    parser.add_argument("--job-wall-s", type=float, default=JOB_WALL_S,
                        help=f"a noisy dock is ended after this much wall time (default {JOB_WALL_S:g})")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(message)s")
    args.out.mkdir(parents=True, exist_ok=True)
    where = args.out / f"{KEY}.json"
    raw = run(args.quick, args.data_dir or args.out / "store", args.rates, args.noise_only, args.job_wall_s,
              args.kinds, partial=args.out / f"{KEY}.partial.json")
    where.write_text(json.dumps(raw, indent=2, default=str))
    experiment = summarize(raw, args.out)
    for figure in experiment.figures:
        sys.stdout.write(f"{figure.name}: {figure.value:g} {figure.unit}\n" if figure.value is not None
                         else f"{figure.name}: - ({figure.note})\n")
    sys.stdout.write(f"written: {where}\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
