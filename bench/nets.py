"""Networks bench: forward and train-step cost, background-trainer rate, control-path latency
while the trainer runs, and the paper's training rule against the options on a synthetic
reaching problem.

Run ``python -m bench.nets`` (``--quick`` for a shorter run). Sections:

1. ``predict`` (physical units in and out) and one train step, per network, median of
   many calls on this machine.
2. Background trainer with all seven networks holding samples: steps per second.
3. Control-path latency: a thread calls ``reaching.predict`` once per millisecond, idle
   and with the trainer running (default settings, and without the GIL yields that the
   trainer makes after every chunk). "call" is the predict call itself; "late" is how
   long after its scheduled time the call finished, minus the median of the idle run
   (sleep overshoot), i.e. what the trainer adds.
4. Reaching on a made-up stereo camera + arm (paper geometry: 600 mm baseline, 30 deg
   over 256 columns, arm 400 mm before the baseline, 254/254/160 mm links, radial
   distortion; samples swept as the paper's procedure does, 0.5 px centroid noise on the
   training pixels): first-attempt reaching error in pixels (paper eq. 1 per image,
   mean of both images) on 300 held-out targets, after N steps, for 8/22/63/143
   training samples, mean over seeds. Paper Table 1: 21.7/16.3/12.6/11.7 px.
5. Centering, pre-processed 2-4-1 against the 15-unit Gaussian 2-8-15, on a made-up
   turning model (a target seen at some bearing by two verged cameras; the platform turns
   by a known amount and the center errors before and after are recorded, as in the
   paper's procedure): RMS rotation error on held-out turns that bring the target to the
   image centre. The paper found the Gaussian variant "did not perform noticeably better".

Figures are printed; nothing is asserted.
"""

from __future__ import annotations

import argparse
import math
import os
import statistics
import sys
import time
from collections.abc import Callable
from typing import Any

if __package__ in (None, ""):  # run as a script: make the repository importable
    sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import numpy as np

from noviced.nets import (
    GaussianCode,
    NetOptions,
    Network,
    centering_gaussian_net,
    centering_net,
    paper_networks,
    reaching_net,
)
from noviced.trainer import BackgroundTrainer

JOINT_RANGES = ((-25.0, 25.0), (20.0, 80.0), (-110.0, -40.0))
PAPER_TABLE_1 = {8: 21.7, 22: 16.3, 63: 12.6, 143: 11.7}


class StereoArm:
    """Rotor/shoulder/elbow (deg) -> gripper pixels (LX, LY, RX, RY); same model as tests/test_nets.py."""

    def __init__(self, width: int = 256, height: int = 240, k1: float = -0.15) -> None:
        self.width, self.height, self.k1 = width, height, k1
        self.focal = (width / 2) / math.tan(math.radians(15.0))
        aim = np.array([350.0, 0.0, -150.0])
        self.cameras = []
        for y in (300.0, -300.0):
            centre = np.array([-400.0, y, 250.0])
            forward = (aim - centre) / np.linalg.norm(aim - centre)
            right = np.cross(forward, [0.0, 0.0, 1.0])
            right /= np.linalg.norm(right)
            down = np.cross(forward, right)
            self.cameras.append((centre, np.stack([right, down, forward])))

    def image(self, joints: np.ndarray) -> np.ndarray:
        j = np.radians(np.atleast_2d(joints))
        rotor, shoulder, elbow = j[:, 0], j[:, 1], j[:, 2]
        reach = 254.0 * np.cos(shoulder) + 254.0 * np.cos(shoulder + elbow)
        height = 254.0 * np.sin(shoulder) + 254.0 * np.sin(shoulder + elbow) - 160.0
        points = np.stack([reach * np.cos(rotor), reach * np.sin(rotor), height], axis=1)
        columns = []
        for centre, rotation in self.cameras:
            p = (points - centre) @ rotation.T
            xn, yn = p[:, 0] / p[:, 2], p[:, 1] / p[:, 2]
            distortion = 1.0 + self.k1 * (xn * xn + yn * yn)
            columns += [self.width / 2 - 0.5 + self.focal * xn * distortion,
                        self.height / 2 - 0.5 + self.focal * yn * distortion]
        return np.stack(columns, axis=1)

    def visible(self, pixels: np.ndarray) -> np.ndarray:
        xs, ys = pixels[:, 0::2], pixels[:, 1::2]
        return np.all((xs >= 2) & (xs <= self.width - 3) & (ys >= 2) & (ys <= self.height - 3), axis=1)

    def sweep(self, n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """The paper's procedure: shoulder and elbow over their ranges, rotor at random; keep the visible ones.

        The shoulder x elbow grid is made just fine enough that n postures show the gripper.
        """
        for side in range(2, 40):
            shoulder, elbow = np.meshgrid(np.linspace(*JOINT_RANGES[1], side), np.linspace(*JOINT_RANGES[2], side))
            rotor = rng.uniform(*JOINT_RANGES[0], shoulder.size)
            joints = np.column_stack([rotor, shoulder.ravel(), elbow.ravel()])
            pixels = self.image(joints)
            seen = self.visible(pixels)
            if seen.sum() >= n:
                chosen = rng.choice(np.flatnonzero(seen), n, replace=False)
                return pixels[chosen], joints[chosen]
        raise RuntimeError(f"cannot find {n} visible postures")

    def targets(self, n: int, rng: np.random.Generator) -> np.ndarray:
        pixels: list[np.ndarray] = []
        while sum(len(p) for p in pixels) < n:
            joints = np.column_stack([rng.uniform(lo, hi, 256) for lo, hi in JOINT_RANGES])
            px = self.image(joints)
            pixels.append(px[self.visible(px)])
        return np.concatenate(pixels)[:n]

    def reaching_error_px(self, joints: np.ndarray, targets: np.ndarray) -> np.ndarray:
        got = self.image(joints)
        left = np.hypot(got[:, 0] - targets[:, 0], got[:, 1] - targets[:, 1])
        right = np.hypot(got[:, 2] - targets[:, 2], got[:, 3] - targets[:, 3])
        return (left + right) / 2


def _median_us(fn: Callable[[], object], repeats: int) -> float:
    for _ in range(min(50, repeats)):
        fn()
    samples = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        samples.append(time.perf_counter() - t0)
    return statistics.median(samples) * 1e6


def _filled_networks(rng: np.random.Generator) -> dict[str, Network]:
    nets = paper_networks(reaching={"joint_ranges_deg": JOINT_RANGES})
    for net in nets.values():
        code = net.out_code
        lo, hi = (np.array([code.lo]), np.array([code.hi])) if isinstance(code, GaussianCode) else (code.lo, code.hi)
        for _ in range(100):
            net.add(rng.uniform(net.in_scaler.lo, net.in_scaler.hi), rng.uniform(lo, hi), "bench")
    return nets


def bench_costs(repeats: int) -> None:
    print("\n1. cost per call (median, microseconds)")
    rng = np.random.default_rng(0)
    nets = _filled_networks(rng)
    print(f"   {'network':22s} {'shape':>8s} {'predict':>8s} {'raw fwd':>8s} {'step':>7s}")
    for name, net in nets.items():
        x = net.training_set.x[0]
        member = net.members[0]
        u = net.in_scaler.encode(x)
        t = np.clip(net.out_code.encode(net.training_set.y[0]), 0.25, 0.75)
        predict = _median_us(lambda: net.predict(x), repeats)  # noqa: B023 - called at once, within this iteration
        forward = _median_us(lambda: member.forward(u), repeats)  # noqa: B023 - called at once, within this iteration
        step = _median_us(lambda: member._train_step(u, t), repeats)  # noqa: B023 - called at once, within this iteration
        print(f"   {name:22s} {'-'.join(map(str, net.sizes)):>8s} {predict:8.1f} {forward:8.1f} {step:7.1f}")
    reaching = nets["reaching"]
    for label, options in (("ensemble x3", NetOptions(ensemble=3)), ("adam, batch 16", NetOptions(method="adam"))):
        variant = reaching_net(joint_ranges_deg=JOINT_RANGES, options=options)
        for x, y in zip(reaching.training_set.x, reaching.training_set.y):
            variant.add(x, y)
        per_step = _median_us(lambda: variant.train(160, rng), max(5, repeats // 100)) / 160  # noqa: B023 - called at once, within this iteration
        predict = _median_us(lambda: variant.predict(reaching.training_set.x[0]), repeats)  # noqa: B023 - called at once, within this iteration
        print(f"   reaching, {label:12s} {'':>8s} {predict:8.1f} {'':>8s} {per_step:7.1f}  (step = one example)")


def bench_trainer_rate(seconds: float) -> dict[str, Network]:
    print("\n2. background trainer, all seven networks with 100 samples each")
    nets = _filled_networks(np.random.default_rng(1))
    with BackgroundTrainer(nets.values(), seed=1) as trainer:
        time.sleep(0.3)
        start = trainer.stats()["steps"]
        t0 = time.monotonic()
        time.sleep(seconds)
        stats = trainer.stats()
        elapsed = time.monotonic() - t0
    total = (stats["steps"] - start) / elapsed
    print(f"   {total:,.0f} steps/s in total over {elapsed:.1f} s "
          f"({total / len(nets):,.0f} per network, round robin, 200 steps per network per round)")
    return nets


def _latencies(net: Network, seconds: float, period: float = 0.001) -> tuple[list[float], list[float]]:
    x = net.training_set.x[0]
    calls, late = [], []
    next_at = time.perf_counter() + period
    end = next_at + seconds
    while next_at < end:
        delay = next_at - time.perf_counter()
        if delay > 0:
            time.sleep(delay)
        t0 = time.perf_counter()
        net.predict(x)
        t1 = time.perf_counter()
        calls.append(t1 - t0)
        late.append(t1 - next_at)
        next_at += period
    return calls, late


def _quantiles_ms(samples: list[float]) -> str:
    ordered = sorted(samples)
    p = lambda q: ordered[min(len(ordered) - 1, int(q * len(ordered)))] * 1e3  # noqa: E731
    return f"median {statistics.median(ordered) * 1e3:6.3f}  p99 {p(0.99):6.3f}  max {ordered[-1] * 1e3:6.3f}"


def bench_latency(seconds: float) -> None:
    print(f"\n3. control-path reaching.predict every 1 ms (milliseconds; load average {os.getloadavg()[0]:.2f}"
          f" on {os.cpu_count()} CPUs)")
    nets = _filled_networks(np.random.default_rng(2))
    reaching = nets["reaching"]
    calls, late = _latencies(reaching, seconds)
    overshoot = statistics.median(late)
    print(f"   idle           call {_quantiles_ms(calls)}   late {_quantiles_ms([v - overshoot for v in late])}")
    settings: tuple[tuple[str, dict[str, Any]], ...] = (
        ("trainer default", {}),
        ("trainer, chunks of 25", {"chunk_steps": 25}),
        ("trainer, no GIL yields", {"yield_s": 0.0, "chunk_steps": 200}),
        ("trainer, 30% duty", {"duty": 0.3}),
    )
    for label, kwargs in settings:
        with BackgroundTrainer(nets.values(), seed=3, **kwargs) as trainer:
            time.sleep(0.2)
            before = trainer.stats()["steps"]
            t0 = time.monotonic()
            calls, late = _latencies(reaching, seconds)
            rate = (trainer.stats()["steps"] - before) / (time.monotonic() - t0)
        print(f"   {label:22s} call {_quantiles_ms(calls)}   late {_quantiles_ms([v - overshoot for v in late])}"
              f"   trainer {rate:,.0f} steps/s")


def bench_reaching(checkpoints: list[int], seeds: int, noise_px: float) -> None:
    print(f"\n4. synthetic reaching: first-attempt error (px, mean of both images) on 300 held-out targets,"
          f" mean of {seeds} seeds; training pixels with {noise_px} px noise")
    rig = StereoArm()
    targets = rig.targets(300, np.random.default_rng(12345))
    options = (
        ("paper rule (-1..1 inputs)", NetOptions()),
        ("paper rule, 0..1 inputs", NetOptions(input_range=(0.0, 1.0))),
        ("ensemble of 3", NetOptions(ensemble=3)),
        ("adam, batch 16", NetOptions(method="adam")),
    )
    header = ("   " + f"{'method':28s} {'samples':>7s} "
              + " ".join(f"{f'{n // 1000}k steps':>10s}" for n in checkpoints) + f" {'s/100k':>7s}   paper")
    print(header)
    for label, opts in options:
        for n_samples in (8, 22, 63, 143):
            errors = np.zeros(len(checkpoints))
            spent = 0.0
            for seed in range(seeds):
                rng = np.random.default_rng(1000 * seed + n_samples)
                pixels, joints = rig.sweep(n_samples, rng)
                net = reaching_net(joint_ranges_deg=JOINT_RANGES, options=opts, seed=16 + seed)
                for p, j in zip(pixels + rng.normal(0, noise_px, pixels.shape), joints):
                    net.add(p, j, "sweep")
                done = 0
                for k, target_steps in enumerate(checkpoints):
                    t0 = time.perf_counter()
                    net.train(target_steps - done, rng)
                    spent += time.perf_counter() - t0
                    done = target_steps
                    errors[k] += float(np.mean(rig.reaching_error_px(net.predict(targets), targets)))
            per_100k = spent / seeds / checkpoints[-1] * 1e5
            cells = " ".join(f"{e / seeds:10.1f}" for e in errors)
            print(f"   {label:28s} {n_samples:7d} {cells} {per_100k:7.2f}   {PAPER_TABLE_1[n_samples]}")


def _centering_samples(n: int, rng: np.random.Generator, focal: float,
                       to_centre: bool) -> tuple[np.ndarray, np.ndarray]:
    """(dT_LX, dT_RX) pixels -> rotation (deg): the target's bearing in each camera before and after a turn."""
    bearing = rng.uniform(-14.0, 14.0, n)  # deg from the image centre of a notional middle camera
    parallax = rng.uniform(1.0, 4.0, n)  # half the angle between the two cameras' views of it (depth)
    # training turns end anywhere in view; held-out turns end with the target centred
    end_bearing = np.zeros(n) if to_centre else rng.uniform(-14.0, 14.0, n)
    rotation = np.clip(bearing - end_bearing, -20.0, 20.0)
    columns = []
    for side in (1.0, -1.0):
        before = np.radians(bearing + side * parallax)
        after = np.radians(bearing - rotation + side * parallax)
        x_before = focal * np.tan(before) * (1 - 0.15 * np.tan(before) ** 2)
        x_after = focal * np.tan(after) * (1 - 0.15 * np.tan(after) ** 2)
        columns.append(x_before - x_after)  # C(T_X) - D(T_X)
    return np.column_stack(columns), rotation[:, None]


def bench_centering(checkpoints: list[int], seeds: int) -> None:
    print(f"\n5. centering: RMS rotation error (deg) on 300 held-out centering turns, mean of {seeds} seeds")
    focal = 128.0 / math.tan(math.radians(15.0))
    header = ("   " + f"{'network':28s} {'samples':>7s} "
              + " ".join(f"{f'{n // 1000}k steps':>10s}" for n in checkpoints))
    print(header)
    for label, factory in (("pre-processed 2-4-1", centering_net), ("Gaussian 2-8-15", centering_gaussian_net)):
        for n_samples in (10, 30, 100):
            errors = np.zeros(len(checkpoints))
            for seed in range(seeds):
                rng = np.random.default_rng(500 + 100 * seed + n_samples)
                net = factory(seed=20 + seed)
                x, y = _centering_samples(n_samples, rng, focal, to_centre=False)
                for xi, yi in zip(x, y):
                    net.add(xi, yi, "turn")
                test_x, test_y = _centering_samples(300, np.random.default_rng(77 + seed), focal, to_centre=True)
                done = 0
                for k, target_steps in enumerate(checkpoints):
                    net.train(target_steps - done, rng)
                    done = target_steps
                    errors[k] += net.error(test_x, test_y)
            cells = " ".join(f"{e / seeds:10.2f}" for e in errors)
            print(f"   {label:28s} {n_samples:7d} {cells}")


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="shorter run (fewer repeats, seeds and steps)")
    parser.add_argument("--seeds", type=int, default=None, help="seeds per reaching configuration")
    parser.add_argument("--noise-px", type=float, default=0.5, help="centroid noise on training pixels")
    args = parser.parse_args(argv)
    quick = args.quick
    seeds = args.seeds or (1 if quick else 3)
    checkpoints = [5000, 20000] if quick else [5000, 20000, 50000, 100000]
    started = time.monotonic()
    bench_costs(500 if quick else 3000)
    bench_trainer_rate(1.0 if quick else 3.0)
    bench_latency(1.0 if quick else 3.0)
    bench_reaching(checkpoints, seeds, args.noise_px)
    bench_centering(checkpoints, seeds)
    print(f"\n(bench.nets: {time.monotonic() - started:.0f} s)")


if __name__ == "__main__":
    main()
