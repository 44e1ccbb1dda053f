"""``noviced``, the long-running daemon: owns the devices, runs the control loop, publishes the
robot's state and answers commands over Zenoh (``noviced.bus``), and tells systemd how it is.

What is built so far (issue 4, first part): start-up from the validated configuration
(``noviced.config``) or ``--sim`` (the PyBullet rig as a child process); the control loop at
``loop.rate_hz`` with its period, jitter and overruns measured, publishing ``state/pose``,
``state/arm`` (commanded joints and gripper as the driver knows them), ``state/job`` and
``state/health`` at their configured rates and sending ``WATCHDOG=1``; sd_notify ``READY=1`` once the devices answer and ``STATUS=`` text; the
commands ``status``, ``config``, ``stop`` (e-stop: platform stop and arm halt from the
dispatcher thread, pre-empting any job; the robot stays stopped until ``reset``), ``reset``,
``move``, ``turn``, ``joints``, ``grip``, ``save``, ``load``, ``train`` and ``dock``, each
argument checked before anything moves; one job at a time (another gets ``busy``); SIGTERM
stops motion, parks the arm, saves the networks and exits 0.

Zenoh user/password authentication with commander and observer roles (``auth`` in the
configuration; the roles' rules are ``noviced.bus.access_control_rules``).

Under systemd: ``systemd/noviced.service``. Not yet: vision and camera frames on the bus,
the arm's encoder readings in ``state/arm``, the single operations as verbs, the degraded
state with device retries.
"""

from __future__ import annotations

import argparse
import collections
import dataclasses
import logging
import math
import os
import shutil
import signal
import socket
import sys
import tempfile
import threading
import time
from dataclasses import asdict
from pathlib import Path
from typing import Any, Callable

from drivers import DriverError, LimitViolation
from drivers.camera import StereoCamera
from drivers.crsplus import CrsPlusArm
from drivers.labmate import LabmateBase
from noviced import NovicedError
from noviced import config as configuration
from noviced.bus import Bus, BusAuth, CommandError
from noviced.master import Controller, TrainingPlan
from noviced.robot import Robot
from noviced.vision import Vision

log = logging.getLogger(__name__)

FINGERPRINT_PREFIX = "noviced"


class DaemonError(NovicedError):
    """The daemon cannot start or run (devices absent, Zenoh endpoint taken, ...)."""


def sd_notify(message: str) -> bool:
    """Send ``message`` to systemd's notify socket, if there is one (``$NOTIFY_SOCKET``)."""
    where = os.environ.get("NOTIFY_SOCKET")
    if not where:
        return False
    address = "\0" + where[1:] if where.startswith("@") else where
    try:
        with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as sock:
            # Never block the control loop on a listener that does not read.
            sock.setblocking(False)
            sock.sendto(message.encode(), address)
    except OSError as exc:
        log.debug("sd_notify %r failed: %s", message, exc)
        return False
    return True


def watchdog_interval_s(default_s: float = 1.0) -> float:
    """How often to send WATCHDOG=1: half of systemd's $WATCHDOG_USEC, else ``default_s``."""
    try:
        usec = int(os.environ.get("WATCHDOG_USEC", ""))
    except ValueError:
        return default_s
    return max(0.05, usec / 2e6) if usec > 0 else default_s


def store_fingerprint(cfg: configuration.Config) -> str:
    """What the stored networks depend on: the arm's joint limits and the cameras' size (a
    store written under another fingerprint is refused on load)."""
    arm, cams = cfg.devices.arm, cfg.devices.cameras
    return f"{FINGERPRINT_PREFIX}:{asdict(arm.joint_limits_deg)}:{cams.width}x{cams.height}"


class LoopTiming:
    """Period, jitter and overruns of a fixed-rate loop; the lateness percentiles are over
    the last ``window`` ticks, so they describe now rather than the daemon's whole life."""

    def __init__(self, period_s: float, window: int = 1000) -> None:
        self.period_s = period_s
        self.iterations = 0
        self.overruns = 0
        self.max_late_s = 0.0
        self._late_sum = 0.0
        self._last: float | None = None
        self._period_sum = 0.0
        self._recent_late: collections.deque[float] = collections.deque(maxlen=window)

    def tick(self, started: float, scheduled: float) -> None:
        late = max(0.0, started - scheduled)
        self.iterations += 1
        self._late_sum += late
        self._recent_late.append(late)
        self.max_late_s = max(self.max_late_s, late)
        if late > self.period_s:
            self.overruns += 1
        if self._last is not None:
            self._period_sum += started - self._last
        self._last = started

    def as_dict(self) -> dict[str, float]:
        n = max(1, self.iterations)
        recent = sorted(self._recent_late) or [0.0]
        return {"period_s": self.period_s, "iterations": self.iterations, "overruns": self.overruns,
                "mean_period_s": self._period_sum / max(1, self.iterations - 1),
                "mean_late_s": self._late_sum / n, "max_late_s": self.max_late_s,
                "recent_late_p50_s": recent[len(recent) // 2],
                "recent_late_p99_s": recent[min(len(recent) - 1, int(0.99 * len(recent)))],
                "recent_late_max_s": recent[-1]}


class Daemon:
    """Devices, controller, bus and the control loop, from one configuration."""

    def __init__(self, cfg: configuration.Config, rig: Any = None) -> None:
        self.cfg = cfg
        self.rig = rig  # the --sim child process, if any (its info is reported by status)
        self.estopped = False
        self.errors: list[str] = []
        self._job_lock = threading.Lock()
        self._job: dict[str, Any] = {"name": None, "state": "idle"}
        self._stop = threading.Event()
        self._loop_thread: threading.Thread | None = None
        self.timing = LoopTiming(1.0 / cfg.loop.rate_hz)
        self._opened: list[Any] = []
        self._auth_dir: Path | None = None
        try:
            self._open_devices()
            self.robot = Robot(self.base, self.arm, self.cameras, Vision(), configuration.controller_config(cfg))
            self.controller = Controller(self.robot, configuration.data_path(cfg), fingerprint=store_fingerprint(cfg),
                                         navigation=configuration.navigation_config(cfg))
            self.loaded = self.controller.load(adopt=False)
            self.bus = Bus(cfg.robot, mode=cfg.zenoh.mode, listen=list(cfg.zenoh.listen) or None,
                           connect=list(cfg.zenoh.connect), auth=self._bus_auth())
        except BaseException:
            self._close_devices()
            self._forget_credentials()
            raise
        self._serve()

    # -- start-up ---------------------------------------------------------------------------
    def _bus_auth(self) -> BusAuth | None:
        """Zenoh's user/password dictionary, written for the session's lifetime to a private
        directory (mode 0700, file 0600), and the users of each role."""
        if not self.cfg.auth.enabled:
            return None
        credentials = configuration.read_credentials(self.cfg)
        self._auth_dir = Path(tempfile.mkdtemp(prefix="noviced-auth-"))
        dictionary = self._auth_dir / "users"
        fd = os.open(dictionary, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        with os.fdopen(fd, "w") as out:
            out.writelines(f"{c.name}:{c.password}\n" for c in credentials)
        return BusAuth(dictionary_file=dictionary,
                       commanders=tuple(c.name for c in credentials if c.role == "commander"),
                       observers=tuple(c.name for c in credentials if c.role == "observer"))

    def _forget_credentials(self) -> None:
        if self._auth_dir is not None:
            shutil.rmtree(self._auth_dir, ignore_errors=True)
            self._auth_dir = None

    def _open_devices(self) -> None:
        cfg = self.cfg
        try:
            self.base = LabmateBase.open(cfg.devices.base.port, **configuration.labmate_options(cfg))
            self._opened.append(self.base)
            self.arm = CrsPlusArm.open(cfg.devices.arm.port, **configuration.crsplus_options(cfg))
            self._opened.append(self.arm)
            self.arm.set_speed(cfg.devices.arm.speed_pct)
            self.cameras = StereoCamera.open(cfg.devices.cameras.left, cfg.devices.cameras.right,
                                             **configuration.camera_options(cfg))
            self._opened.append(self.cameras)
        except DriverError as exc:
            raise DaemonError(f"a device did not answer: {exc}") from exc

    def _close_devices(self) -> None:
        for device in reversed(self._opened):
            try:
                device.close()
            except Exception as exc:  # noqa: BLE001 - closing everything matters more
                log.warning("closing %s: %s", type(device).__name__, exc)
        self._opened.clear()

    # -- commands ---------------------------------------------------------------------------
    def _serve(self) -> None:
        quick: dict[str, Callable[[dict, Callable], dict]] = {
            "status": self._cmd_status, "config": self._cmd_config, "stop": self._cmd_stop,
            "reset": self._cmd_reset, "save": self._cmd_save,
        }
        jobs: dict[str, Callable[[dict, Callable], dict]] = {
            "move": self._cmd_move, "turn": self._cmd_turn, "joints": self._cmd_joints, "grip": self._cmd_grip,
            "load": self._cmd_load, "train": self._cmd_train, "dock": self._cmd_dock,
        }
        for verb, handler in quick.items():
            self.bus.serve(verb, handler)
        for verb, handler in jobs.items():
            self.bus.serve(verb, self._as_job(verb, handler), worker=True)

    def _as_job(self, verb: str, handler: Callable[[dict, Callable], dict]) -> Callable[[dict, Callable], dict]:
        def run(args: dict, reply: Callable[[dict], None]) -> dict:
            if self.estopped:
                raise CommandError("estopped", "the robot is e-stopped: send reset first")
            if not self._job_lock.acquire(blocking=False):
                raise CommandError("busy", f"another job is running: {self._job['name']}")
            try:
                self._job = {"name": verb, "state": "running", "started": time.time()}
                result = handler(args, reply)
                if self.estopped:  # a stop ends a platform move normally: the job did not finish
                    raise CommandError("estopped", f"{verb} was stopped by the e-stop")
                self._job = {"name": verb, "state": "done", "ended": time.time()}
                return result
            except CommandError as exc:
                self._job = {"name": verb, "state": "failed", "error": str(exc)}
                raise
            except LimitViolation as exc:
                self._job = {"name": verb, "state": "refused", "error": str(exc)}
                raise CommandError("out_of_range", str(exc)) from exc
            except DriverError as exc:
                self._job = {"name": verb, "state": "failed", "error": str(exc)}
                code = "estopped" if self.estopped else "device"
                raise CommandError(code, str(exc)) from exc
            finally:
                self._job_lock.release()
        return run

    def _cmd_status(self, args: dict, reply: Callable) -> dict:
        _no_args("status", args, set())
        return {"robot": self.cfg.robot, "estopped": self.estopped, "job": self._job,
                "networks_loaded": self.loaded, "loop": self.timing.as_dict(),
                "rig": getattr(self.rig, "info", None)}

    def _cmd_config(self, args: dict, reply: Callable) -> dict:
        _no_args("config", args, set())
        return {"config": configuration.to_dict(self.cfg)}

    def _cmd_stop(self, args: dict, reply: Callable) -> dict:
        self.estopped = True
        started = time.monotonic()
        errors = []
        for name, stop in (("platform", self.base.stop), ("arm", self.arm.halt)):
            try:
                stop()
            except DriverError as exc:
                errors.append(f"{name}: {exc}")
        log.warning("e-stop (%.1f ms to both devices)%s", (time.monotonic() - started) * 1000,
                    f": {errors}" if errors else "")
        return {"estopped": True, "stop_s": time.monotonic() - started, "errors": errors}

    def _cmd_reset(self, args: dict, reply: Callable) -> dict:
        _no_args("reset", args, set())
        self.estopped = False
        try:
            self.base.clear_faults()
        except DriverError as exc:
            raise CommandError("device", f"clearing the platform's faults: {exc}") from exc
        return {"estopped": False}

    def _cmd_save(self, args: dict, reply: Callable) -> dict:
        _no_args("save", args, set())
        self.controller.save()
        return {"saved": str(configuration.data_path(self.cfg))}

    def _cmd_load(self, args: dict, reply: Callable) -> dict:
        _no_args("load", args, set())
        self.loaded = self.controller.load()
        return {"loaded": self.loaded}

    def _cmd_move(self, args: dict, reply: Callable) -> dict:
        mm = _number(args, "mm", -self.cfg.devices.base.max_move_mm, self.cfg.devices.base.max_move_mm)
        _no_args("move", args, {"mm"})
        self.base.move(mm)
        return {"odometry": _odometry(self.base)}

    def _cmd_turn(self, args: dict, reply: Callable) -> dict:
        deg = _number(args, "deg", -self.cfg.devices.base.max_turn_deg, self.cfg.devices.base.max_turn_deg)
        _no_args("turn", args, {"deg"})
        self.base.turn(deg)
        return {"odometry": _odometry(self.base)}

    def _cmd_joints(self, args: dict, reply: Callable) -> dict:
        _no_args("joints", args, {"deg"})
        deg = args.get("deg")
        if not (isinstance(deg, list) and len(deg) == 5 and all(_finite(v) for v in deg)):
            raise CommandError("bad_args", "joints needs deg: a list of 5 numbers (waist, shoulder, elbow, "
                                           "wrist pitch, wrist roll)")
        self.arm.move_to([float(v) for v in deg])
        return {"commanded_deg": self.arm.commanded()}

    def _cmd_grip(self, args: dict, reply: Callable) -> dict:
        lo, hi = self.cfg.devices.arm.gripper_mm
        mm = _number(args, "mm", lo, hi)
        _no_args("grip", args, {"mm"})
        self.arm.grip(mm)
        return {"gripper_mm": mm}

    def _cmd_train(self, args: dict, reply: Callable) -> dict:
        samples = args.get("reaching", 63)
        if not (isinstance(samples, int) and not isinstance(samples, bool) and 8 <= samples <= 500):
            raise CommandError("out_of_range", "train: reaching must be an integer 8..500")
        _no_args("train", args, {"reaching"})

        def progress(procedure: str, done: int, wanted: int) -> None:
            reply({"procedure": procedure, "done": done, "wanted": wanted})

        reports = self.controller.train_all(TrainingPlan(reaching=samples), progress=progress)
        self.loaded = True
        return {"reports": [vars(r) for r in reports]}

    def _cmd_dock(self, args: dict, reply: Callable) -> dict:
        _no_args("dock", args, set())
        result = self.controller.dock()
        if not result.ok and self.estopped:
            raise CommandError("estopped", f"the dock was stopped: {result.reason}")
        if not result.ok:
            raise CommandError("dock_failed", result.reason)
        return {"docked": True, "reason": result.reason, "navigated": result.navigated,
                "first_reach_error_px": result.first_reach_error_px, "final_error_px": result.final_error_px,
                "adjust_steps": result.adjust_steps, "reach_attempts": result.reach_attempts,
                "corrective_rotations": result.corrective_rotations, "steps": result.steps}

    # -- the control loop -----------------------------------------------------------------------
    def run(self) -> None:
        """Run until ``shutdown()``; publishes state and pats the watchdog."""
        self._loop_thread = threading.current_thread()
        period = self.timing.period_s
        rates = self.cfg.publish
        intervals = {"pose": 1.0 / rates.pose, "arm": 1.0 / rates.arm, "job": 1.0 / rates.job,
                     "health": 1.0 / rates.health}
        sd_notify("READY=1\nSTATUS=devices answer; serving " + self.bus.prefix)
        next_tick = time.monotonic()
        due = dict.fromkeys(intervals, next_tick)
        watchdog_every, watchdog_due = watchdog_interval_s(), next_tick
        while not self._stop.is_set():
            started = time.monotonic()
            self.timing.tick(started, next_tick)
            if started >= watchdog_due:
                sd_notify("WATCHDOG=1")
                watchdog_due = started + watchdog_every
            for topic, interval in intervals.items():
                if started >= due[topic]:
                    # On the rate's own grid, so a loop tick's jitter does not lower the rate.
                    due[topic] = max(due[topic] + interval, started - interval)
                    try:
                        self.bus.publish_json(f"state/{topic}", self._state(topic))
                    except Exception as exc:  # noqa: BLE001 - a failed publish must not stop the loop
                        self._error(f"publishing {topic}: {exc}")
            next_tick += period
            delay = next_tick - time.monotonic()
            if delay < 0:
                next_tick = time.monotonic()  # skip missed ticks rather than bursting
            self._stop.wait(max(0.0, delay))

    def _state(self, topic: str) -> dict[str, Any]:
        if topic == "pose":
            try:
                return {"time": time.time(), **_odometry(self.base)}
            except DriverError as exc:
                return {"time": time.time(), "error": str(exc)}
        if topic == "arm":
            # What the driver knows without a round trip: at 9600 baud a W0/W2 read takes
            # ~0.1 s of the line, too much to poll at the publishing rate.
            return {"time": time.time(), "commanded_deg": self.arm.known_posture(),
                    "gripper_command_mm": self.arm.gripper_command_mm, "estopped": self.estopped}
        if topic == "job":
            return {"time": time.time(), **self._job, "estopped": self.estopped}
        return {"time": time.time(), "loop": self.timing.as_dict(), "estopped": self.estopped,
                "links": {"labmate": vars(self.base.link_stats()), "crsplus": vars(self.arm.link_stats())},
                "errors": self.errors[-10:]}

    def _error(self, text: str) -> None:
        log.warning("%s", text)
        self.errors.append(text)
        del self.errors[:-50]

    def shutdown(self) -> None:
        """Stop the loop; stop motion, park the arm, save the networks, close everything."""
        self._stop.set()
        sd_notify("STOPPING=1\nSTATUS=stopping: parking the arm and saving")
        for what, action in (("platform stop", self.base.stop), ("arm halt", self.arm.halt)):
            try:
                action()
            except DriverError as exc:
                log.warning("%s at shutdown: %s", what, exc)
        try:
            self.robot.park()
        except DriverError as exc:
            log.warning("parking at shutdown: %s", exc)
        try:
            self.controller.save()
        except Exception as exc:  # noqa: BLE001 - still close the devices
            log.error("saving at shutdown: %s", exc)
        self.bus.close()
        self._forget_credentials()
        self.controller.close()
        self._close_devices()


def _finite(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def _number(args: dict, key: str, lo: float, hi: float) -> float:
    value = args.get(key)
    if not _finite(value):
        raise CommandError("bad_args", f"{key} must be a number, got {value!r}")
    if not lo <= value <= hi:
        raise CommandError("out_of_range", f"{key} {value} is out of range {lo:g}..{hi:g}")
    return float(value)


def _no_args(verb: str, args: dict, allowed: set[str]) -> None:
    unknown = sorted(set(args) - allowed)
    if unknown:
        known = ", ".join(sorted(allowed)) or "none"
        raise CommandError("bad_args", f"{verb}: unknown argument(s) {', '.join(unknown)} (known: {known})")


def _odometry(base: LabmateBase) -> dict[str, float]:
    odo = base.odometry()
    return {"x_mm": odo.x_mm, "y_mm": odo.y_mm, "heading_deg": math.degrees(odo.heading_rad)}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="noviced", description="the NOVICE robot daemon")
    parser.add_argument("--config", type=Path, help="configuration file (TOML; see docs/configuration.md)")
    parser.add_argument("--sim", action="store_true", help="start the PyBullet rig as a child process and use it")
    parser.add_argument("--scene", type=Path, help="with --sim: scene file")
    parser.add_argument("--seed", type=int, help="with --sim: scene from this seed")
    parser.add_argument("--time-scale", type=float, help="with --sim: robot seconds per wall second")
    parser.add_argument("--data-dir", type=Path, help="override data_dir")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    try:
        cfg = configuration.load(args.config) if args.config else configuration.default()
    except configuration.ConfigError as exc:
        sys.stderr.write(f"noviced: {exc}\n")
        return 2
    if args.data_dir is not None:
        cfg = dataclasses.replace(cfg, data_dir=str(args.data_dir))
    rig = None
    if args.sim:
        from noviced.demo import RigProcess  # a child process: this side never imports PyBullet

        rig_args = ["--time-scale", str(args.time_scale or cfg.sim.time_scale)]
        if args.scene or cfg.sim.scene:
            rig_args += ["--scene", str(args.scene or cfg.sim.scene)]
        elif args.seed is not None or cfg.sim.seed is not None:
            rig_args += ["--seed", str(args.seed if args.seed is not None else cfg.sim.seed)]
        rig = RigProcess(rig_args)
        cfg = configuration.for_rig(cfg, rig.info)
    stopping = threading.Event()
    daemon: Daemon | None = None
    try:
        daemon = Daemon(cfg, rig)

        def on_signal(signum: int, _frame: Any) -> None:
            log.info("signal %d: shutting down", signum)
            stopping.set()
            daemon._stop.set()  # noqa: SLF001 - the loop's own stop flag

        signal.signal(signal.SIGTERM, on_signal)
        signal.signal(signal.SIGINT, on_signal)
        daemon.run()
        return 0
    except (DaemonError, NovicedError, DriverError) as exc:
        log.error("noviced: %s", exc)
        return 1
    finally:
        if daemon is not None:
            daemon.shutdown()
        if rig is not None:
            rig.close()


if __name__ == "__main__":
    sys.exit(main())
