"""``novice-rig``: run the emulated robot as a process.

Prints one JSON line on stdout once everything is up — the device paths
(``labmate``, ``crsplus``), the camera stream URLs (``cameras`` → ``left``,
``right``) and the control interface's address (``control``) — then runs until
SIGINT or SIGTERM, and removes every PTY, file and thread it created.
``--until-stdin-closes`` also ends it when its standard input reaches end of file: the
process that started it holds the pipe's other end, so the rig ends with that process
however it dies (SIGKILL included), instead of rendering on as an orphan.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import signal
import sys
import threading
from pathlib import Path

log = logging.getLogger(__name__)


def _import_quietly() -> None:
    """PyBullet prints its build banner on stdout at import; keep stdout for the JSON line."""
    sys.stdout.flush()
    saved = os.dup(1)
    try:
        os.dup2(2, 1)
        import pybullet  # noqa: F401
    finally:
        os.dup2(saved, 1)
        os.close(saved)


def _stop_at_end_of_stdin(stop: threading.Event) -> None:
    """Read standard input until end of file (what is written is ignored), then set ``stop``."""
    try:
        while os.read(sys.stdin.fileno(), 4096):
            pass
    except (OSError, ValueError):
        pass
    log.info("standard input closed: the process that started the rig has gone; stopping")
    stop.set()


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="novice-rig", description=__doc__.split("\n\n")[0])
    parser.add_argument("--scene", type=Path, help="scene file (TOML, see docs/simrig.md)")
    parser.add_argument("--seed", type=int, help="random scene from this seed (default: the standard scene)")
    parser.add_argument("--time-scale", type=float, default=1.0, help="robot seconds per wall second (default 1)")
    parser.add_argument("--workdir", type=Path, help="where the PTY symlinks go (default: a new temporary folder)")
    parser.add_argument("--control-port", type=int, default=0, help="control interface port on 127.0.0.1 (0: any)")
    parser.add_argument("--camera-port", type=int, default=0, help="camera server port on 127.0.0.1 (0: any)")
    parser.add_argument("--render-fps", type=float, default=10.0,
                        help="most stereo pairs rendered per wall second (each costs ~50 ms of CPU)")
    parser.add_argument("--frame-rate", type=float, default=15.0,
                        help="camera captures per robot second (default 15)")
    parser.add_argument("--capture-delay", type=float, default=0.04,
                        help="robot seconds from a frame's exposure to its delivery (default 0.04)")
    parser.add_argument("--until-stdin-closes", action="store_true",
                        help="also stop when standard input reaches end of file (the starter's pipe)")
    parser.add_argument("--log-level", default="WARNING")
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=args.log_level.upper(), stream=sys.stderr,
                        format="%(asctime)s %(name)s %(levelname)s %(message)s")
    if not args.time_scale > 0:
        print("novice-rig: --time-scale must be > 0", file=sys.stderr)
        return 2
    _import_quietly()
    from simrig.control import ControlServer
    from simrig.rig import Rig
    from simrig.scene import Scene, SceneError

    try:
        if args.scene is not None:
            scene = Scene.from_file(args.scene)
        elif args.seed is not None:
            scene = Scene.from_seed(args.seed)
        else:
            scene = Scene()
    except SceneError as exc:
        print(f"novice-rig: {exc}", file=sys.stderr)
        return 2

    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    if args.until_stdin_closes:
        threading.Thread(target=_stop_at_end_of_stdin, args=(stop,), name="novice-rig-stdin", daemon=True).start()
    rig = Rig(scene, time_scale=args.time_scale, workdir=args.workdir, max_render_fps=args.render_fps,
              camera_port=args.camera_port, frame_rate_hz=args.frame_rate, capture_delay_s=args.capture_delay)
    control = None
    try:
        control = ControlServer(rig, port=args.control_port)
        control.start()
        info = rig.info() | {"control": control.url, "pid": os.getpid()}
        sys.stdout.write(json.dumps(info) + "\n")
        sys.stdout.flush()
        while not stop.wait(0.5):
            pass
    finally:
        if control is not None:
            control.close()
        rig.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
