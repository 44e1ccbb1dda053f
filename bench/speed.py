"""Speed bench for the report (``bench.report``, key "speed"): what one decision costs —
``noviced.vision`` per stereo pair on frames rendered by the rig's world (``bench.vision``'s
scenes), and each of the paper's networks' ``predict`` and one training step (``bench.nets``'
filled networks). ``python -m bench.speed [--quick] [--out DIR]``; JSON in ``DIR/speed.json``.
The control loop, command round trips, e-stop latency, state publishing, CPU and memory are
``bench.daemon``'s.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path
from typing import Any

import numpy as np

from bench.nets import _filled_networks, _median_us
from bench.plots import pyplot, save
from bench.results import Experiment
from bench.vision import measure, render_pairs
from noviced.vision import VisionConfig


def run(quick: bool) -> dict[str, Any]:
    started = time.monotonic()
    pairs = render_pairs()
    times = measure(pairs, VisionConfig(), passes=20 if quick else 200, fresh=True)
    everything = sorted(t for samples in times.values() for t in samples)
    vision = {"per_scene_ms": {name: {"median": statistics.median(s), "p90": sorted(s)[int(0.9 * (len(s) - 1))]}
                               for name, s in times.items()},
              "median_ms": statistics.median(everything), "p99_ms": everything[int(0.99 * (len(everything) - 1))],
              "pairs_timed": len(everything)}
    repeats = 300 if quick else 3000
    nets = {}
    for name, net in _filled_networks(np.random.default_rng(0)).items():
        x = net.training_set.x[0]
        member = net.members[0]
        u = net.in_scaler.encode(x)
        target = np.clip(net.out_code.encode(net.training_set.y[0]), 0.25, 0.75)
        nets[name] = {"sizes": list(net.sizes), "predict_us": _median_us(lambda: net.predict(x), repeats),  # noqa: B023 - called at once, within this iteration
                      "train_step_us": _median_us(lambda: member._train_step(u, target), repeats)}  # noqa: B023 - called at once, within this iteration
    return {"quick": quick, "vision": vision, "networks": nets, "wall_s": time.monotonic() - started}


def summarize(raw: dict[str, Any], out_dir: Path) -> Experiment:
    exp = Experiment("speed", "What a decision costs: vision per stereo pair, network forward pass and training step",
                     "5 (the paper: image analysis was the bottleneck)", [])
    vision = raw["vision"]
    exp.basis = (f"no seed (one run): {vision['pairs_timed']} stereo pairs timed, each network's predict and "
                 "training step timed repeatedly; medians and percentiles of those timings")
    exp.over = "1 run (no seed)"
    exp.add("vision, one stereo pair (G, T, E_Y, S in both images), median", [vision["median_ms"]], "ms",
            headline=True, over=f"1 run (no seed): {vision['pairs_timed']} pairs")
    exp.add("vision, one stereo pair, p99", [vision["p99_ms"]], "ms")
    for name, net in raw["networks"].items():
        shape = "-".join(map(str, net["sizes"]))
        exp.add(f"{name} ({shape}) predict, median", [net["predict_us"]], "µs", headline=name == "reaching")
        exp.add(f"{name} ({shape}) one training step, median", [net["train_step_us"]], "µs")
    exp.notes.append(f"{vision['pairs_timed']} pairs of 256x240 frames rendered by the rig "
                     "(the scene's image realism on: lighting, camera gains, distractors, noise, distortion; "
                     "no JPEG, the camera server adds that), "
                     "each copied just before it is timed as a freshly decoded frame would be; one core.")
    exp.plots.append(_plot(raw, out_dir))
    return exp


def _plot(raw: dict[str, Any], out_dir: Path) -> str:
    plt = pyplot()

    fig, (ax_v, ax_n) = plt.subplots(1, 2, figsize=(9, 3.4))
    scenes = raw["vision"]["per_scene_ms"]
    ax_v.barh(list(scenes), [s["median"] for s in scenes.values()])
    ax_v.set_xlabel("ms per stereo pair (median)")
    ax_v.tick_params(axis="y", labelsize=7)
    names = list(raw["networks"])
    ax_n.bar(np.arange(len(names)) - 0.2, [raw["networks"][n]["predict_us"] for n in names], 0.4, label="predict")
    ax_n.bar(np.arange(len(names)) + 0.2, [raw["networks"][n]["train_step_us"] for n in names], 0.4,
             label="training step")
    ax_n.set_xticks(range(len(names)), names, rotation=30, ha="right", fontsize=7)
    ax_n.set_ylabel("µs (median)")
    ax_n.legend(fontsize=7)
    fig.suptitle("Vision and networks, one core")
    return save(fig, out_dir, "speed.png")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.speed", description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="fewer passes and calls (seconds)")
    parser.add_argument("--out", type=Path, default=Path("bench/out"))
    args = parser.parse_args(argv)
    raw = run(args.quick)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "speed.json").write_text(json.dumps(raw, indent=2))
    print(f"vision per stereo pair: median {raw['vision']['median_ms']:.2f} ms, p99 {raw['vision']['p99_ms']:.2f} ms "
          f"({raw['vision']['pairs_timed']} pairs)")
    for name, net in raw["networks"].items():
        print(f"{name:24s} predict {net['predict_us']:7.1f} us  training step {net['train_step_us']:7.1f} us")
    print(f"written: {args.out / 'speed.json'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
