"""``make run``: the main job on the embedded PyBullet rig, through the daemon and its bus.

It starts ``noviced --sim`` (which starts the rig as its own child process and opens the
Labmate, the CRS Plus and both cameras through the real drivers), then, as the ``novice``
client does, over Zenoh on loopback: asks for the status, trains all five networks from
nothing by watching the robot's own motions unless the data directory holds them, and
docks — navigating round the table when the target is out of reach from the near side —
grasping and raising the target. Meanwhile it follows the rig's ground truth (the HTTP
control interface, never seen by the controller) for the plot. Then it stops the daemon
with SIGTERM (it parks the arm and saves) and writes the camera images before and after,
the path (``path.png``: truth beside odometry) and ``summary.json`` to the output folder.
The daemon records the whole session to ``session.mcap`` there and serves the live view on
ws://127.0.0.1:8765 (another free port if that one is taken) while it runs.
"""

from __future__ import annotations

import argparse
import contextlib
import itertools
import json
import logging
import math
import socket
import sys
import threading
import time
from pathlib import Path
from typing import Any

import cv2

from drivers import DriverError, registry
from drivers.interfaces import StereoPair
from harness.daemon import DaemonProcess, free_port
from harness.errors import HarnessError
from harness.rig import RigClient
from noviced import NovicedError

log = logging.getLogger(__name__)

RECORDING_NAME = "session"
LIVE_PORT = 8765  # Foxglove's default WebSocket port


def _port_free(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        try:
            sock.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True

def run_job(out: Path, data_dir: Path, seed: int, time_scale: float) -> dict[str, Any]:
    """Start ``noviced --sim``, train (unless its data directory holds networks), dock and
    grasp through the ``novice`` client's bus, shut the daemon down; returns the summary
    written to ``out/summary.json``."""
    out.mkdir(parents=True, exist_ok=True)
    for old in out.glob(f"{RECORDING_NAME}*.mcap"):
        old.unlink()  # this run's recording is run-output/session.mcap, not a next free name
    live_port = LIVE_PORT if _port_free(LIVE_PORT) else free_port()
    daemon = DaemonProcess(out, robot="novice", args=("--sim",), data_dir=data_dir.resolve(), log_to_terminal=True,
                           config_text=(f"[sim]\nseed = {int(seed)}\ntime_scale = {float(time_scale)}\n"
                                        f'[record]\nenabled = true\ndirectory = "{out.resolve()}"\n'
                                        f'name = "{RECORDING_NAME}"\n[live]\nenabled = true\nport = {live_port}\n'))
    summary: dict[str, Any] = {"config": str(daemon.config), "recording": str(out.resolve() / f"{RECORDING_NAME}.mcap"),
                               "live_view": f"ws://127.0.0.1:{live_port}"}
    try:
        daemon.wait_ready(120.0)
        client = daemon.client()
        status = client.call("status")
        log.info("live view: open Foxglove, connect to %s (Foxglove WebSocket), import the layout "
                 "docs/foxglove-layout.json", (status.get("live") or {}).get("url"))
        info = status["rig"]
        summary["rig"] = info
        control = RigClient(info["control"])
        cameras = registry.open_cameras({"interface": "videocapture", "left": info["cameras"]["left"],
                                         "right": info["cameras"]["right"]})
        with contextlib.closing(cameras):
            _save_pair(cameras, out, "start")
            started, robot_started = time.monotonic(), control.truth()["time_s"]
            if status["networks_loaded"]:
                summary["training"] = {"loaded_from": str(data_dir)}
                log.info("networks loaded from %s (delete it to train from nothing)", data_dir)
            else:
                log.info("novice train: all five networks from nothing (a few minutes)")
                trained = client.call("train", timeout=3600, check=True,
                                      on_progress=lambda m: _progress(m["procedure"], m["done"], m["wanted"]))
                summary["training"] = {"reports": trained["reports"], "wall_s": time.monotonic() - started,
                                       "robot_s": control.truth()["time_s"] - robot_started}
            path: list[dict[str, float]] = []
            stop = threading.Event()
            follower = threading.Thread(target=follow_truth, args=(control, path, stop), name="path-follower",
                                        daemon=True)
            docked, robot_docked = time.monotonic(), control.truth()["time_s"]
            follower.start()
            try:
                log.info("novice dock")
                reply = client.call("dock", timeout=1800)
            finally:
                stop.set()
                follower.join()
            truth = control.truth()
            error = reply.get("error") or {}
            summary["dock"] = {"ok": bool(reply.get("ok")), "reason": reply.get("reason") or error.get("message"),
                               "navigated": reply.get("navigated"),
                               "first_reach_error_px": reply.get("first_reach_error_px"),
                               "adjust_steps": reply.get("adjust_steps"), "steps": reply.get("steps"),
                               "held_and_lifted": bool(truth["target"]["held_and_lifted"]),
                               "wall_s": time.monotonic() - docked, "robot_s": truth["time_s"] - robot_docked,
                               "distance_mm": path_length_mm(path)}
            summary["path"] = path
            summary["scene"] = control.get("/scene")
            _save_pair(cameras, out, "end")
        summary["health"] = client.call("status").get("loop")
    finally:
        summary["daemon_exit"] = daemon.stop(20.0)
        daemon.close()
    plot_path(summary.get("path", []), summary.get("scene"), out / "path.png")
    (out / "summary.json").write_text(json.dumps(summary, indent=2, default=str))
    return summary


def follow_truth(control: RigClient, path: list[dict[str, float]], stop: threading.Event) -> None:
    while not stop.wait(0.25):
        try:
            truth = control.truth()
        except OSError:
            continue
        pose, odo = truth["platform"]["pose"], truth["platform"]["odometry"]
        path.append({"t": truth["time_s"], "x": pose["x_mm"], "y": pose["y_mm"],
                     "heading": pose["heading_deg"], "odo_x": odo["x_mm"], "odo_y": odo["y_mm"]})


def _progress(procedure: str, done: int, wanted: int) -> None:
    if done == wanted or done % 10 == 0:
        log.info("training %s: %d of %d samples", procedure, done, wanted)


def _save_pair(cameras: StereoPair, out: Path, name: str) -> None:
    pair = cameras.grab(after=time.monotonic())
    for side, frame in (("left", pair.left), ("right", pair.right)):
        cv2.imwrite(str(out / f"{name}-{side}.png"), frame.image)


def path_length_mm(path: list[dict[str, float]]) -> float:
    return float(sum(math.dist((a["x"], a["y"]), (b["x"], b["y"])) for a, b in itertools.pairwise(path)))


def plot_path(path: list[dict[str, float]], scene: dict[str, Any] | None, where: Path) -> None:
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        log.warning("matplotlib is not installed: no path plot")
        return
    fig, ax = plt.subplots(figsize=(6.5, 6.5))
    if scene:
        table, target = scene["table"], scene["target"]
        yaw = math.radians(table["yaw_deg"])
        c, s = math.cos(yaw), math.sin(yaw)
        hu, hv = table["depth_mm"] / 2, table["length_mm"] / 2
        corners = [(-hu, -hv), (hu, -hv), (hu, hv), (-hu, hv), (-hu, -hv)]
        ax.plot([table["x_mm"] + u * c - v * s for u, v in corners],
                [table["y_mm"] + u * s + v * c for u, v in corners], "k-", label="table")
        ax.plot(target["x_mm"], target["y_mm"], "ro", label="target")
    if path:
        ax.plot([p["x"] for p in path], [p["y"] for p in path], "b-", label="path (rig truth)")
        ax.plot([p["odo_x"] for p in path], [p["odo_y"] for p in path], "c--", lw=0.8, label="odometry")
        ax.plot(path[0]["x"], path[0]["y"], "bs")
    ax.set_aspect("equal")
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")
    ax.legend(loc="best", fontsize=8)
    ax.set_title("NOVICE docking path")
    fig.savefig(where, dpi=100, bbox_inches="tight")
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m harness.demo", description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, default=Path("run-output"))
    parser.add_argument("--seed", type=int, default=8,
                        help="scene seed (default 8: the target is deep near a side edge, so the robot "
                             "navigates round the table)")
    parser.add_argument("--data-dir", type=Path, help="where the networks are stored (default: OUT/data)")
    parser.add_argument("--time-scale", type=float, default=10.0, help="robot seconds per wall second")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s")
    for noisy in ("drivers", "noviced.nets", "noviced.trainer", "noviced.store"):
        logging.getLogger(noisy).setLevel(logging.WARNING)
    data_dir = args.data_dir or args.out / "data"
    try:
        summary = run_job(args.out, data_dir, args.seed, args.time_scale)
    except (DriverError, HarnessError, NovicedError) as exc:
        log.error("the job failed: %s", exc)
        return 1
    out = args.out.resolve()
    dock = summary["dock"]
    sys.stdout.write(
        f"NOVICE: {'grasped and raised the target' if dock['ok'] else 'did not grasp: ' + str(dock['reason'])}"
        f" (rig truth: {'held' if dock['held_and_lifted'] else 'not held'}); "
        f"{'navigated round the table, ' if dock['navigated'] else ''}"
        f"{dock['robot_s']:.0f} s of robot time, {dock['distance_mm'] / 1000:.1f} m driven, "
        f"{dock['wall_s']:.0f} s wall; first reach {dock['first_reach_error_px'] or float('nan'):.1f} px, "
        f"{dock['adjust_steps']} adjusting steps; the daemon exited with {summary['daemon_exit']}.\n"
        f"  path:    {out}/path.png\n"
        f"  images:  {out}/start-left.png {out}/end-left.png (and -right)\n"
        f"  summary: {out}/summary.json\n"
        f"  recording: {summary['recording']}: open it in Foxglove (Open local file, layout "
        f"docs/foxglove-layout.json), or put it back on the bus with `novice replay {summary['recording']}` "
        f"and watch it with `novice watch`\n"
    )
    return 0 if dock["ok"] else 1


if __name__ == "__main__":
    sys.exit(main())
