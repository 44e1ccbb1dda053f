"""``noviced``, the long-running daemon: owns the devices, runs the control loop, publishes the
robot's state and answers commands over Zenoh (``noviced.bus``), and tells systemd how it is.

Start-up from the validated configuration (``noviced.config``) or ``--sim`` (the PyBullet rig as
a child process): the bus first (``status`` answers while the devices are awaited), then the
devices, retried with backoff until they answer (``noviced.devices``), then sd_notify
``READY=1``. The control loop runs at ``loop.rate_hz`` with its period, lateness percentiles and
overruns measured; it publishes ``state/pose``, ``state/arm``, ``state/job`` and
``state/health`` from what the device supervisor last read (no serial I/O on the loop) and sends
``WATCHDOG=1``; ``state/vision`` and the annotated ``camera/{left,right}`` frames come from their
own thread (``noviced.feeds``). Commands: ``status``, ``config``, ``save``, ``stop`` (e-stop from
the dispatcher thread: platform stop and arm halt, pre-empting any job, held until ``reset``),
``reset`` (also clears the devices' latched faults: a bumper stop, the arm's collision stop), and the jobs ``train``, ``load``, ``dock``, the single operations ``approach``,
``center``, ``parallel``, ``reach``, ``adjust`` and the manual ``move``, ``turn``, ``joints``,
``grip`` — every argument checked before anything moves, one job at a time (another gets
``busy``), none while a device is down (``device_down``). Zenoh user/password authentication
with commander and observer roles (``auth``; the rules are ``noviced.bus.access_control_rules``).
SIGTERM stops motion, parks the arm, saves the networks and exits 0. Under systemd:
``systemd/noviced.service``.
"""

from __future__ import annotations

import argparse
import collections
import dataclasses
import itertools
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
from drivers.interfaces import Arm, MobileBase
from noviced import NovicedError
from noviced import config as configuration
from noviced.bus import Bus, BusAuth, CommandError
from noviced.devices import Devices, answered
from noviced.feeds import VisionFeed
from noviced.master import NETWORKS, Controller, TrainingPlan, plain
from noviced.robot import Robot
from noviced.skills import HEURISTIC, NETWORK, Result
from noviced.training import target_vector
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
                "recent_late_max_s": recent[-1], "recent_window_ticks": self._recent_late.maxlen or 0}


class Daemon:
    """Devices, controller, bus and the control loop, from one configuration.

    Construction brings up the bus (``status`` and ``config`` answer at once); ``start()``
    waits for the devices (retrying with backoff), loads the networks and starts the device
    supervisor and the vision feed; ``run()`` is the control loop; ``shutdown()`` stops it all.
    """

    def __init__(self, cfg: configuration.Config, rig: Any = None, stop: threading.Event | None = None) -> None:
        self.cfg = cfg
        self.rig = rig  # the --sim child process, if any (its info is reported by status)
        self.estopped = False
        self.errors: list[str] = []
        self._job_lock = threading.Lock()
        self._job: dict[str, Any] = {"name": None, "state": "idle"}
        self._stop = stop or threading.Event()
        self.timing = LoopTiming(1.0 / cfg.loop.rate_hz, window=cfg.loop.timing_window)
        self._auth_dir: Path | None = None
        self.devices = Devices(cfg)
        self.robot: Robot | None = None
        self.controller: Controller | None = None
        self.feed: VisionFeed | None = None
        self.loaded = False
        self.phase = "starting"
        try:
            self.bus = Bus(cfg.robot, mode=cfg.zenoh.mode, listen=list(cfg.zenoh.listen) or None,
                           connect=list(cfg.zenoh.connect), auth=self._bus_auth())
        except BaseException:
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

    def start(self) -> bool:
        """Wait for every device to answer (retrying with backoff; STATUS= says what is
        awaited), load the stored networks, start supervising; False if stopped first."""
        if not self.devices.open(self._stop, say=lambda text: sd_notify(f"STATUS={text}\nWATCHDOG=1")):
            return False
        cfg, devices = self.cfg, self.devices
        assert devices.base is not None and devices.arm is not None and devices.cameras is not None
        vision = Vision(configuration.vision_config(cfg))
        self.robot = Robot(devices.base, devices.arm, devices.cameras, vision, configuration.controller_config(cfg))
        controller = Controller(self.robot, configuration.data_path(cfg), fingerprint=store_fingerprint(cfg),
                                navigation=configuration.navigation_config(cfg))
        try:
            self.loaded = controller.load(adopt=False)
        except BaseException:
            controller.close()
            raise
        self.controller = controller
        devices.start(idle=lambda: not self._job_lock.locked(), period_s=1.0 / cfg.publish.pose)
        self.feed = VisionFeed(devices.cameras, self.bus, cfg.publish.vision, cfg.publish.camera,
                               cfg.publish.camera_jpeg_quality, vision=vision, guard=devices.camera_report_lock)
        self.feed.start()
        self.phase = "ready"
        return True

    # -- commands ---------------------------------------------------------------------------
    def _serve(self) -> None:
        quick: dict[str, Callable[[dict, Callable], dict]] = {
            "status": self._cmd_status, "config": self._cmd_config, "stop": self._cmd_stop,
            "reset": self._cmd_reset, "save": self._cmd_save,
        }
        jobs: dict[str, Callable[[dict, Callable], dict]] = {
            "move": self._cmd_move, "turn": self._cmd_turn, "joints": self._cmd_joints, "grip": self._cmd_grip,
            "load": self._cmd_load, "train": self._cmd_train, "dock": self._cmd_dock,
            "approach": self._cmd_approach, "center": self._cmd_center, "parallel": self._cmd_parallel,
            "reach": self._cmd_reach, "adjust": self._cmd_adjust,
        }
        for verb, handler in quick.items():
            self.bus.serve(verb, handler, any_payload=verb == "stop")
        for verb, handler in jobs.items():
            self.bus.serve(verb, self._as_job(verb, handler), worker=True)

    def _as_job(self, verb: str, handler: Callable[[dict, Callable], dict]) -> Callable[[dict, Callable], dict]:
        def run(args: dict, reply: Callable[[dict], None]) -> dict:
            if self.estopped:
                raise CommandError("estopped", "the robot is e-stopped: send reset first")
            self._need_devices()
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
                if self.estopped:
                    raise CommandError("estopped", str(exc)) from exc
                if not answered(exc):
                    self.devices.check_soon()
                raise CommandError("device", str(exc)) from exc
            except Exception as exc:
                # The bus answers "internal" and logs it; the job must not stay "running".
                self._job = {"name": verb, "state": "failed", "error": f"internal: {type(exc).__name__}: {exc}"}
                raise
            finally:
                if self.estopped:
                    # A motion command the job sent just as the stop went out could still
                    # have reached a device after it: stop both again now the job is over.
                    self.devices.stop_all()
                self._job_lock.release()
        return run

    def _need_devices(self) -> None:
        down = self.devices.down()
        if self.controller is None or down:
            states = self.devices.as_dict()
            why = "; ".join(f"{name}: {states[name].get('error')}" for name in down)
            if self.controller is None:
                raise CommandError("device_down", f"the daemon is starting: waiting for the devices ({why})")
            raise CommandError("device_down", f"not every device answers ({why}); retrying with backoff")

    def _need_networks(self, verb: str) -> Controller:
        assert self.controller is not None
        if not self.loaded:
            raise CommandError("untrained", f"{verb} needs trained networks: train or load first")
        return self.controller

    @property
    def _base(self) -> MobileBase:
        assert self.devices.base is not None
        return self.devices.base

    @property
    def _arm(self) -> Arm:
        assert self.devices.arm is not None
        return self.devices.arm

    def _cmd_status(self, args: dict, reply: Callable) -> dict:
        _no_args("status", args, set())
        return {"robot": self.cfg.robot, "phase": self._phase(), "estopped": self.estopped,
                "held": self.devices.held, "job": self._job,
                "devices": self.devices.as_dict(), "networks_loaded": self.loaded,
                "loop": self.timing.as_dict(), "rig": getattr(self.rig, "info", None)}

    def _phase(self) -> str:
        return "degraded" if self.phase == "ready" and self.devices.down() else self.phase

    def _cmd_config(self, args: dict, reply: Callable) -> dict:
        _no_args("config", args, set())
        return {"config": configuration.to_dict(self.cfg)}

    def _cmd_stop(self, args: dict, reply: Callable) -> dict:
        self.estopped = True
        started = time.monotonic()
        self.devices.hold("the e-stop")  # a running job's next motion is refused before the wire
        errors = self.devices.stop_all()
        log.warning("e-stop (%.1f ms to both devices)%s", (time.monotonic() - started) * 1000,
                    f": {errors}" if errors else "")
        return {"estopped": True, "stop_s": time.monotonic() - started, "errors": errors}

    def _cmd_reset(self, args: dict, reply: Callable) -> dict:
        _no_args("reset", args, set())
        if self.estopped and self._job_lock.locked():
            raise CommandError("busy", f"the stopped job ({self._job.get('name')}) is still ending: reset once it has")
        self.estopped = False
        self.devices.release("the e-stop")
        if self.devices.base is not None:
            try:
                self.devices.base.clear_faults()
            except DriverError as exc:
                raise CommandError("device", f"clearing the platform's faults: {exc}") from exc
        if self.devices.arm is not None:
            try:
                self.devices.arm.clear_faults()  # a collision stop (RAPL-II CLEAR)
            except DriverError as exc:
                raise CommandError("device", f"clearing the arm's faults: {exc}") from exc
        return {"estopped": False}

    def _cmd_save(self, args: dict, reply: Callable) -> dict:
        _no_args("save", args, set())
        if self.controller is None:
            raise CommandError("device_down", "nothing to save before the devices answer")
        self.controller.save()
        return {"saved": str(configuration.data_path(self.cfg))}

    def _cmd_load(self, args: dict, reply: Callable) -> dict:
        _no_args("load", args, set())
        assert self.controller is not None
        self.loaded = self.controller.load()
        return {"loaded": self.loaded}

    def _cmd_move(self, args: dict, reply: Callable) -> dict:
        mm = _number(args, "mm", -self.cfg.devices.base.max_move_mm, self.cfg.devices.base.max_move_mm)
        _no_args("move", args, {"mm"})
        self._base.move(mm)
        return {"odometry": _odometry(self._base)}

    def _cmd_turn(self, args: dict, reply: Callable) -> dict:
        deg = _number(args, "deg", -self.cfg.devices.base.max_turn_deg, self.cfg.devices.base.max_turn_deg)
        _no_args("turn", args, {"deg"})
        self._base.turn(deg)
        return {"odometry": _odometry(self._base)}

    def _cmd_joints(self, args: dict, reply: Callable) -> dict:
        _no_args("joints", args, {"deg"})
        deg = args.get("deg")
        if not (isinstance(deg, list) and len(deg) == 5 and all(_finite(v) for v in deg)):
            raise CommandError("bad_args", "joints needs deg: a list of 5 numbers (waist, shoulder, elbow, "
                                           "wrist pitch, wrist roll)")
        self._arm.move_to([float(v) for v in deg])
        return {"commanded_deg": self._arm.commanded()}

    def _cmd_grip(self, args: dict, reply: Callable) -> dict:
        lo, hi = self.cfg.devices.arm.gripper_mm
        mm = _number(args, "mm", lo, hi)
        _no_args("grip", args, {"mm"})
        self._arm.grip(mm)
        return {"gripper_mm": mm}

    def _cmd_train(self, args: dict, reply: Callable) -> dict:
        _no_args("train", args, {"networks", "reaching", "adjusting", "turning"})
        networks = args.get("networks", list(NETWORKS))
        if not (isinstance(networks, list) and networks and all(isinstance(n, str) for n in networks)):
            raise CommandError("bad_args", f"train: networks must be a list of names ({', '.join(NETWORKS)})")
        unknown = sorted(set(networks) - set(NETWORKS))
        if unknown:
            raise CommandError("bad_args", f"train: unknown network(s) {', '.join(unknown)} "
                                           f"(known: {', '.join(NETWORKS)})")
        plan = TrainingPlan(reaching=_integer(args, "reaching", 8, 500, 63),
                            adjusting_perturbations=_integer(args, "adjusting", 5, 200, 20),
                            turning_rotations=_integer(args, "turning", 4, 60, 12))
        controller = self.controller
        assert controller is not None
        if "adjusting" in networks and "reaching" not in networks and not len(controller.nets.reaching.training_set):
            raise CommandError("bad_args", "train: adjusting perturbs reaching postures: train reaching first "
                                           "(or with it)")

        def progress(procedure: str, done: int, wanted: int) -> None:
            reply({"procedure": procedure, "done": done, "wanted": wanted})

        reports = controller.train_all(plan, progress=progress, networks=networks)
        if set(networks) == set(NETWORKS):
            self.loaded = True
        return {"networks": sorted(networks), "reports": [vars(r) for r in reports]}

    def _cmd_dock(self, args: dict, reply: Callable) -> dict:
        _no_args("dock", args, set())
        numbers = itertools.count(1)

        def progress(step: dict[str, Any]) -> None:
            # "ok" is the envelope's (every progress reply is ok): the step's outcome is step_ok.
            reply({"step": next(numbers), "operation": step["operation"], "step_ok": step["ok"],
                   "reason": step["reason"]})

        result = self._need_networks("dock").dock(on_step=progress)
        if not result.ok and self.estopped:
            raise CommandError("estopped", f"the dock was stopped: {result.reason}")
        if not result.ok:
            raise CommandError("dock_failed", result.reason)
        return {"docked": True, "reason": result.reason, "navigated": result.navigated,
                "first_reach_error_px": result.first_reach_error_px, "final_error_px": result.final_error_px,
                "adjust_steps": result.adjust_steps, "reach_attempts": result.reach_attempts,
                "corrective_rotations": result.corrective_rotations, "steps": result.steps}

    # The single operations of Figure 10, each from a fresh look.
    def _operation(self, verb: str, result: Result) -> dict:
        if not result.ok:
            raise CommandError("estopped" if self.estopped else f"{verb}_failed", f"{verb}: {result.reason}")
        return {"operation": verb, **plain(result.data)}

    def _cmd_approach(self, args: dict, reply: Callable) -> dict:
        _no_args("approach", args, set())
        return self._operation("approach", self._need_networks("approach").skills.approach())

    def _cmd_center(self, args: dict, reply: Callable) -> dict:
        _no_args("center", args, set())
        return self._operation("center", self._need_networks("center").skills.center())

    def _cmd_parallel(self, args: dict, reply: Callable) -> dict:
        _no_args("parallel", args, {"max_turns"})
        max_turns = _integer(args, "max_turns", 1, 10, 3)
        return self._operation("parallel", self._need_networks("parallel").skills.parallel(max_turns=max_turns))

    def _cmd_reach(self, args: dict, reply: Callable) -> dict:
        _no_args("reach", args, set())
        return self._operation("reach", self._need_networks("reach").skills.reach())

    def _cmd_adjust(self, args: dict, reply: Callable) -> dict:
        _no_args("adjust", args, {"method", "threshold_px", "max_steps"})
        method = args.get("method", HEURISTIC)
        if method not in (HEURISTIC, NETWORK):
            raise CommandError("bad_args", f"adjust: method must be {HEURISTIC!r} or {NETWORK!r}, got {_shown(method)}")
        threshold = (_number(args, "threshold_px", 0.5, 50.0) if "threshold_px" in args
                     else self.cfg.controller.reach_threshold_px)
        max_steps = _integer(args, "max_steps", 1, 50, 12)
        controller = self._need_networks("adjust")
        target = target_vector(controller.robot.look())
        if target is None:
            raise CommandError("adjust_failed", "adjust: target not seen in both images")
        return self._operation("adjust", controller.skills.adjust(target, method=method, threshold_px=threshold,
                                                                  max_steps=max_steps))

    # -- the control loop -----------------------------------------------------------------------
    def run(self) -> None:
        """Run until ``shutdown()``; publishes state and pats the watchdog. No device I/O
        happens here (the supervisor and the vision feed have their own threads), so a slow
        line or a busy camera cannot make the loop miss its deadlines."""
        period = self.timing.period_s
        rates = self.cfg.publish
        intervals = {"pose": 1.0 / rates.pose, "arm": 1.0 / rates.arm, "job": 1.0 / rates.job,
                     "health": 1.0 / rates.health}
        sd_notify("READY=1\nSTATUS=devices answer; serving " + self.bus.prefix)
        status_text = ""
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
            text = self._status_text()
            if text != status_text:
                sd_notify(f"STATUS={text}")
                status_text = text
            next_tick += period
            delay = next_tick - time.monotonic()
            if delay < 0:
                next_tick = time.monotonic()  # skip missed ticks rather than bursting
            self._stop.wait(max(0.0, delay))

    def _status_text(self) -> str:
        down = self.devices.down()
        if down:
            return "degraded: " + ", ".join(down) + " down, retrying"
        if self.estopped:
            return "e-stopped: waiting for reset"
        if self.devices.arm is not None and self.devices.arm.known_faults():
            return "arm stopped on a collision: waiting for reset"
        job = self._job
        return f"{job['name']}: {job['state']}" if job.get("name") else "idle"

    def _state(self, topic: str) -> dict[str, Any]:
        devices = self.devices
        now = time.time()
        if topic == "pose":
            odo = devices.odometry
            if odo is None:
                return {"time": now, "error": devices.states["base"].error or "no odometry yet"}
            return {"time": now, "x_mm": odo.x_mm, "y_mm": odo.y_mm, "heading_deg": math.degrees(odo.heading_rad),
                    "age_s": now - (devices.odometry_time or now), "up": devices.states["base"].up}
        if topic == "arm":
            # Commanded: what the driver knows without a round trip. Actual: the encoders, read
            # by the supervisor between jobs (the line is the job's while one runs).
            arm = devices.arm
            return {"time": now, "commanded_deg": arm.known_posture() if arm else None,
                    "gripper_command_mm": arm.gripper_command_mm if arm else None,
                    "actual_deg": devices.arm_actual_deg,
                    "actual_age_s": None if devices.arm_actual_time is None else now - devices.arm_actual_time,
                    "up": devices.states["arm"].up, "estopped": self.estopped}
        if topic == "job":
            return {"time": now, **self._job, "estopped": self.estopped}
        status = devices.base_status
        return {"time": now, "phase": self._phase(), "loop": self.timing.as_dict(), "estopped": self.estopped,
                "held": self.devices.held, "devices": devices.as_dict(),
                "links": {"labmate": vars(devices.base.link_stats()) if devices.base else None,
                          "crsplus": vars(devices.arm.link_stats()) if devices.arm else None},
                "platform": None if status is None else {"moving": status.moving, "faults": list(status.faults),
                                                          "battery_v": status.battery_v},
                # A collision stop latched in the arm's controller (cleared by reset).
                "arm": None if devices.arm is None else {"faults": list(devices.arm.known_faults())},
                "cameras": devices.cameras.stats() if devices.cameras else None,
                "feed": dict(self.feed.published) if self.feed else None,
                "errors": self.errors[-10:]}

    def _error(self, text: str) -> None:
        log.warning("%s", text)
        self.errors.append(text)
        del self.errors[:-50]

    def shutdown(self) -> None:
        """Stop the loop; stop motion, park the arm, save the networks, close everything."""
        self._stop.set()
        sd_notify("STOPPING=1\nSTATUS=stopping: parking the arm and saving")
        for line in self.devices.stop_all():
            log.warning("stopping at shutdown: %s", line)
        if self.feed is not None:
            self.feed.close()
        if self.robot is not None:
            try:
                self.robot.park()
            except DriverError as exc:
                log.warning("parking at shutdown: %s", exc)
        if self.controller is not None:
            try:
                self.controller.save()
            except Exception as exc:  # noqa: BLE001 - still close the devices
                log.error("saving at shutdown: %s", exc)
        self.bus.close()
        self._forget_credentials()
        if self.controller is not None:
            self.controller.close()
        self.devices.close()


def _finite(value: Any) -> bool:
    if not isinstance(value, (int, float)) or isinstance(value, bool):
        return False
    try:
        return math.isfinite(value)
    except OverflowError:  # an integer beyond any float
        return False


def _shown(value: Any, limit: int = 80) -> str:
    """``repr(value)``, cut short: an error names what was wrong without echoing a megabyte."""
    text = repr(value)
    return text if len(text) <= limit else f"{text[:limit - 3]}..."


def _number(args: dict, key: str, lo: float, hi: float) -> float:
    value = args.get(key)
    if not _finite(value):
        raise CommandError("bad_args", f"{key} must be a number, got {_shown(value)}")
    if not lo <= value <= hi:
        raise CommandError("out_of_range", f"{key} {_shown(value)} is out of range {lo:g}..{hi:g}")
    return float(value)


def _integer(args: dict, key: str, lo: int, hi: int, default: int) -> int:
    value = args.get(key, default)
    if not isinstance(value, int) or isinstance(value, bool):
        raise CommandError("bad_args", f"{key} must be an integer, got {_shown(value)}")
    if not lo <= value <= hi:
        raise CommandError("out_of_range", f"{key} {_shown(value)} is out of range {lo}..{hi}")
    return value


def _no_args(verb: str, args: dict, allowed: set[str]) -> None:
    unknown = sorted(set(args) - allowed)
    if unknown:
        known = ", ".join(sorted(allowed)) or "none"
        raise CommandError("bad_args", f"{verb}: unknown argument(s) {', '.join(unknown)} (known: {known})")


def _odometry(base: MobileBase) -> dict[str, float]:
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

    def on_signal(signum: int, _frame: Any) -> None:
        log.info("signal %d: shutting down", signum)
        stopping.set()

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    daemon: Daemon | None = None
    try:
        daemon = Daemon(cfg, rig, stop=stopping)
        if daemon.start():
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
