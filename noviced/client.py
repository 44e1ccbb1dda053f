"""``novice``, the command client: talks only Zenoh (``noviced.bus.Client``) to a running
``noviced``. Every subcommand is one daemon verb; ``watch`` prints the live state on one line.

Exit codes: 0 the daemon said ok; 1 it answered with an error (its code and message are
printed); 2 bad usage; 3 no daemon answered (not running, wrong endpoint or robot name, or
this user may not use the verb) or the call timed out.
"""

from __future__ import annotations

import argparse
import json
import sys
import threading
import time
from pathlib import Path
from typing import Any, TextIO

from noviced.bus import DEFAULT_ENDPOINT, DEFAULT_ROBOT, BusError, BusTimeout, BusUnavailable, Client

# Jobs that take minutes of robot time: a long default timeout (seconds of wall time).
LONG_VERBS = {"train": 3600.0, "dock": 1800.0}
# The daemon's networks (noviced.master.NETWORKS; not imported: the client needs only Zenoh).
NETWORKS = ("approaching", "centering", "paralleling", "reaching", "adjusting")


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="novice", description="command client of the NOVICE daemon (Zenoh)")
    parser.add_argument("--connect", default=DEFAULT_ENDPOINT, help=f"daemon endpoint (default {DEFAULT_ENDPOINT})")
    parser.add_argument("--robot", default=DEFAULT_ROBOT, help=f"robot name (default {DEFAULT_ROBOT})")
    parser.add_argument("--user", help="Zenoh user name (when the daemon requires authentication)")
    parser.add_argument("--password-file", type=Path, help="file holding the password (one line)")
    parser.add_argument("--json", action="store_true", help="print the daemon's replies as JSON")
    parser.add_argument("--timeout", type=float, help="seconds to wait for the final reply")
    sub = parser.add_subparsers(dest="verb", required=True, metavar="COMMAND")
    for verb, text in (("status", "the daemon's state"), ("stop", "e-stop: platform and arm stop now"),
                       ("reset", "clear the e-stop"), ("save", "store the networks"),
                       ("load", "load the stored networks"), ("config", "the running configuration"),
                       ("dock", "the whole task: dock at the table and grasp the target")):
        sub.add_parser(verb, help=text)
    watch = sub.add_parser("watch", help="live one-line state until Ctrl-C")
    watch.add_argument("--seconds", type=float, help="stop after this long")
    train = sub.add_parser("train", help="train networks from the robot's own motions (default: all five)")
    train.add_argument("--networks", nargs="+", choices=NETWORKS, metavar="NET",
                       help=f"which networks ({', '.join(NETWORKS)}; centering and paralleling train together)")
    train.add_argument("--reaching", type=int, default=63, help="reaching samples (paper: 8, 22, 63, 143)")
    train.add_argument("--adjusting", type=int, default=20, help="adjusting perturbations")
    train.add_argument("--turning", type=int, default=12, help="turning rotations (centering and paralleling)")
    for verb, text in (("approach", "one step towards the table, if the approaching network allows it"),
                       ("center", "turn the platform to centre the target in both images"),
                       ("reach", "put the gripper where the reaching network places the target")):
        sub.add_parser(verb, help=text)
    sub.add_parser("parallel", help="turn the platform square to the table edge").add_argument(
        "--max-turns", type=int, default=3, help="corrective turns at most")
    adjust = sub.add_parser("adjust", help="correct the gripper towards the target until within the threshold")
    adjust.add_argument("--method", choices=("heuristic", "network"), default="heuristic")
    adjust.add_argument("--threshold-px", type=float, help="reaching error to stop at (default: the daemon's)")
    adjust.add_argument("--max-steps", type=int, default=12)
    sub.add_parser("move", help="drive straight").add_argument("mm", type=float, help="distance, mm (- backwards)")
    sub.add_parser("turn", help="turn in place").add_argument("deg", type=float, help="angle, degrees (+ left)")
    joints = sub.add_parser("joints", help="move the arm to five joint angles")
    joints.add_argument("deg", type=float, nargs=5, metavar="DEG",
                        help="waist shoulder elbow wrist-pitch wrist-roll, degrees")
    sub.add_parser("grip", help="set the gripper opening").add_argument("mm", type=float, help="opening, mm")
    return parser


def _arguments(args: argparse.Namespace) -> dict[str, Any]:
    if args.verb in ("move", "grip"):
        return {"mm": args.mm}
    if args.verb == "turn":
        return {"deg": args.deg}
    if args.verb == "joints":
        return {"deg": list(args.deg)}
    if args.verb == "train":
        chosen = {"reaching": args.reaching, "adjusting": args.adjusting, "turning": args.turning}
        return chosen | ({"networks": args.networks} if args.networks else {})
    if args.verb == "parallel":
        return {"max_turns": args.max_turns}
    if args.verb == "adjust":
        chosen = {"method": args.method, "max_steps": args.max_steps}
        return chosen | ({"threshold_px": args.threshold_px} if args.threshold_px is not None else {})
    return {}


def _progress(out: TextIO) -> Any:
    def show(message: dict) -> None:
        done, wanted = message.get("done"), message.get("wanted")
        what = message.get("procedure", "")
        if isinstance(done, int) and isinstance(wanted, int) and wanted:
            filled = int(20 * done / wanted)
            out.write(f"\r{what:<12} [{'#' * filled}{'.' * (20 - filled)}] {done}/{wanted}")
        elif "step" in message:  # a dock's operations, one line each
            outcome = "ok" if message.get("step_ok") else f"failed: {message.get('reason', '')}"
            out.write(f"\r{message['step']:3d} {message.get('operation', '?'):<10} {outcome}\n")
        else:
            out.write(f"\r{json.dumps(message)[:100]}")
        out.flush()
    return show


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


def _one_line(state: dict[str, Any]) -> str:
    """The live state in one line: pose, arm, what the cameras see, job, phase, loop."""
    pose, arm, job = state.get("state/pose", {}), state.get("state/arm", {}), state.get("state/job", {})
    health, vision = state.get("state/health", {}), state.get("state/vision", {})
    nan = float("nan")
    joints = arm.get("actual_deg") or arm.get("commanded_deg") or []
    seen = "".join(f" {side[0].upper()}:{'T' if (vision.get(side) or {}).get('target') else '-'}"
                   f"{'G' if (vision.get(side) or {}).get('gripper') else '-'}"
                   f"{'E' if (vision.get(side) or {}).get('edge_y') is not None else '-'}" for side in ("left", "right"))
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
    try:
        with Client(args.robot, connect=args.connect, user=args.user, password=password) as client:
            if args.verb == "watch":
                return _watch(client, args.seconds, args.json, out)
            timeout = args.timeout or LONG_VERBS.get(args.verb, 30.0)
            on_progress = None if args.json else _progress(err)
            reply = client.call(args.verb, _arguments(args), timeout=timeout, on_progress=on_progress)
    except (BusUnavailable, BusTimeout) as exc:
        err.write(f"novice: {exc}\n")
        return 3
    except BusError as exc:
        err.write(f"novice: {exc}\n")
        return 3
    if on_progress is not None and args.verb in LONG_VERBS:
        err.write("\n")
    if args.json:
        out.write(json.dumps(reply) + "\n")
    elif reply.get("ok"):
        shown = {k: v for k, v in reply.items() if k != "ok"}
        out.write("ok" + (" " + json.dumps(shown) if shown else "") + "\n")
    if not reply.get("ok"):
        error = reply.get("error") or {}
        err.write(f"novice: {error.get('code', 'error')}: {error.get('message', '')}\n")
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
