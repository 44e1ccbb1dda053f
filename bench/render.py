"""Rig bench: render time per camera frame, physics step cost, stereo pairs the world publishes.

Run ``python -m bench.render``. It builds the standard scene (robot docked at
the table, arm in view) and measures, on the world's own thread: PyBullet's
software render of one 256-column frame, the distortion remap and noise added
to it, one kinematics+physics substep, and — with the world loop running and
the arm moving — how many stereo pairs per second it publishes. Figures are
medians and p90 over repeated runs; nothing is asserted.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import pybullet as p

from simrig.clock import SimClock
from simrig.models import ArmModel, BaseModel
from simrig.scene import Scene
from simrig.world import World

IN_VIEW_POSTURE = [0.0, 70.0, -60.0, -100.0, 0.0]


def _quantiles(samples: list[float]) -> tuple[float, float]:
    ordered = sorted(samples)
    return statistics.median(ordered), ordered[int(0.9 * (len(ordered) - 1))]


def measure(repeats: int) -> dict[str, tuple[float, float]]:
    scene = Scene()
    clock = SimClock(1.0)
    arm = ArmModel(clock)
    arm.speed_pct = 100
    base = BaseModel(clock, start_pose=(950.0, 0.0, 0.0))
    published: list[float] = []
    with tempfile.TemporaryDirectory() as tmp:
        world = World(scene, clock, arm, base, Path(tmp),
                      publish=lambda side, image, **stamps: published.append(time.monotonic()))
        try:
            time.sleep(clock.to_wall(arm.move_to(IN_VIEW_POSTURE)) + 0.1)
            world.start()
            cam = world.cameras["left"]

            def on_world_thread() -> dict[str, list[float]]:
                out: dict[str, list[float]] = {"render": [], "full": [], "substep": []}
                position, rotation = cam.pose_world(base.true_pose())
                eye = position / 1000.0
                view = p.computeViewMatrix(eye.tolist(), (eye + rotation[:, 2]).tolist(), (-rotation[:, 1]).tolist())
                proj = p.computeProjectionMatrixFOV(cam.vertical_fov_deg(), cam.width / cam.height, 0.02, 30.0)
                for _ in range(repeats):
                    t0 = time.perf_counter()
                    p.getCameraImage(cam.width, cam.height, view, proj, shadow=0, renderer=p.ER_TINY_RENDERER,
                                     flags=p.ER_NO_SEGMENTATION_MASK, physicsClientId=world._client)
                    t1 = time.perf_counter()
                    world._render("left")
                    t2 = time.perf_counter()
                    world._apply_kinematics(clock.now())
                    p.stepSimulation(physicsClientId=world._client)
                    t3 = time.perf_counter()
                    out["render"].append((t1 - t0) * 1e3)
                    out["full"].append((t2 - t1) * 1e3)
                    out["substep"].append((t3 - t2) * 1e6)
                return out

            samples = world.call(on_world_thread, timeout=120)
            published.clear()
            start = time.monotonic()
            for k in range(6):  # keep the arm moving so every loop has something new to show
                time.sleep(clock.to_wall(arm.move_to([10.0 * (-1) ** k] + IN_VIEW_POSTURE[1:])))
            elapsed = time.monotonic() - start
            pairs_per_s = len(published) / 2 / elapsed
        finally:
            world.close()
    return {
        "pybullet render per frame (ms)": _quantiles(samples["render"]),
        "render + distortion + noise per frame (ms)": _quantiles(samples["full"]),
        "kinematics + physics substep (us)": _quantiles(samples["substep"]),
        "stereo pairs published per s while moving": (pairs_per_s, pairs_per_s),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.render", description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeats", type=int, default=40)
    args = parser.parse_args(argv)
    results = measure(args.repeats)
    width = max(map(len, results))
    print(f"{'measure':<{width}}  {'median':>8}  {'p90':>8}")
    for name, (median, p90) in results.items():
        print(f"{name:<{width}}  {median:8.2f}  {p90:8.2f}")
    print("(256x240 frames, standard scene, robot docked, arm in view; world render cap 10 pairs/s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
