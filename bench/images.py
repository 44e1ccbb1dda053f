"""Image realism bench: vision accuracy and render cost with the rig's image realism on and off.

Run ``python -m bench.images``. For a few seeds it builds the standard table and target with
that seed's image conditions (light, camera gains) and distractors, docks the robot, puts the
gripper open round and above several target places and measures G and T from ``noviced.vision`` against
the rig's true projections, with all image realism off (renderer's default light, equal
gains, no noise, no distractors, no JPEG) and on (all of it, frames through JPEG at the
scene's quality as the stream sends them). It then times the world thread's CPU for one frame's render
(PyBullet, distortion, gains, noise) off, on, and on with shadows, docked with the arm in view. Figures are printed;
nothing is asserted.
"""

from __future__ import annotations

import argparse
import math
import statistics
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from noviced.vision import Vision
from simrig.clock import SimClock
from simrig.kinematics import grasp_posture, world_to_arm
from simrig.models import ArmModel, BaseModel
from simrig.scene import Imaging, Scene
from simrig.world import World

DOCKED = (950.0, 0.0, 0.0)
PLACES = [(1480.0, 0.0), (1450.0, 60.0), (1520.0, -40.0)]
HEIGHTS_MM = (0.0, 60.0, 120.0)  # 0: the fingers straddling the target
READY = [0.0, 90.0, 0.0, 0.0, 0.0]
IMAGE_KNOBS = ("lighting", "camera_gains", "distractors", "pixel_noise")


def scene_for(seed: int, on: bool, shadows: bool = False) -> Scene:
    scene = Scene(seed=seed)
    scene.imaging = Imaging.from_seed(seed)
    for knob in IMAGE_KNOBS:
        setattr(scene.realism, knob, on)
    scene.realism.shadows = shadows
    return scene


class _Posed:
    """The world with its device models, posed directly."""

    def __init__(self, scene: Scene, workdir: Path) -> None:
        self.scene = scene
        self.clock = SimClock(10.0)
        self.arm = ArmModel(self.clock, seed=1)
        self.arm.speed_pct = 100
        self.base = BaseModel(self.clock, start_pose=(DOCKED[0], DOCKED[1], math.radians(DOCKED[2])))
        self.world = World(scene, self.clock, self.arm, self.base, workdir, publish=None)
        self.world.start()

    def settle(self, until: float) -> None:
        time.sleep(self.clock.to_wall(max(0.0, until - self.clock.now())))
        self.world.wait_physics(until, timeout=60.0)

    def move_arm(self, joints: list[float]) -> None:
        self.arm.move_to(joints)
        self.settle(self.arm.settle_time())

    def place_target(self, xy: tuple[float, float]) -> None:
        self.move_arm(READY)
        self.world.move_target(*xy)
        self.settle(self.clock.now() + 0.3)

    def close(self) -> None:
        self.world.close()


def accuracy(seeds: list[int], on: bool) -> dict[str, float]:
    vision = Vision()
    t_err, g_err, missing = [], [], 0
    for seed in seeds:
        with tempfile.TemporaryDirectory() as tmp:
            rig = _Posed(scene_for(seed, on), Path(tmp))
            try:
                for place in PLACES:
                    rig.place_target(place)
                    target = np.array(rig.world.target_state()["position_mm"])
                    local = world_to_arm(target, rig.base.true_pose(), rig.scene.arm)
                    for height in HEIGHTS_MM:
                        rig.move_arm(grasp_posture(local + [0.0, 0.0, height], rig.scene.arm))
                        truth = rig.world.image_points()
                        for side in ("left", "right"):
                            image = rig.world.render(side)
                            if on:
                                quality = rig.scene.realism.jpeg_quality
                                encoded = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, quality])[1]
                                decoded = cv2.imdecode(encoded, cv2.IMREAD_COLOR)
                                assert decoded is not None  # a JPEG that OpenCV has just encoded
                                image = decoded
                            features = vision.features(image)
                            if features.target is None or features.gripper is None:
                                missing += 1
                                continue
                            t_err.append(math.dist(features.target, truth[side]["target"]))
                            g_err.append(math.dist(features.gripper, truth[side]["gripper"]))
            finally:
                rig.close()
    t, g = np.array(t_err), np.array(g_err)
    return {"views": float(len(t) + missing), "missing": float(missing),
            "T median": float(np.median(t)), "T p90": float(np.percentile(t, 90)), "T max": float(t.max()),
            "G median": float(np.median(g)), "G p90": float(np.percentile(g, 90)), "G max": float(g.max())}


def render_cost(repeats: int) -> dict[str, tuple[float, float]]:
    out = {}
    for name, on, shadows in (("image realism off", False, False), ("image realism on", True, False),
                              ("image realism on + shadows", True, True)):
        with tempfile.TemporaryDirectory() as tmp:
            rig = _Posed(scene_for(0, on, shadows), Path(tmp))
            try:
                rig.move_arm([0.0, 70.0, -60.0, -100.0, 0.0])

                def timed() -> list[float]:
                    samples = []
                    for _ in range(repeats):
                        # CPU time of the world thread: other processes' load does not count.
                        start = time.thread_time()
                        rig.world._render("left")  # noqa: B023 - called at once, within this iteration
                        samples.append((time.thread_time() - start) * 1e3)
                    return samples

                samples = sorted(rig.world.call(timed, timeout=300))
            finally:
                rig.close()
        out[name] = (statistics.median(samples), samples[int(0.9 * (len(samples) - 1))])
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.images", description=__doc__.split("\n\n")[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3, 4, 5])
    parser.add_argument("--repeats", type=int, default=30)
    args = parser.parse_args(argv)
    for on in (False, True):
        r = accuracy(args.seeds, on)
        print(f"image realism {'on ' if on else 'off'}: {int(r['views'])} views, {int(r['missing'])} without G or T; "
              f"T error median {r['T median']:.2f} p90 {r['T p90']:.2f} max {r['T max']:.2f} px; "
              f"G error median {r['G median']:.2f} p90 {r['G p90']:.2f} max {r['G max']:.2f} px")
    for name, (median, p90) in render_cost(args.repeats).items():
        print(f"render CPU per frame, {name}: median {median:.1f} ms, p90 {p90:.1f} ms")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
