"""The scripted drive-turn-reach-grab sequence that ``make run`` shows until the controller exists.

It starts ``novice-rig`` as a child process (the daemon side never imports
PyBullet), opens the three devices through the real drivers on the paths the
rig prints, drives one fixed sequence — drive, turn, move the arm, work the
gripper, grab both cameras before and after — and writes the images and a
JSON summary to the output folder.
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
import time
from pathlib import Path
from typing import Any

import cv2

from drivers import DriverError
from drivers.camera import StereoCamera
from drivers.crsplus import CrsPlusArm
from drivers.labmate import LabmateBase

log = logging.getLogger(__name__)

# A posture that brings the gripper into both cameras' view above the table.
SHOW_POSTURE_DEG = (0.0, 70.0, -60.0, -100.0, 0.0)  # gripper pointing down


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


def run_sequence(info: dict[str, Any], out: Path) -> dict[str, Any]:
    out.mkdir(parents=True, exist_ok=True)
    summary: dict[str, Any] = {"rig": info, "steps": []}

    def step(name: str, **data: Any) -> None:
        log.info("%s %s", name, data)
        summary["steps"].append({"step": name, **data})

    with LabmateBase.open(info["labmate"]) as base, CrsPlusArm.open(info["crsplus"]) as arm, \
            StereoCamera.open(info["cameras"]["left"], info["cameras"]["right"]) as cameras:
        pair = cameras.grab()
        for side, frame in (("left", pair.left), ("right", pair.right)):
            cv2.imwrite(str(out / f"start-{side}.png"), frame.image)
        step("grab", images=["start-left.png", "start-right.png"], skew_ms=pair.skew_s * 1000)

        base.move(400.0)
        odo = base.odometry()
        step("move 400 mm", odometry={"x_mm": odo.x_mm, "y_mm": odo.y_mm, "heading_deg": math.degrees(odo.heading_rad)})
        base.turn(10.0)
        base.turn(-10.0)
        odo = base.odometry()
        step("turn +10 then -10 deg", odometry={"x_mm": odo.x_mm, "y_mm": odo.y_mm,
                                                "heading_deg": math.degrees(odo.heading_rad)})

        arm.set_speed(60)
        arm.open_gripper()
        arm.move_to(SHOW_POSTURE_DEG)
        step("arm to show posture", commanded_deg=arm.commanded(), actual_deg=arm.actual())
        arm.grip(30.0)
        arm.open_gripper()
        step("gripper close to 30 mm and open")

        settled = time.monotonic()
        pair = cameras.grab(after=settled)
        for side, frame in (("left", pair.left), ("right", pair.right)):
            cv2.imwrite(str(out / f"{side}.png"), frame.image)
        step("grab after motion", images=["left.png", "right.png"], skew_ms=pair.skew_s * 1000)

        arm.ready()
        step("arm ready")
        summary["links"] = {"labmate": vars(base.link_stats()), "crsplus": vars(arm.link_stats())}
    (out / "summary.json").write_text(json.dumps(summary, indent=2, default=str))
    return summary


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="noviced demo", description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, default=Path("run-output"))
    parser.add_argument("--seed", type=int)
    parser.add_argument("--time-scale", type=float, default=2.0)
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s")
    rig_args = ["--time-scale", str(args.time_scale)] + (["--seed", str(args.seed)] if args.seed is not None else [])
    rig = RigProcess(rig_args)
    try:
        summary = run_sequence(rig.info, args.out)
    except DriverError as exc:
        log.error("the sequence failed: %s", exc)
        return 1
    finally:
        rig.close()
    out = args.out.resolve()
    sys.stdout.write(
        f"NOVICE demo done: {len(summary['steps'])} steps through the real drivers on the PyBullet rig.\n"
        f"  camera images: {out}/left.png {out}/right.png (and start-*.png)\n"
        f"  summary:       {out}/summary.json\n"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
