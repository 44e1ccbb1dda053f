"""Vision bench: time of ``Vision.stereo`` per stereo pair on rendered rig images.

Run ``python -m bench.vision``. It renders the rig's stereo pairs once (robot docked
with the arm out of view, the arm in view above the table, the gripper around the
target, the robot far from the table, the robot turned away), then times only the
vision: each pass runs every pair once, in turn. A frame the grabber has just decoded
is in the CPU's caches, so the main figures copy each pair just before timing it
("fresh frame"); "from memory" times the pairs as they lie (about 5 MB of them, more than
the caches hold). Figures are the median and p90 over all passes, per scene and
overall, for the default configuration and, for comparison, without the coarse pass
(every pixel at full resolution). Nothing is asserted.
"""

from __future__ import annotations

import argparse
import itertools
import math
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from drivers.interfaces import Frame, StereoFrame
from noviced.vision import ImageFeatures, StereoFeatures, Vision, VisionConfig
from simrig.clock import SimClock
from simrig.kinematics import grasp_posture, world_to_arm
from simrig.models import ArmModel, BaseModel
from simrig.scene import Scene
from simrig.world import World

READY = [0.0, 90.0, 0.0, 0.0, 0.0]


def _quantiles(samples: list[float]) -> tuple[float, float]:
    ordered = sorted(samples)
    return statistics.median(ordered), ordered[int(0.9 * (len(ordered) - 1))]


def render_pairs() -> dict[str, list[StereoFrame]]:
    """Stereo pairs of a few scenes, rendered once by the rig's world (noise and distortion on)."""
    scene = Scene()
    clock = SimClock(10.0)
    arm = ArmModel(clock, seed=1)
    arm.speed_pct = 100
    base = BaseModel(clock, start_pose=(950.0, 0.0, 0.0))
    pairs: dict[str, list[StereoFrame]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        world = World(scene, clock, arm, base, Path(tmp), publish=None)
        world.start()
        try:
            def settle(until: float) -> None:
                time.sleep(clock.to_wall(max(0.0, until - clock.now())))
                world.wait_physics(until)

            def move(joints: list[float]) -> None:
                arm.move_to(joints)
                settle(arm.settle_time())

            def shoot(name: str, count: int = 3) -> None:
                # Each render draws fresh pixel noise: several pairs per scene.
                for k in range(count):
                    left, right = world.render("left"), world.render("right")
                    pairs.setdefault(name, []).append(StereoFrame(Frame(left, float(k), k), Frame(right, float(k), k)))

            target = np.array(world.target_state()["position_mm"])
            local = world_to_arm(target, base.true_pose(), scene.arm)
            shoot("docked, arm out of view")
            for point in [(300.0, 40.0, 160.0), (340.0, -40.0, 120.0), (380.0, 0.0, 100.0)]:
                move(grasp_posture(np.array(point), scene.arm))
                shoot("docked, arm in view above the table", 1)
            move(grasp_posture(local, scene.arm))
            shoot("docked, gripper around the target")
            move(READY)
            base.teleport((300.0, 0.0, 0.0))
            settle(clock.now() + 0.3)
            shoot("670 mm back from the table")
            base.teleport((950.0, 0.0, math.pi))
            settle(clock.now() + 0.3)
            shoot("turned away (nothing to see)")
        finally:
            world.close()
    return pairs


def _seen(features: StereoFeatures) -> str:
    """Which features each image of a pair shows: T, G, E (E_Y) and S."""
    def letters(image: ImageFeatures) -> str:
        values = (image.target, image.gripper, image.edge_y, image.edge_slope)
        return "".join(letter if value is not None else "-" for letter, value in zip("TGES", values))
    return f"{letters(features.left)}|{letters(features.right)}"


def measure(pairs: dict[str, list[StereoFrame]], config: VisionConfig, passes: int,
            fresh: bool) -> dict[str, list[float]]:
    """Per scene, the times (ms) of Vision.stereo over ``passes`` runs through all pairs. With
    ``fresh`` each pair is copied just before it is timed, so its pixels are in the CPU's caches
    as a frame the grabber has just decoded would be; without, they come from memory."""
    vision = Vision(config)
    times: dict[str, list[float]] = {name: [] for name in pairs}
    flat = [(name, pair) for name, group in pairs.items() for pair in group]
    for _, pair in flat:
        vision.stereo(pair)  # warm up the interpreter's and OpenCV's code paths
    # Two frame buffers the "grabber" decodes into, as a real one reuses its buffers.
    left, right = (np.empty_like(flat[0][1].left.image) for _ in range(2))
    for _ in range(passes):
        for name, pair in flat:
            if fresh:
                np.copyto(left, pair.left.image)
                np.copyto(right, pair.right.image)
                pair = StereoFrame(Frame(left, pair.left.capture_time, pair.left.sequence),
                                   Frame(right, pair.right.capture_time, pair.right.sequence))
            start = time.perf_counter()
            vision.stereo(pair)
            times[name].append((time.perf_counter() - start) * 1e3)
    return times


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.vision", description=__doc__.split("\n\n")[0])
    parser.add_argument("--passes", type=int, default=200, help="runs over all rendered pairs (default 200)")
    args = parser.parse_args(argv)
    pairs = render_pairs()
    runs = {
        "default, fresh frame": (VisionConfig(), True),
        "default, from memory": (VisionConfig(), False),
        "no coarse pass, fresh": (VisionConfig(coarse_step=1), True),
    }
    results = {label: measure(pairs, config, args.passes, fresh) for label, (config, fresh) in runs.items()}
    seen = {name: _seen(Vision().stereo(group[0])) for name, group in pairs.items()}
    width = max(len(name) for name in [*pairs, "all pairs"])
    print(f"{'Vision.stereo per pair, ms':<{width}}  {'seen (L|R)':<15}" + "".join(f"  {label:>23}" for label in runs))
    print(f"{'':<{width}}  {'':<15}" + "".join(f"  {'median':>14} {'p90':>8}" for _ in runs))
    for name in [*pairs, "all pairs"]:
        row = ""
        for label in runs:
            samples = (list(itertools.chain.from_iterable(results[label].values())) if name == "all pairs"
                       else results[label][name])
            median, p90 = _quantiles(samples)
            row += f"  {median:14.3f} {p90:8.3f}"
        print(f"{name:<{width}}  {seen.get(name, ''):<15}{row}")
    first = next(iter(pairs.values()))[0].left.image
    print(f"({first.shape[1]}x{first.shape[0]} BGR frames rendered by the rig, noise and distortion on; "
          f"{sum(map(len, pairs.values()))} pairs x {args.passes} passes, one thread)")
    return 0

if __name__ == "__main__":
    raise SystemExit(main())
