"""``make run``: the main job on the embedded PyBullet rig, through the real drivers.

It starts ``novice-rig`` as a child process (this side never imports PyBullet), opens
the Labmate, the CRS Plus and both cameras on the paths the rig prints, and then does
what the robot is for: it loads the networks from the data directory, or trains all of
them from nothing by watching its own motions; docks at the table — navigating round it
when the target is out of reach from the near side — and grasps and raises the target.
It writes the camera images before and after, the path it drove (``path.png``, from
the rig's ground truth beside the robot's odometry) and ``summary.json`` to the output
folder, and prints a summary. The long-running daemon (``noviced --sim``) will take over
this job.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import select
import signal
import subprocess
import sys
import threading
import time
import urllib.request
from pathlib import Path
from typing import Any

import cv2

from drivers import DriverError
from drivers.camera import StereoCamera
from drivers.crsplus import CrsPlusArm
from drivers.labmate import LabmateBase

log = logging.getLogger(__name__)

class RigProcess:
    """``novice-rig`` as a child process, stopped with SIGTERM."""

    def __init__(self, args: list[str], start_timeout_s: float = 60.0) -> None:
        self.proc = subprocess.Popen([sys.executable, "-m", "simrig.cli", *args], stdout=subprocess.PIPE,
                                     text=True, start_new_session=True)
        self.info = self._read_info(start_timeout_s)

    def _read_info(self, timeout_s: float) -> dict[str, Any]:
        assert self.proc.stdout is not None
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            ready, _, _ = select.select([self.proc.stdout], [], [], 0.5)
            if ready:
                line = self.proc.stdout.readline()
                if not line:
                    break
                if line.startswith("{"):
                    return json.loads(line)
            elif self.proc.poll() is not None:
                break
        self.close()
        raise RuntimeError("novice-rig did not start (see its messages above)")

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=15)
            except subprocess.TimeoutExpired:
                os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait()
        if self.proc.stdout is not None:
            self.proc.stdout.close()


def run_job(info: dict[str, Any], out: Path, data_dir: Path, fingerprint: str) -> dict[str, Any]:
    """Train (or load), dock and grasp; returns the summary written to ``out/summary.json``."""
    from noviced.master import Controller
    from noviced.robot import ControllerConfig, Robot
    from noviced.vision import Vision
    out.mkdir(parents=True, exist_ok=True)
    control = _RigControl(info["control"])
    summary: dict[str, Any] = {"rig": info}
    path: list[dict[str, float]] = []
    stop = threading.Event()

    def follow() -> None:
        while not stop.wait(0.25):
            try:
                truth = control.truth()
            except OSError:
                continue
            pose, odo = truth["platform"]["pose"], truth["platform"]["odometry"]
            path.append({"t": truth["time_s"], "x": pose["x_mm"], "y": pose["y_mm"],
                         "heading": pose["heading_deg"], "odo_x": odo["x_mm"], "odo_y": odo["y_mm"]})

    with LabmateBase.open(info["labmate"]) as base, CrsPlusArm.open(info["crsplus"]) as arm, \
            StereoCamera.open(info["cameras"]["left"], info["cameras"]["right"]) as cameras:
        robot = Robot(base, arm, cameras, Vision(), ControllerConfig())
        arm.set_speed(robot.config.arm_speed_pct)
        _save_pair(cameras, out, "start")
        with Controller(robot, data_dir, fingerprint=fingerprint) as controller:
            started, robot_started = time.monotonic(), control.truth()["time_s"]
            if controller.load():
                summary["training"] = {"loaded_from": str(data_dir)}
                log.info("networks loaded from %s (delete it to train from nothing)", data_dir)
            else:
                log.info("training all five networks from nothing (a few minutes)")
                reports = controller.train_all(progress=_progress)
                summary["training"] = {"reports": [vars(r) for r in reports],
                                       "wall_s": time.monotonic() - started,
                                       "robot_s": control.truth()["time_s"] - robot_started}
            follower = threading.Thread(target=follow, name="path-follower", daemon=True)
            docked, robot_docked = time.monotonic(), control.truth()["time_s"]
            follower.start()
            try:
                result = controller.dock()
            finally:
                stop.set()
                follower.join()
            truth = control.truth()
            summary["dock"] = {"ok": result.ok, "reason": result.reason, "navigated": result.navigated,
                               "corrective_rotations": result.corrective_rotations,
                               "adjust_steps": result.adjust_steps, "reach_attempts": result.reach_attempts,
                               "first_reach_error_px": result.first_reach_error_px,
                               "final_error_px": result.final_error_px,
                               "held_and_lifted": bool(truth["target"]["held_and_lifted"]),
                               "wall_s": time.monotonic() - docked, "robot_s": truth["time_s"] - robot_docked,
                               "distance_mm": _distance(path), "steps": result.steps}
        _save_pair(cameras, out, "end")
        summary["links"] = {"labmate": vars(base.link_stats()), "crsplus": vars(arm.link_stats())}
    summary["path"] = path
    summary["scene"] = control.get("/scene")
    _plot(path, summary["scene"], out / "path.png")
    (out / "summary.json").write_text(json.dumps(summary, indent=2, default=str))
    return summary


def _progress(procedure: str, done: int, wanted: int) -> None:
    if done == wanted or done % 10 == 0:
        log.info("training %s: %d of %d samples", procedure, done, wanted)


def _save_pair(cameras: StereoCamera, out: Path, name: str) -> None:
    pair = cameras.grab(after=time.monotonic())
    for side, frame in (("left", pair.left), ("right", pair.right)):
        cv2.imwrite(str(out / f"{name}-{side}.png"), frame.image)


def _distance(path: list[dict[str, float]]) -> float:
    return float(sum(math.dist((a["x"], a["y"]), (b["x"], b["y"])) for a, b in zip(path, path[1:])))


class _RigControl:
    """The rig's HTTP control interface, read-only: its ground truth, for the plot and the
    summary (the controller never sees it). Plain HTTP, so this side imports no simrig code."""

    def __init__(self, url: str) -> None:
        self.url = url.rstrip("/")

    def get(self, path: str) -> Any:
        with urllib.request.urlopen(f"{self.url}{path}", timeout=10.0) as reply:
            return json.loads(reply.read())["result"]

    def truth(self) -> dict[str, Any]:
        return self.get("/truth")


def _plot(path: list[dict[str, float]], scene: dict[str, Any] | None, where: Path) -> None:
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
    parser = argparse.ArgumentParser(prog="noviced demo", description=__doc__.split("\n\n")[0])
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
    rig = RigProcess(["--time-scale", str(args.time_scale), "--seed", str(args.seed)])
    try:
        summary = run_job(rig.info, args.out, data_dir, fingerprint="simrig-standard-build")
    except DriverError as exc:
        log.error("the job failed: %s", exc)
        return 1
    finally:
        rig.close()
    out = args.out.resolve()
    dock = summary["dock"]
    sys.stdout.write(
        f"NOVICE: {'grasped and raised the target' if dock['ok'] else 'did not grasp: ' + dock['reason']}"
        f" (rig truth: {'held' if dock['held_and_lifted'] else 'not held'}); "
        f"{'navigated round the table, ' if dock['navigated'] else ''}"
        f"{dock['robot_s']:.0f} s of robot time, {dock['distance_mm'] / 1000:.1f} m driven, "
        f"{dock['wall_s']:.0f} s wall; first reach {dock['first_reach_error_px'] or float('nan'):.1f} px, "
        f"{dock['adjust_steps']} adjusting steps.\n"
        f"  path:    {out}/path.png\n"
        f"  images:  {out}/start-left.png {out}/end-left.png (and -right)\n"
        f"  summary: {out}/summary.json\n"
    )
    return 0 if dock["ok"] else 1


if __name__ == "__main__":
    sys.exit(main())
