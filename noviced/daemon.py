"""``noviced``, the long-running daemon: owns the devices, runs the control loop, publishes the
robot's state and answers commands over Zenoh (``noviced.bus``), and tells systemd how it is.

Start-up from the validated configuration (``noviced.config``): the bus first (``status``
answers while the devices are awaited), then the devices, opened by the backend registry and
retried with backoff until they answer (``noviced.devices``), then sd_notify ``READY=1``.
``--sim`` hands over to the launcher ``harness.sim`` (the rig, a configuration written for
it, this daemon on it). The control loop runs at ``loop.rate_hz`` with its period, lateness
percentiles and overruns measured; it publishes ``state/pose``, ``state/arm``,
``state/job`` and ``state/health`` from what the device supervisor last read (no serial I/O
on the loop) and sends ``WATCHDOG=1``; ``state/vision`` and the annotated
``camera/{left,right}`` frames come from their own thread (``noviced.feeds``).

Commands are the command table's (``noviced.commands``: arguments, roles, error codes): the
inline verbs answer in order on the bus's inline thread, except ``stop``, which runs on the
dispatcher as it arrives, ahead of them all (it holds both devices and stops them, pre-empting
any job and any exchange on the lines, until ``reset``, which also clears the devices'
latched faults); the
jobs run one at a time on the job runner (``noviced.jobs``), every argument checked before
anything is queued, none while a device is down; ``cancel`` ends the running one. Their
records are at ``job/<id>``. Zenoh user/password authentication with commander and observer
roles (``auth``; the rules are ``noviced.bus.access_control_rules``). SIGTERM cancels the job,
stops motion, parks the arm, saves the networks and exits 0. Under systemd:
``systemd/noviced.service``.
"""

from __future__ import annotations

import argparse
import collections
import dataclasses
import gc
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
from collections.abc import Callable, Mapping
from dataclasses import asdict
from pathlib import Path
from typing import Any

from drivers import (
    ArmCollision,
    DeviceError,
    DriverError,
    LimitViolation,
    MotionInhibited,
)
from drivers.interfaces import Arm, MobileBase, Odometry
from noviced import NovicedError, commands
from noviced import config as configuration
from noviced.bus import Bus, BusAuth, BusTls, CommandError, Handler, Replies
from noviced.devices import Devices, answered
from noviced.feeds import VisionFeed
from noviced.jobs import Job, JobRunner
from noviced.master import NETWORKS, Controller, TrainingPlan, plain
from noviced.nets import PAPER_SIZES
from noviced.robot import Robot
from noviced.skills import Result
from noviced.training import TrainingError, target_vector
from noviced.view.session import ViewSession
from noviced.vision import Vision

log = logging.getLogger(__name__)

FINGERPRINT_PREFIX = "noviced"

JOB_HISTORY = 20  # jobs kept for status and job/<id>
RESET_WAIT_S = 5.0  # a reset waits this long for the job the e-stop stopped to end
JOB_END_GRACE_S = 10.0  # at shutdown, for a cancelled job to reach its next (refused) motion

Progress = Callable[[Mapping[str, Any]], None]
Work = Callable[[dict[str, Any], Progress], Mapping[str, Any]]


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
    """What the stored networks depend on: the arm's joint limits, the cameras' size (the
    networks' image size, ``config.image_size``) and the networks' hidden-layer sizes; a
    store written under another fingerprint is refused on load. The hidden sizes appear only
    where they differ from the paper's, so a store written before they were configurable
    still loads."""
    arm, cams = cfg.devices.arm, cfg.devices.cameras
    fingerprint = f"{FINGERPRINT_PREFIX}:{asdict(arm.joint_limits_deg)}:{cams.width}x{cams.height}"
    if cfg.networks.hidden() != PAPER_SIZES.hidden():
        fingerprint += ":hidden " + " ".join(f"{name}={units}" for name, units in cfg.networks.hidden().items())
    return fingerprint


def controller_for(cfg: configuration.Config, robot: Robot) -> Controller:
    """The daemon's controller on ``robot``: its networks for the configured image size and
    hidden-layer sizes, stored in the data directory under :func:`store_fingerprint` (not
    loaded yet)."""
    return Controller(robot, configuration.data_path(cfg), fingerprint=store_fingerprint(cfg),
                      image_size=configuration.image_size(cfg), sizes=cfg.networks)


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

    def __init__(self, cfg: configuration.Config, rig_info: Mapping[str, Any] | None = None,
                 stop: threading.Event | None = None) -> None:
        self.cfg = cfg
        self.rig_info = dict(rig_info) if rig_info is not None else None  # reported by status
        self.estopped = False
        self.errors: list[str] = []
        self._cancel_lock = threading.Lock()  # the running job and its cancel holds
        self._running_job: Job | None = None
        self._cancel_holds: dict[int, str] = {}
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
            zenoh = cfg.zenoh
            tls = BusTls(certificate=zenoh.tls_certificate or None, private_key=zenoh.tls_private_key or None,
                         root_ca=zenoh.tls_root_ca or None)
            self.bus = Bus(cfg.robot, mode=zenoh.mode, listen=list(zenoh.listen) or None,
                           connect=list(zenoh.connect), auth=self._bus_auth(),
                           tls=tls if tls != BusTls() else None, allow_plain_remote=zenoh.allow_plain_remote)
        except BaseException:
            self._forget_credentials()
            raise
        self.jobs = JobRunner(on_change=self._job_changed, history=JOB_HISTORY)
        self._serve()
        # Attached from the start, so a recording holds the start-up as well as the work.
        self.view = ViewSession(cfg, self.bus, self.rig_info, verbs=[v.name for v in commands.VERBS])
        self.view.start()

    # -- start-up ---------------------------------------------------------------------------
    def _bus_auth(self) -> BusAuth | None:
        """Zenoh's user/password dictionary, written for the session's lifetime to a private
        directory (mode 0700, file 0600), and the users of each role; or, joining a router
        (``zenoh.user``), the login to it."""
        login = configuration.read_router_login(self.cfg)
        if login is not None:
            return BusAuth(user=login[0], password=login[1])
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
                       observers=tuple(c.name for c in credentials if c.role == "observer"),
                       observer_verbs=commands.observer_verbs())

    def _forget_credentials(self) -> None:
        if self._auth_dir is not None:
            shutil.rmtree(self._auth_dir, ignore_errors=True)
            self._auth_dir = None

    def start(self) -> bool:
        """Wait for every device to answer (retrying with backoff; STATUS= says what is
        awaited), load the stored networks, start supervising; False if stopped first."""
        def say(text: str) -> None:
            sd_notify(f"STATUS={text}\nWATCHDOG=1")

        if not self.devices.open(self._stop, say=say):
            return False
        cfg, devices = self.cfg, self.devices
        assert devices.base is not None and devices.arm is not None and devices.cameras is not None
        vision = Vision(cfg.vision)
        self.robot = Robot(devices.base, devices.arm, devices.cameras, vision, cfg.controller)
        controller = controller_for(cfg, self.robot)
        try:
            self.loaded = controller.load(adopt=False)
        except BaseException:
            controller.close()
            raise
        self.controller = controller
        devices.start(idle=lambda: not self.jobs.busy, period_s=1.0 / cfg.publish.pose)
        self.feed = VisionFeed(devices.cameras, self.bus, cfg.publish.vision, cfg.publish.camera,
                               cfg.publish.camera_jpeg_quality, vision=vision, guard=devices.camera_report_lock)
        self.feed.start()
        # What is imported and loaded by now lives as long as the process. Left in the
        # collector's sight, each full collection walks it, some 40 000 objects, for 23-34 ms
        # with the interpreter lock held on this 2-core host (measured), and an e-stop that
        # arrives meanwhile waits as long; frozen, a full collection walks what came after.
        gc.collect()
        gc.freeze()
        log.info("%d objects of the start-up moved out of the collector's way", gc.get_freeze_count())
        self.phase = "ready"
        return True

    # -- commands ---------------------------------------------------------------------------
    def _serve(self) -> None:
        """Serve every verb of the command table (``noviced.commands``): the inline ones on
        the dispatcher, the jobs through the job runner; and the job records."""
        inline: dict[str, Callable[[dict[str, Any]], dict[str, Any]]] = {
            "status": self._cmd_status, "config": self._cmd_config, "stop": self._cmd_stop,
            "reset": self._cmd_reset, "save": self._cmd_save, "cancel": self._cmd_cancel,
        }
        jobs: dict[str, Work] = {
            "move": self._job_move, "turn": self._job_turn, "joints": self._job_joints, "grip": self._job_grip,
            "load": self._job_load, "train": self._job_train, "dock": self._job_dock,
            "approach": self._job_approach, "center": self._job_center, "parallel": self._job_parallel,
            "reach": self._job_reach, "adjust": self._job_adjust,
        }
        declared = {v.name: v for v in commands.VERBS}
        served = {**{n: "inline" for n in inline}, **{n: "job" for n in jobs}}
        if served != {n: v.kind for n, v in declared.items()}:
            raise DaemonError(f"the daemon's verbs do not match the command table: {sorted(served)} "
                              f"against {sorted(declared)}")
        for name, handler in inline.items():
            verb = declared[name]
            # The e-stop acts whatever its payload: nothing about it may be refused.
            self.bus.serve(name, self._inline(handler), any_payload=verb.any_payload, urgent=verb.urgent,
                           check=None if verb.any_payload else self._check(name))
        for name, work in jobs.items():
            self.bus.serve(name, self._job(name, work), worker=True, check=self._check(name))
        self.bus.serve_records("job", self._job_record)

    def _check(self, name: str) -> Callable[[dict[str, Any]], dict[str, Any]]:
        """The arguments of ``name`` checked against the command table, on the bus's
        dispatcher as the query arrives (malformed ones are refused before a thread starts)."""
        return lambda args: commands.validate(name, args, self.cfg)

    @staticmethod
    def _inline(handler: Callable[[dict[str, Any]], dict[str, Any]]) -> Handler:
        return lambda args, _reply: handler(args)

    def _job(self, name: str, work: Work) -> Handler:
        """The handler of a job verb (on a bus worker; its arguments already checked on the
        dispatcher): see whether the job can run now, queue it; then either answer at once with the job's record, or,
        when the query asks to ``wait``, forward its progress and answer its outcome."""
        def handle(checked: dict, reply: Replies) -> dict[str, Any]:
            self._may_start(name, checked)
            job = self.jobs.submit(name, checked, lambda job, progress: self._run_job(job, work, progress),
                                   on_cancel=self._cancel_motion)
            if not reply.wait:
                return {"job": job.record(outcome=False), "key": f"{self.bus.prefix}/job/{job.id}"}
            for message in job.follow():  # returns once the job has ended, its outcome set
                reply(message)
            outcome = job.outcome or {}
            if not outcome.get("ok"):
                error = outcome.get("error") or {}
                raise CommandError(str(error.get("code", "internal")), str(error.get("message", "")))
            return {**outcome, "job": job.record(outcome=False)}
        return handle

    def _may_start(self, name: str, args: dict[str, Any]) -> None:
        """Refuse a job that cannot run now, before it is queued: nothing moves."""
        if self.estopped:
            raise CommandError("estopped", "the robot is e-stopped: send reset first")
        self._need_devices()
        if name in commands.NEEDS_NETWORKS and not self.loaded:
            raise CommandError("untrained", f"{name} needs trained networks: train or load first")
        controller = self.controller
        assert controller is not None
        if (name == "train" and "adjusting" in args["networks"] and "reaching" not in args["networks"]
                and not len(controller.nets.reaching.training_set)):
            raise CommandError("bad_args", "train: adjusting perturbs reaching postures: train reaching first "
                                           "(or with it)")

    def _run_job(self, job: Job, work: Work, progress: Callable[[Mapping[str, Any]], None]) -> Mapping[str, Any]:
        """One job on the runner's thread: its errors as command errors, and the devices
        stopped again after an e-stop or a cancel."""
        with self._cancel_lock:
            self._running_job = job
        try:
            if self.estopped:  # stopped while it was queued
                raise CommandError("estopped", f"{job.name} was stopped by the e-stop before it started")
            self._need_devices()
            losses = self.devices.losses
            try:
                result = work(job.args, progress)
            except Exception as exc:
                if isinstance(exc, (MotionInhibited, DeviceError)) and self.devices.losses != losses and not (
                        self.estopped or job.cancel_requested):
                    # The lost device's hold refused the job's next motion, or the other
                    # device answered the stop of its motion (the CRS's 023 MOTION HALTED).
                    raise self._lost_device_error(job) from exc
                raise self._job_error(job, exc) from exc
            if self.estopped:  # a stop ends a platform move normally: the job did not finish
                raise CommandError("estopped", f"{job.name} was stopped by the e-stop")
            if self.devices.losses != losses:  # so does the stop of a device lost during it
                raise self._lost_device_error(job)
            return result
        finally:
            with self._cancel_lock:
                self._running_job = None
                cancel_hold = self._cancel_holds.pop(job.id, None)
            if self.estopped or cancel_hold is not None:
                # A motion command the job sent just as the stop went out could still have
                # reached a device after it: stop both again now the job is over.
                self.devices.stop_all()
            if cancel_hold is not None:
                self.devices.release(cancel_hold)

    def _lost_device_error(self, job: Job) -> CommandError:
        states = self.devices.as_dict()
        lost = "; ".join(f"{name}: {states[name].get('error')}" for name in self.devices.down()) or \
            "a device that is back now"
        return CommandError("device_down", f"{job.name} was stopped: a device went down during it ({lost})")

    def _job_error(self, job: Job, exc: Exception) -> CommandError:
        # The hold refusing the job's next motion is how a stop ends it: not worth repeating.
        detail = "" if isinstance(exc, MotionInhibited) else f": {exc}"
        if self.estopped:
            return CommandError("estopped", f"{job.name} was stopped by the e-stop{detail}")
        if job.cancel_requested:
            return CommandError("cancelled", f"{job.name} was cancelled ({job.cancel_reason}){detail}")
        if isinstance(exc, CommandError):
            return exc
        if isinstance(exc, LimitViolation):
            return CommandError("out_of_range", str(exc))
        if isinstance(exc, TrainingError):
            # Where the robot stands decides what it can learn there (a table to touch, a
            # gripper the cameras see): the user's to change, not a failure of the daemon.
            return CommandError("training_failed", str(exc))
        if isinstance(exc, DeviceError) and (exc.faults or isinstance(exc, ArmCollision)):
            what = ", ".join(exc.faults) or "a collision stop"
            return CommandError("fault", f"the {exc.device} has a latched fault ({what}) that blocks motion "
                                         f"until reset ({exc.text})")
        if isinstance(exc, DriverError):
            if not answered(exc):
                self.devices.check_soon()
            return CommandError("device", str(exc))
        log.error("job %d (%s) raised", job.id, job.name, exc_info=exc)
        return CommandError("internal", f"{type(exc).__name__}: {exc}")

    def _cancel_motion(self, job: Job) -> None:
        """A cancel of the running job: every motion is refused before the wire until the job
        has ended (it ends at its next motion), and both devices stop now."""
        reason = f"cancelling job {job.id} ({job.name})"
        with self._cancel_lock:
            if self._running_job is not job:
                return  # it is ending already; its end stops nothing more
            self._cancel_holds[job.id] = reason
            self.devices.hold(reason)
        for line in self.devices.stop_all():
            log.warning("cancelling job %d: %s", job.id, line)

    def _job_record(self, name: str) -> dict[str, Any] | None:
        job = self.jobs.latest() if name == "latest" else (
            self.jobs.get(int(name)) if name.isdigit() else None)
        return None if job is None else job.record()

    def _job_changed(self, job: Job) -> None:
        """Every change of a job (state, progress): published on ``job/<id>``."""
        try:
            self.bus.publish_json(f"job/{job.id}", job.record(), declared=False)
        except Exception as exc:  # noqa: BLE001 - the bus closing under a late job
            log.debug("publishing job %d: %s", job.id, exc)

    def _need_devices(self) -> None:
        down = self.devices.down()
        if self.controller is None or down:
            states = self.devices.as_dict()
            why = "; ".join(f"{name}: {states[name].get('error')}" for name in down)
            if self.controller is None:
                raise CommandError("device_down", f"the daemon is starting: waiting for the devices ({why})")
            raise CommandError("device_down", f"not every device answers ({why}); retrying with backoff")

    @property
    def _ready_controller(self) -> Controller:
        assert self.controller is not None
        return self.controller

    @property
    def _base(self) -> MobileBase:
        assert self.devices.base is not None
        return self.devices.base

    @property
    def _arm(self) -> Arm:
        assert self.devices.arm is not None
        return self.devices.arm

    def _job_summary(self) -> dict[str, Any]:
        job = self.jobs.latest()
        return {"name": None, "state": "idle"} if job is None else job.record(outcome=False)

    def _cmd_status(self, args: dict[str, Any]) -> dict[str, Any]:
        return {"robot": self.cfg.robot, "phase": self._phase(), "estopped": self.estopped,
                "held": self.devices.held, "job": self._job_summary(),
                "jobs": [{k: r[k] for k in ("id", "name", "state", "created", "ended")}
                         for r in (j.record(outcome=False) for j in self.jobs.history())],
                "devices": self.devices.as_dict(), "networks_loaded": self.loaded,
                "loop": self.timing.as_dict(), "recording": self.view.status(), "live": self.view.live_status(),
                "gc": {"frozen_objects": gc.get_freeze_count(),
                       "full_collections": gc.get_stats()[-1]["collections"]},
                "rig": self.rig_info}

    def _phase(self) -> str:
        return "degraded" if self.phase == "ready" and self.devices.down() else self.phase

    def _cmd_config(self, args: dict[str, Any]) -> dict[str, Any]:
        return {"config": configuration.to_dict(self.cfg)}

    def _cmd_stop(self, args: dict[str, Any]) -> dict[str, Any]:
        self.estopped = True
        started = time.monotonic()
        self.devices.hold("the e-stop")  # a running job's next motion is refused before the wire
        errors = self.devices.stop_all()
        log.warning("e-stop (%.1f ms to both devices)%s", (time.monotonic() - started) * 1000,
                    f": {errors}" if errors else "")
        return {"estopped": True, "stop_s": time.monotonic() - started, "errors": errors}

    def _cmd_reset(self, args: dict[str, Any]) -> dict[str, Any]:
        current = self.jobs.current()
        # The stopped job ends at its next (refused) motion, stopping both devices once more
        # on its way out (the arm's halt takes a line exchange): give it a moment. Only the
        # other short commands wait meanwhile; the e-stop has a thread of its own.
        if self.estopped and current is not None and not current.wait(RESET_WAIT_S):
            raise CommandError("busy", f"the stopped job ({current.name}, job {current.id}) is still ending: "
                                       "reset once it has")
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

    def _cmd_save(self, args: dict[str, Any]) -> dict[str, Any]:
        if self.controller is None:
            raise CommandError("device_down", "nothing to save before the devices answer")
        self.controller.save()
        return {"saved": str(configuration.data_path(self.cfg))}

    def _cmd_cancel(self, args: dict[str, Any]) -> dict[str, Any]:
        job = self.jobs.cancel(args.get("job"))
        return {"job": job.record(outcome=False)}

    # The jobs: work(args, progress) -> result, on the job runner's thread, args checked.
    def _job_load(self, args: dict[str, Any], progress: Progress) -> dict[str, Any]:
        self.loaded = self._ready_controller.load()
        return {"loaded": self.loaded}

    def _job_move(self, args: dict[str, Any], progress: Progress) -> dict[str, Any]:
        self._base.move(args["mm"])
        return {"odometry": _odometry(self._base)}

    def _job_turn(self, args: dict[str, Any], progress: Progress) -> dict[str, Any]:
        self._base.turn(args["deg"])
        return {"odometry": _odometry(self._base)}

    def _job_joints(self, args: dict[str, Any], progress: Progress) -> dict[str, Any]:
        self._arm.move_to(args["deg"])
        return {"commanded_deg": self._arm.commanded()}

    def _job_grip(self, args: dict[str, Any], progress: Progress) -> dict[str, Any]:
        self._arm.grip(args["mm"])
        return {"gripper_mm": args["mm"]}

    def _job_train(self, args: dict[str, Any], progress: Progress) -> dict[str, Any]:
        networks = args["networks"]
        plan = TrainingPlan(reaching=args["reaching"], adjusting_perturbations=args["adjusting"],
                            turning_rotations=args["turning"])

        def report(procedure: str, done: int, wanted: int) -> None:
            progress({"procedure": procedure, "done": done, "wanted": wanted})

        reports = self._ready_controller.train_all(plan, progress=report, networks=networks)
        if set(networks) == set(NETWORKS):
            self.loaded = True
        return {"networks": sorted(networks), "reports": [vars(r) for r in reports]}

    def _job_dock(self, args: dict[str, Any], progress: Progress) -> dict[str, Any]:
        numbers = itertools.count(1)
        started = time.monotonic()
        path = _PathLength(lambda: self.devices.odometry)

        def step(record: dict[str, Any]) -> None:
            path.extend()
            # "ok" is the envelope's (every progress reply is ok): the step's outcome is step_ok.
            progress({"step": next(numbers), "operation": record["operation"], "step_ok": record["ok"],
                      "reason": record["reason"]})

        result = self._ready_controller.dock(on_step=step)
        if not result.ok:
            raise CommandError("dock_failed", result.reason)
        path.extend()
        return {"docked": True, "reason": result.reason, "navigated": result.navigated,
                "elapsed_s": time.monotonic() - started, "driven_mm": path.length_mm,
                "first_reach_error_px": result.first_reach_error_px, "final_error_px": result.final_error_px,
                "first_reach_error_mm": result.first_reach_error_mm, "final_error_mm": result.final_error_mm,
                "adjust_steps": result.adjust_steps, "reach_attempts": result.reach_attempts,
                "corrective_rotations": result.corrective_rotations, "steps": result.steps}

    # The single operations of Figure 10, each from a fresh look.
    def _operation(self, verb: str, result: Result) -> dict[str, Any]:
        if not result.ok:
            raise CommandError(f"{verb}_failed", f"{verb}: {result.reason}")
        return {"operation": verb, **plain(result.data)}

    def _job_approach(self, args: dict[str, Any], progress: Progress) -> dict[str, Any]:
        return self._operation("approach", self._ready_controller.skills.approach())

    def _job_center(self, args: dict[str, Any], progress: Progress) -> dict[str, Any]:
        return self._operation("center", self._ready_controller.skills.center())

    def _job_parallel(self, args: dict[str, Any], progress: Progress) -> dict[str, Any]:
        return self._operation("parallel", self._ready_controller.skills.parallel(max_turns=args["max_turns"]))

    def _job_reach(self, args: dict[str, Any], progress: Progress) -> dict[str, Any]:
        return self._operation("reach", self._ready_controller.skills.reach())

    def _job_adjust(self, args: dict[str, Any], progress: Progress) -> dict[str, Any]:
        controller = self._ready_controller
        target = target_vector(controller.robot.look())
        if target is None:
            raise CommandError("adjust_failed", "adjust: target not seen in both images")
        return self._operation("adjust", controller.skills.adjust(
            target, method=args["method"], threshold_mm=args["threshold_mm"], max_steps=args["max_steps"]))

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
        job = self.jobs.latest()
        return f"{job.name} (job {job.id}): {job.state}" if job is not None else "idle"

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
            return {"time": now, **self._job_summary(), "estopped": self.estopped}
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
                "recording": self.view.status(), "live": self.view.live_status(),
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
        if not self.jobs.close(JOB_END_GRACE_S):
            log.warning("the running job did not end within %g s of its cancel", JOB_END_GRACE_S)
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
        self.view.close()  # after the bus: the recording ends with the last reply
        self._forget_credentials()
        if self.controller is not None:
            self.controller.close()
        self.devices.close()


class _PathLength:
    """The platform's path length over a job: the straight lines between its positions after
    each step (a step's moves are straight or turns in place), as the device supervisor last
    read its odometry (no round trip of its own on the job's line)."""

    def __init__(self, odometry: Callable[[], Odometry | None]) -> None:
        self._odometry = odometry
        self.length_mm = 0.0
        self._last = self._read()

    def _read(self) -> tuple[float, float] | None:
        odo = self._odometry()
        return None if odo is None else (odo.x_mm, odo.y_mm)

    def extend(self) -> None:
        now = self._read()
        if now is not None and self._last is not None:
            self.length_mm += math.dist(now, self._last)
        self._last = now if now is not None else self._last


def _odometry(base: MobileBase) -> dict[str, float]:
    odo = base.odometry()
    return {"x_mm": odo.x_mm, "y_mm": odo.y_mm, "heading_deg": math.degrees(odo.heading_rad)}


def run(cfg: configuration.Config, rig_info: Mapping[str, Any] | None = None) -> int:
    """The daemon on ``cfg`` until SIGTERM or SIGINT; its exit code. ``rig_info``: what the
    simulation launcher (``harness.sim``) says about the rig the devices are on, for status."""
    stopping = threading.Event()

    def on_signal(signum: int, _frame: Any) -> None:
        log.info("signal %d: shutting down", signum)
        stopping.set()

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    daemon: Daemon | None = None
    try:
        daemon = Daemon(cfg, rig_info, stop=stopping)
        if daemon.start():
            daemon.run()
        return 0
    except (DaemonError, NovicedError, DriverError) as exc:
        log.error("noviced: %s", exc)
        return 1
    finally:
        if daemon is not None:
            daemon.shutdown()


def configured(path: Path | None, data_dir: Path | None) -> configuration.Config | None:
    """The configuration a command line names (``--config``, else the defaults) with its
    ``--data-dir``, logging set up; None, with the reasons on stderr, if the file is wrong."""
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    try:
        cfg = configuration.load(path) if path else configuration.default()
    except configuration.ConfigError as exc:
        sys.stderr.write(f"noviced: {exc}\n")
        return None
    return cfg if data_dir is None else dataclasses.replace(cfg, data_dir=str(data_dir))


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = argparse.ArgumentParser(prog="noviced", description="the NOVICE robot daemon")
    parser.add_argument("--config", type=Path, help="configuration file (TOML; see docs/configuration.md)")
    parser.add_argument("--sim", action="store_true",
                        help="on the PyBullet rig: runs the launcher harness.sim (the rig, a configuration "
                             "written for it, this daemon on it) with the other arguments")
    parser.add_argument("--scene", type=Path, help="with --sim: scene file")
    parser.add_argument("--seed", type=int, help="with --sim: scene from this seed")
    parser.add_argument("--time-scale", type=float, help="with --sim: robot seconds per wall second")
    parser.add_argument("--data-dir", type=Path, help="override data_dir")
    args = parser.parse_args(argv)
    if args.sim:
        # Another program, not an import: the daemon's process image never holds the harness.
        os.execv(sys.executable, [sys.executable, "-m", "harness.sim", *(a for a in argv if a != "--sim")])
    if args.scene or args.seed is not None or args.time_scale is not None:
        parser.error("--scene, --seed and --time-scale go with --sim")
    cfg = configured(args.config, args.data_dir)
    return 2 if cfg is None else run(cfg)


if __name__ == "__main__":
    sys.exit(main())
