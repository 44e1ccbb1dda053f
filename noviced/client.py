"""``novice``, the command client: talks only Zenoh (``noviced.bus.Client``) to a running
``noviced``. Its subcommands, their arguments and help come from the command table
(``noviced.commands``); ``watch`` prints the live state on one line; ``replay`` puts a
recording back on the bus (as a router of its own on ``--connect``'s endpoint, or joining
one with ``--join``), ``record`` records the bus's state and frames to MCAP from any machine
that reaches it.

It speaks to people by default: ``status`` as a summary, a job's progress (a bar for
training, one line per dock operation) and a one-line outcome, an error with what this
client can do about it. ``--json`` prints the daemon's final reply as it came.

Exit codes: 0 the daemon said ok; 1 it answered with an error (its code and message are
printed); 2 bad usage; 3 no daemon answered (not running, wrong endpoint or robot name, or
this user may not use the verb) or the call timed out.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, TextIO

from tqdm import tqdm

from noviced import commands
from noviced.bus import DEFAULT_ENDPOINT, DEFAULT_ROBOT, BusError, BusTimeout, BusUnavailable, Client

NETWORKS = commands.NETWORKS


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="novice", description="command client of the NOVICE daemon (Zenoh)")
    parser.add_argument("--connect", default=DEFAULT_ENDPOINT, help=f"daemon endpoint (default {DEFAULT_ENDPOINT})")
    parser.add_argument("--robot", default=DEFAULT_ROBOT, help=f"robot name (default {DEFAULT_ROBOT})")
    parser.add_argument("--user", help="Zenoh user name (when the daemon requires authentication)")
    parser.add_argument("--password-file", type=Path, help="file holding the password (one line)")
    parser.add_argument("--tls-root-ca", type=Path, help="PEM certificate of the authority that signed a tls/ "
                                                         "router's certificate")
    parser.add_argument("--allow-plain-remote", action="store_true",
                        help="connect to a tcp/ endpoint off loopback (unencrypted; otherwise refused)")
    parser.add_argument("--json", action="store_true", help="print the daemon's final reply as JSON")
    parser.add_argument("--timeout", type=float, help="seconds to wait for the final reply")
    sub = parser.add_subparsers(dest="verb", required=True, metavar="COMMAND")
    commands.add_subcommands(sub)
    watch = sub.add_parser("watch", help="live one-line state until Ctrl-C")
    watch.add_argument("--seconds", type=float, help="stop after this long")
    replay = sub.add_parser("replay", help="republish a recording (MCAP) onto the bus, as the daemon published it")
    replay.add_argument("file", type=Path, help="the recording (.mcap)")
    replay.add_argument("--speed", type=float, default=1.0, help="times the recorded pace; 0: as fast as it goes")
    replay.add_argument("--as-robot", help="the robot name to publish under (default: the recording's)")
    replay.add_argument("--join", action="store_true",
                        help="join the router at --connect (default: be one, listening there, as a daemon is)")
    sub.add_parser("fleet", help="the robots alive on the network (liveliness), each with its phase and job")
    record = sub.add_parser("record", help="record the bus's state topics, frames and jobs to an MCAP file")
    record.add_argument("file", type=Path, help="the file to write (.mcap; .1.mcap ... after an hour)")
    record.add_argument("--seconds", type=float, help="stop after this long (default: at Ctrl-C)")
    return parser


# -- progress -------------------------------------------------------------------------------------

class _Progress:
    """A job's progress on ``out``: a bar per training procedure (tqdm), a line per dock
    operation, anything else as a short line."""

    def __init__(self, out: TextIO) -> None:
        self._out = out
        self._bar: tqdm | None = None
        self._procedure: str | None = None

    def __call__(self, message: dict[str, Any]) -> None:
        done, wanted = message.get("done"), message.get("wanted")
        if isinstance(done, int) and isinstance(wanted, int) and wanted:
            procedure = str(message.get("procedure", ""))
            if self._bar is None or procedure != self._procedure:
                self.close()
                self._bar = tqdm(total=wanted, desc=f"{procedure:<12}", file=self._out, unit="sample",
                                 dynamic_ncols=False, ncols=80, leave=True)
                self._procedure = procedure
            self._bar.total = wanted
            self._bar.n = min(done, wanted)
            self._bar.refresh()
            return
        self.close()
        if "step" in message:  # a dock's operations, one line each
            outcome = "ok" if message.get("step_ok") else f"failed: {message.get('reason', '')}"
            self._out.write(f"{message['step']:3d} {message.get('operation', '?'):<10} {outcome}\n")
        else:
            shown = {k: v for k, v in message.items() if k not in ("ok", "progress")}
            self._out.write(json.dumps(shown)[:100] + "\n")
        self._out.flush()

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None
            self._procedure = None


# -- what people read ------------------------------------------------------------------------------

def _ago(seconds: float) -> str:
    seconds = max(0.0, seconds)
    if seconds < 60:
        return f"{seconds:.0f} s"
    if seconds < 3600:
        return f"{int(seconds // 60)} min {int(seconds % 60)} s"
    return f"{int(seconds // 3600)} h {int(seconds % 3600 // 60)} min"


def _job_line(job: dict[str, Any] | None, now: float) -> str:
    if not job or not job.get("name"):
        return "none yet"
    text = f"{job['name']} (job {job.get('id', '?')}) {job.get('state', '?')}"
    if job.get("ended"):
        text += f", ended {_ago(now - job['ended'])} ago"
    elif job.get("started"):
        text += f", running for {_ago(now - job['started'])}"
    progress = job.get("progress")
    if isinstance(progress, dict):
        if "step" in progress:
            text += (f"; step {progress['step']} {progress.get('operation', '?')} "
                     f"{'ok' if progress.get('step_ok') else 'failed'}")
        elif "done" in progress:
            text += f"; {progress.get('procedure', '')} {progress['done']}/{progress.get('wanted', '?')}"
    error = job.get("error")
    if isinstance(error, dict):
        text += f"; {error.get('code')}: {error.get('message')}"
    return text


def _fleet(client: Client, as_json: bool, out: TextIO) -> int:
    """``novice fleet``: one line a robot alive on the network, from its ``status``."""
    rows = []
    for name in client.robots():
        try:
            status = client.call("status", timeout=5.0, robot=name)
        except BusError as exc:
            status = {"ok": False, "error": {"code": "unreachable", "message": str(exc)}}
        rows.append({"robot": name, **status})
    if as_json:
        out.write(json.dumps(rows) + "\n")
        return 0
    if not rows:
        out.write("no robot alive on this network\n")
        return 0
    for row in rows:
        if not row.get("ok"):
            out.write(f"{row['robot']:<16} {(row.get('error') or {}).get('message', '?')}\n")
            continue
        phase = str(row.get("phase", "?")) + (", E-STOPPED" if row.get("estopped") else "")
        job = row.get("job") or {}
        what = job.get("name") or "no job"
        out.write(f"{row['robot']:<16} {phase:<22} {what} ({job.get('state', '?')})\n")
    return 0


def format_status(status: dict[str, Any], now: float | None = None) -> str:
    """``novice status`` for people, as ``systemctl status`` reads: the phase, the hold, the
    job, the networks, each device with its state and since when, the loop's timing."""
    now = time.time() if now is None else now
    phase = str(status.get("phase", "?"))
    if status.get("estopped"):
        phase += ", E-STOPPED (`novice reset` clears it)"
    lines = [f"noviced {status.get('robot', '?')!r}: {phase}",
             f"  hold:      {status.get('held') or 'none'}",
             f"  job:       {_job_line(status.get('job'), now)}",
             f"  networks:  {'loaded' if status.get('networks_loaded') else 'not loaded (`novice train` or `load`)'}"]
    devices = status.get("devices") or {}
    for i, (name, state) in enumerate(devices.items()):
        label = "  devices:   " if i == 0 else "             "
        since = state.get("since")
        text = f"{name:<8} {state.get('state', '?')}"
        if isinstance(since, (int, float)):
            text += f" for {_ago(now - since)}"
        if state.get("state") != "up":
            text += f" ({state.get('error')}; {state.get('failures', 0)} failed attempts, " \
                    f"next in {state.get('retry_in_s', 0):.1f} s)"
        lines.append(label + text)
    loop = status.get("loop") or {}
    if loop:
        period = loop.get("period_s") or 0.0
        rate = f"{1.0 / period:.0f} Hz" if period else "?"
        lines.append(f"  loop:      {rate}, {loop.get('iterations', 0)} ticks, {loop.get('overruns', 0)} overruns;"
                     f" late p50 {1000 * loop.get('recent_late_p50_s', 0.0):.1f} ms,"
                     f" p99 {1000 * loop.get('recent_late_p99_s', 0.0):.1f} ms")
    rig = status.get("rig")
    if isinstance(rig, dict):
        lines.append(f"  rig:       pid {rig.get('pid')}, control {rig.get('control')}")
    return "\n".join(lines)


def _number(value: Any, fmt: str, unit: str) -> str:
    return f"{value:{fmt}} {unit}" if isinstance(value, (int, float)) and math.isfinite(value) else "n/a"


def outcome_line(verb: str, reply: dict[str, Any]) -> str:
    """The one line a successful command ends with (a dock: how it ended, its time, the
    distance driven, the first reach's error, the adjusting steps)."""
    job = reply.get("job") if isinstance(reply.get("job"), dict) else None
    head = f"{verb} (job {job['id']}) {job.get('state', 'done')}" if job and "id" in job else verb
    if verb == "dock":
        return (f"{head}: {reply.get('reason', 'docked')}; {_number(reply.get('elapsed_s'), '.1f', 's')} wall, "
                f"{_number((reply.get('driven_mm') or 0.0) / 1000.0, '.2f', 'm')} driven, first reach "
                f"{_number(reply.get('first_reach_error_px'), '.1f', 'px')}, "
                f"{reply.get('adjust_steps', 0)} adjusting steps, {reply.get('corrective_rotations', 0)} corrective "
                f"rotations{', navigated round the table' if reply.get('navigated') else ''}")
    if verb == "train":
        reports = ", ".join(f"{r.get('procedure')} {r.get('samples')}/{r.get('wanted')} samples in "
                            f"{r.get('motions')} motions" for r in reply.get("reports", []))
        return f"{head}: trained {', '.join(reply.get('networks', []))} ({reports})"
    if verb in ("move", "turn"):
        odo = reply.get("odometry") or {}
        return (f"{head}: odometry x {_number(odo.get('x_mm'), '.1f', 'mm')}, y {_number(odo.get('y_mm'), '.1f', 'mm')}"
                f", heading {_number(odo.get('heading_deg'), '.2f', 'deg')}")
    if verb == "joints":
        return f"{head}: commanded {' '.join(f'{v:.1f}' for v in reply.get('commanded_deg', []))} deg"
    if verb == "grip":
        return f"{head}: gripper {_number(reply.get('gripper_mm'), '.1f', 'mm')}"
    if verb == "load":
        return f"{head}: {'networks loaded' if reply.get('loaded') else 'no stored networks to load'}"
    if verb == "stop":
        return (f"e-stopped: both devices told to stop in {_number(1000 * reply.get('stop_s', math.nan), '.1f', 'ms')}"
                f"{'; ' + '; '.join(reply['errors']) if reply.get('errors') else ''} (`novice reset` clears it)")
    if verb == "reset":
        return "reset: the e-stop and the devices' latched faults are cleared"
    if verb == "save":
        return f"saved the networks to {reply.get('saved')}"
    if verb == "cancel":
        return f"cancel: {_job_line(job, time.time())}" if job else "cancel: asked"
    if verb == "config":
        return json.dumps(reply.get("config"), indent=2)
    shown = ", ".join(f"{k} {_short(v)}" for k, v in reply.items() if k not in ("ok", "job", "operation"))
    return f"{head}: {shown}" if shown else head


def _short(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:.3g}"
    text = json.dumps(value)
    return text if len(text) <= 60 else text[:57] + "..."


def error_lines(error: dict[str, Any]) -> list[str]:
    """What a failed command prints: the code and message, then what to do about it."""
    code = str(error.get("code", "error"))
    lines = [f"novice: {code}: {error.get('message', '')}"]
    hint = commands.HINTS.get(code)
    if hint:
        lines.append(f"novice: {hint}")
    return lines


# -- watch --------------------------------------------------------------------------------------

def _watch(client: Client, seconds: float | None, as_json: bool, out: TextIO) -> int:
    latest: dict[str, Any] = {}
    lock = threading.Lock()

    def keep(topic: str, value: Any) -> None:
        with lock:
            latest[topic] = value

    subscription = client.subscribe("state/*", keep)
    started = time.monotonic()
    try:
        while seconds is None or time.monotonic() - started < seconds:
            time.sleep(0.5)
            with lock:
                state = dict(latest)
            if as_json:
                out.write(json.dumps(state) + "\n")
            else:
                out.write("\r" + _one_line(state) + "   ")
            out.flush()
    except KeyboardInterrupt:
        pass
    finally:
        subscription.close()
        if not as_json:
            out.write("\n")
    return 0


# -- replay and record ----------------------------------------------------------------------------

def _replay(args: argparse.Namespace, password: str | None, out: TextIO, err: TextIO) -> int:
    from noviced.bus import Bus, BusAuth
    from noviced.view import ViewError, replay

    try:
        robot = args.as_robot or replay.robot_of(args.file) or args.robot
        auth = BusAuth(user=args.user, password=password) if args.user else None
        bus = (Bus(robot, mode="client", listen=[], connect=[args.connect], auth=auth) if args.join
               else Bus(robot, listen=[args.connect]))
    except ViewError as exc:
        err.write(f"novice: {exc}\n")
        return 2
    except BusError as exc:
        err.write(f"novice: {exc}\n")
        return 3
    stop = threading.Event()
    try:
        bus.serve("status", lambda _args, _reply: {"robot": robot, "phase": "replay", "replaying": str(args.file),
                                                  "estopped": False})
        err.write(f"novice: replaying {args.file} as robot {robot!r} on {args.connect} "
                  f"at {args.speed:g}x (Ctrl-C stops)\n")
        counts = replay.republish(args.file, bus.publish_bytes, speed=args.speed, stop=stop)
    except KeyboardInterrupt:
        stop.set()
        counts = {}
    except ViewError as exc:
        err.write(f"novice: {exc}\n")
        return 2
    finally:
        bus.close()
    out.write((json.dumps({"ok": True, "published": counts}) if args.json
               else "published " + ", ".join(f"{n} {key}" for key, n in sorted(counts.items()))) + "\n")
    return 0


def _record(client: Client, path: Path, seconds: float | None, err: TextIO) -> int:
    """What the bus carries of one robot (state topics, camera frames, job records), recorded
    on the same channels as the daemon's own recording, the annotations and transforms made
    here from the state topics. The commands are queries, not publications: only the
    daemon's recording has them."""
    from noviced.bus.server import Publication
    from noviced.bus.session import JSON
    from noviced.view import ViewError
    from noviced.view.channels import ViewChannels
    from noviced.view.recorder import Recorder

    channels = ViewChannels()
    name = path.name.removesuffix(".mcap")
    recorder = Recorder(channels, path.parent, name=name, robot=client.robot)
    try:
        recorder.start()
    except ViewError as exc:
        err.write(f"novice: {exc}\n")
        return 2

    def keep(topic: str, value: Any) -> None:
        if isinstance(value, bytes):
            channels.publication(Publication(topic, value, "image/jpeg"))
        else:
            channels.publication(Publication(topic, json.dumps(value).encode(), JSON, value))

    subscriptions = [client.subscribe(topic, keep, capacity=64) for topic in ("state/*", "camera/*", "job/*")]
    err.write(f"novice: recording robot {client.robot!r} to {recorder.files[0]} (Ctrl-C stops)\n")
    started = time.monotonic()
    try:
        while seconds is None or time.monotonic() - started < seconds:
            time.sleep(0.2)
            if recorder.error:
                err.write(f"novice: {recorder.error}\n")
                return 1
    except KeyboardInterrupt:
        pass
    finally:
        for subscription in subscriptions:
            subscription.close()
        recorder.close()
    return 0


def _one_line(state: dict[str, Any]) -> str:
    """The live state in one line: pose, arm, what the cameras see, job, phase, loop."""
    pose, arm, job = state.get("state/pose", {}), state.get("state/arm", {}), state.get("state/job", {})
    health, vision = state.get("state/health", {}), state.get("state/vision", {})
    nan = float("nan")
    joints = arm.get("actual_deg") or arm.get("commanded_deg") or []
    seen = "".join(f" {side[0].upper()}:{'T' if (vision.get(side) or {}).get('target') else '-'}"
                   f"{'G' if (vision.get(side) or {}).get('gripper') else '-'}"
                   f"{'E' if (vision.get(side) or {}).get('edge_y') is not None else '-'}"
                   for side in ("left", "right"))
    phase = "E-STOP" if job.get("estopped") else health.get("phase", "?")
    return (f"pose x {pose.get('x_mm', nan):8.1f} y {pose.get('y_mm', nan):8.1f} h {pose.get('heading_deg', nan):7.2f}"
            f" | arm {' '.join(f'{v:6.1f}' for v in joints[:3]) or '-'} | see{seen}"
            f" | job {job.get('name') or '-'} {job.get('state', '?')} | {phase}"
            f" | loop overruns {health.get('loop', {}).get('overruns', '?')}")


def main(argv: list[str] | None = None, out: TextIO = sys.stdout, err: TextIO = sys.stderr) -> int:
    try:
        args = _parser().parse_args(argv)
    except SystemExit as exc:
        return int(exc.code or 0) and 2
    password = None
    if args.password_file is not None:
        try:
            password = args.password_file.read_text().rstrip("\n")
        except OSError as exc:
            err.write(f"novice: cannot read the password file: {exc}\n")
            return 2
    if args.verb == "replay":
        return _replay(args, password, out, err)
    progress: _Progress | None = None
    try:
        with Client(args.robot, connect=args.connect, user=args.user, password=password,
                    tls_root_ca=str(args.tls_root_ca) if args.tls_root_ca else None,
                    allow_plain_remote=args.allow_plain_remote) as client:
            if args.verb == "watch":
                return _watch(client, args.seconds, args.json, out)
            if args.verb == "fleet":
                return _fleet(client, args.json, out)
            if args.verb == "record":
                return _record(client, args.file, args.seconds, err)
            timeout = args.timeout or commands.verb(args.verb).timeout_s
            progress = None if args.json else _Progress(err)
            on_progress: Callable[[dict], None] | None = progress
            reply = client.call(args.verb, commands.arguments_from(args), timeout=timeout, on_progress=on_progress)
    except (BusUnavailable, BusTimeout) as exc:
        err.write(f"novice: {exc}\n")
        return 3
    except BusError as exc:
        err.write(f"novice: {exc}\n")
        return 3
    finally:
        if progress is not None:
            progress.close()
    if args.json:
        out.write(json.dumps(reply) + "\n")
    elif reply.get("ok"):
        out.write((format_status(reply) if args.verb == "status" else outcome_line(args.verb, reply)) + "\n")
    if not reply.get("ok"):
        error = reply.get("error") or {}
        err.write("".join(line + "\n" for line in error_lines(error)))
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
