"""The whole task (paper 6, Figure 11): seeded scenes docked from start to grasp by
``Controller.dock()``, with and without navigation round the table, beside the paper's
"approximately seven minutes, with NOVICE moving a total of 4.5 m" with navigation and
"in the order of 30 to 90 seconds" without.

Run ``python -m bench.task [--quick] [--out DIR] [--data-dir STORE] [--seeds N ...]``.

How it is measured
------------------
* The networks: ``bench.common.ensure_trained(STORE)`` (STORE default ``DIR/store``; trained
  there once per report run by ``bench.training``), loaded from a private copy
  (``copy_of``) by one ``Controller`` (seed 0, online learning on: the background trainer
  refines every set, and each dock's observations join them) that docks every scene in
  turn, as one robot working through a day would; the order is the seeds' as listed.
* One rig (time scale 10) and the real drivers; before each dock ``rig.reset_scene`` with
  ``simrig.scene.Scene.from_seed(seed)`` (a new table pose, target and start pose; the
  robot is carried to its start), the base's faults cleared; after it the gripper opened
  and the arm parked (not counted).
* Seeds: the full run docks 50 scenes that neither the training (seed 1) nor any test has
  seen: the first 30 with the target within reach from the near edge and the first 20 with
  it deep near a side edge (so the robot must navigate round the table), from seed 100 on
  (``unseen_seeds``; ``needs_navigation`` tells them apart by the target's depth behind the
  near edge). Quick: 3, 4 and 8 of ``tests/test_controller_hil.py``'s ten.
* Per dock: success = ``DockResult.ok`` and the rig's truth ``target.held_and_lifted``;
  robot time = the rig's clock across ``dock()``, and per operation (``robot_s_by_operation``:
  the clock from one operation's record, made as it ends, to the next's, summed by operation;
  what follows the last record is "after the last operation"); wall time; operations =
  ``len(DockResult.steps)`` (each recorded operation: center, approach, parallel, creep,
  search, navigate, reach, adjust, grasp, raise, ...); distance driven = the platform's
  true path, sampled from ``rig.truth()`` every 0.25 s of wall time during the dock by
  ``harness.demo.follow_truth`` and summed by ``harness.demo.path_length_mm`` (what ``make run``
  does; turns in place add nothing). The controller never reads the truth.

Writes ``DIR/task.json``: ``{"bench": "task", "quick", "seeds", "near_seeds",
"navigation_seeds", "time_scale", "docks": [{"seed", "expected_navigation", "navigated",
"ok", "held", "reason", "robot_s", "wall_s", "distance_mm", "operations", "by_operation",
"reach_attempts", "adjust_steps", "corrective_rotations", "first_reach_error_px",
"final_error_px", "collisions": [rig truth: {"time_s", "link", "other", "depth_mm", ...}],
"park_collisions": [the same, while the bench parked the arm after the dock], "park_error",
"path": [{"t", "x", "y", "heading", "odo_x", "odo_y"}], "scene",
"start": {"pose", "odometry"}}],
"wall_s", "unit"}``.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import sys
import threading
import time
from collections import Counter
from pathlib import Path
from typing import TYPE_CHECKING, Any

from bench.common import FINGERPRINT, OperationClock, copy_of, ensure_trained
from bench.plots import pyplot, save

if TYPE_CHECKING:
    from bench.results import Experiment

NEAR_SIDE_SEEDS = (3, 4, 6, 7, 10, 12)  # tests/test_controller_hil.py
NAVIGATION_SEEDS = (8, 9, 13, 14)
QUICK_SEEDS = (3, 4, 8)
# The full run docks scenes no test and no training has seen: the first of each kind from here.
UNSEEN_FROM_SEED = 100
FULL_NEAR_SIDE = 30
FULL_NAVIGATION = 20
# The near-side band of ``Scene.from_seed`` puts the target 70-200 mm behind the near edge, the
# deep one 320 mm or more: between them, a scene needs navigation.
NAVIGATION_DEPTH_MM = 260.0
TIME_SCALE = 10.0

PAPER_NAVIGATION_MIN = 7.0
PAPER_NAVIGATION_M = 4.5
PAPER_NEAR_S = (30.0, 90.0)
PAPER_QUOTE = ("\"Figure 11 shows the results of an experiment where NOVICE used all of its neural controllers to "
               "guide itself towards acquiring the target. The entire sequence took approximately seven minutes, "
               "with NOVICE moving a total of 4.5 m. Typical times for a sequence not requiring navigation around "
               "the table are much shorter, in the order of 30 to 90 seconds.\" (paper 6)")


def target_depth_mm(scene: Any) -> float:
    """How far the scene's target lies behind the table's near edge (rig truth, mm)."""
    table = scene.table
    yaw = math.radians(table.yaw_deg)
    dx, dy = scene.target.x_mm - table.x_mm, scene.target.y_mm - table.y_mm
    return dx * math.cos(yaw) + dy * math.sin(yaw) + table.depth_mm / 2


def needs_navigation(seed: int) -> bool:
    """Whether the seeded scene's target is out of the arm's reach from the near edge."""
    from simrig.scene import Scene

    return target_depth_mm(Scene.from_seed(seed)) > NAVIGATION_DEPTH_MM


def unseen_seeds(near_side: int = FULL_NEAR_SIDE, navigation: int = FULL_NAVIGATION,
                 start: int = UNSEEN_FROM_SEED) -> list[int]:
    """The first ``near_side`` near-side and ``navigation`` navigating scenes from seed ``start`` on."""
    near: list[int] = []
    deep: list[int] = []
    seed = start
    while len(near) < near_side or len(deep) < navigation:
        group = deep if needs_navigation(seed) else near
        if len(group) < (navigation if group is deep else near_side):
            group.append(seed)
        seed += 1
    return sorted(near + deep)


def run(seeds: list[int], store: Path, quick: bool, time_scale: float = TIME_SCALE) -> dict[str, Any]:
    from noviced.master import Controller
    from noviced.robot import open_robot
    from simrig.rig import Rig
    from simrig.scene import Scene

    started = time.monotonic()
    ensure_trained(store)
    data_dir = copy_of(store)
    out: dict[str, Any] = {"bench": "task", "quick": quick, "seeds": list(seeds),
                           "near_seeds": [s for s in seeds if not needs_navigation(s)],
                           "navigation_seeds": [s for s in seeds if needs_navigation(s)],
                           "time_scale": time_scale, "store": str(store), "docks": [],
                           "unit": {"robot_s": "s of robot time (the rig's clock)", "wall_s": "s (wall)",
                                    "distance_mm": "mm driven (rig truth, platform centre)",
                                    "operations": "operations recorded by the dock",
                                    "first_reach_error_px": "px (paper eq. 1, mean of both images)"}}
    with Rig(Scene.from_seed(seeds[0]), time_scale=time_scale) as rig:
        with open_robot(rig.info(), speed_pct=100) as robot:
            with Controller(robot, data_dir, fingerprint=FINGERPRINT, seed=0) as controller:
                if not controller.load():
                    raise RuntimeError(f"{data_dir}: no networks to load")
                out["setup_wall_s"] = time.monotonic() - started
                for seed in seeds:
                    row = dock_once(rig, robot, controller, seed)
                    out["docks"].append(row)
                    _say(f"seed {seed}: {'grasped' if row['ok'] and row['held'] else 'FAILED: ' + row['reason']}, "
                         f"{'navigated, ' if row['navigated'] else ''}{row['robot_s']:.0f} s robot, "
                         f"{row['distance_mm'] / 1000:.2f} m, {row['operations']} operations, "
                         f"{row['wall_s']:.0f} s wall")
    out["wall_s"] = time.monotonic() - started
    return out


def dock_once(rig: Any, robot: Any, controller: Any, seed: int) -> dict[str, Any]:
    """One scene docked from its start pose; the rig's truth followed for the path."""
    from harness.demo import follow_truth as _follow
    from harness.demo import path_length_mm as _distance
    from simrig.scene import Scene

    scene = Scene.from_seed(seed)
    rig.reset_scene(scene)
    # A stop latched while parking after the last dock is acknowledged (and was counted there),
    # as an operator would before the next job; the rig forgives nothing by itself.
    robot.base.clear_faults()
    robot.arm.clear_faults()
    rig.clear_collisions()
    path: list[dict[str, float]] = []
    stop = threading.Event()
    # rig.truth() has the shape of the control interface's GET /truth that make run follows.
    follower = threading.Thread(target=_follow, args=(rig, path, stop), name="task-path-follower", daemon=True)
    start_truth = rig.truth()
    before, held_before = start_truth["platform"], start_truth["clock"]["held_wall_s"]
    wall, robot_time = time.monotonic(), rig.clock.now()
    follower.start()
    result = None
    error = ""
    timed = OperationClock(rig.clock)
    try:
        result = controller.dock(on_step=timed)
    except Exception as exc:  # noqa: BLE001 - one scene's failure is a measurement, not the end
        error = f"{type(exc).__name__}: {exc}"
    finally:
        stop.set()
        follower.join()
    wall_s, robot_s = time.monotonic() - wall, rig.clock.now() - robot_time
    spent = timed.finish()
    truth = rig.truth()
    held = bool(truth["target"]["held_and_lifted"])
    steps = result.steps if result is not None else []
    row = {"seed": seed, "expected_navigation": needs_navigation(seed),
           "navigated": bool(result.navigated) if result is not None else False,
           "ok": bool(result.ok) if result is not None else False, "held": held,
           "reason": result.reason if result is not None else error,
           "robot_s": robot_s, "wall_s": wall_s, "distance_mm": _distance(path),
           "operations": len(steps), "by_operation": dict(Counter(s["operation"] for s in steps)),
           "robot_s_by_operation": spent,
           "reach_attempts": result.reach_attempts if result is not None else 0,
           "adjust_steps": result.adjust_steps if result is not None else 0,
           "corrective_rotations": result.corrective_rotations if result is not None else 0,
           "first_reach_error_px": result.first_reach_error_px if result is not None else None,
           "final_error_px": result.final_error_px if result is not None else None,
           "collisions": truth["collisions"], "path": path, "scene": scene.to_dict(),
           "start": {"pose": before["pose"], "odometry": before["odometry"]},
           # Wall seconds robot time stood still while the rig's physics caught up (a slow host).
           "clock_held_wall_s": truth["clock"]["held_wall_s"] - held_before}
    if not (row["ok"] and held) or truth["collisions"]:
        row["steps"] = steps  # every operation of a failed (or colliding) dock, to tell why
    rig.clear_collisions()
    try:
        robot.arm.open_gripper()
        robot.park()
    except Exception as exc:  # noqa: BLE001
        _say(f"seed {seed}: parking after the dock failed: {exc}")
        row["park_error"] = f"{type(exc).__name__}: {exc}"
    row["park_collisions"] = rig.collisions()  # not the dock's: the bench's own parking
    return row


def _say(text: str) -> None:
    sys.stderr.write(text + "\n")
    sys.stderr.flush()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.task", description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="seeds 3, 4 (near) and 8 (navigating); the full run "
                        f"docks {FULL_NEAR_SIDE} near-side and {FULL_NAVIGATION} navigating scenes from seed "
                        f"{UNSEEN_FROM_SEED} on")
    parser.add_argument("--seeds", type=int, nargs="+", help="these scene seeds instead")
    parser.add_argument("--out", type=Path, default=Path("bench/out"))
    parser.add_argument("--data-dir", type=Path, help="the shared store (default: OUT/store)")
    parser.add_argument("--time-scale", type=float, default=TIME_SCALE,
                        help=f"robot seconds per wall second (default {TIME_SCALE:g})")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    seeds = args.seeds or (list(QUICK_SEEDS) if args.quick else unseen_seeds())
    raw = run(seeds, args.data_dir or args.out / "store", args.quick, args.time_scale)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "task.json").write_text(json.dumps(raw, indent=2, default=str))
    print("the whole task, online training on (paper: 30-90 s without navigation; ~7 min and 4.5 m with it)")
    print(f"{'seed':>4} {'navig':>5} {'grasped':>7} {'robot s':>7} {'m':>5} {'ops':>4} {'reaches':>7} "
          f"{'adjust':>6} {'wall s':>6}  reason")
    for d in raw["docks"]:
        print(f"{d['seed']:>4} {d['navigated']!s:>5} {d['ok'] and d['held']!s:>7} {d['robot_s']:>7.0f} "
              f"{d['distance_mm'] / 1000:>5.2f} {d['operations']:>4} {d['reach_attempts']:>7} "
              f"{d['adjust_steps']:>6} {d['wall_s']:>6.0f}  {d['reason']}")
    print(f"wall time {raw['wall_s']:.0f} s (setting up {raw.get('setup_wall_s', 0):.0f} s); "
          f"written: {args.out / 'task.json'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())


def summarize(raw: dict[str, Any], out_dir: Path) -> Experiment:
    """The report's view (``bench.report``): success rate, robot time, distance driven, wall
    time and operations, with and without navigation, beside the paper's section 6."""
    from bench.results import Experiment, seeds_text

    docks = raw["docks"]
    seeds = [int(d["seed"]) for d in docks]
    exp = Experiment("task", "The whole task: docking and grasping from the start pose, with and without "
                     "navigation round the table", "6, Figure 11", seeds)
    navigated = sum(1 for d in docks if d["navigated"])
    exp.basis = (f"{seeds_text(seeds, 'scene')}, one dock each: {len(docks) - navigated} docked without "
                 f"navigation, {navigated} with it; spread over the scenes")
    exp.over = f"{len(docks)} scenes, 1 dock each"
    succeeded = [1.0 if d["ok"] and d["held"] else 0.0 for d in docks]
    scale = float(raw.get("time_scale", TIME_SCALE))
    exp.add("grasped and held (rig truth), all scenes", succeeded, "fraction", headline=True)
    for navigating, label in ((False, "without navigation"), (True, "with navigation")):
        group = [d for d in docks if d["navigated"] == navigating]
        group_seeds = [int(d["seed"]) for d in group]
        note = "" if group else "no dock in this group"
        over = f"{len(group)} scenes, 1 dock each"
        exp.add(f"grasped and held, {label}", [1.0 if d["ok"] and d["held"] else 0.0 for d in group], "fraction",
                seeds=group_seeds, note=note)
        if navigating:
            exp.add(f"robot time, {label}, at time scale {scale:g}", [d["robot_s"] / 60.0 for d in group], "min",
                    seeds=group_seeds, was=f"robot time, {label}",
                    paper=PAPER_NAVIGATION_MIN, headline=True, note=note or "paper: \"approximately seven minutes\"",
                    over=over)
            exp.add(f"distance driven, {label}", [d["distance_mm"] / 1000.0 for d in group], "m", seeds=group_seeds,
                    paper=PAPER_NAVIGATION_M, headline=True, note=note or "paper: \"a total of 4.5 m\"", over=over)
        else:
            exp.add(f"robot time, {label}, at time scale {scale:g}", [d["robot_s"] for d in group], "s",
                    seeds=group_seeds, was=f"robot time, {label}",
                    paper=sum(PAPER_NEAR_S) / 2, note=note or "paper: \"in the order of 30 to 90 seconds\" "
                    "(60 s is that range's middle)")
            exp.add(f"distance driven, {label}", [d["distance_mm"] / 1000.0 for d in group], "m", seeds=group_seeds,
                    note=note)
        exp.add(f"wall time, {label}", [d["wall_s"] for d in group], "s", seeds=group_seeds, note=note)
        exp.add(f"operations, {label}", [d["operations"] for d in group], "operations", seeds=group_seeds,
                note=note)
        exp.add(f"reach attempts, {label}", [d["reach_attempts"] for d in group], "reaches", seeds=group_seeds,
                note=note)
        timed = [d for d in group if "robot_s_by_operation" in d]
        for name in sorted({n for d in timed for n in d["robot_s_by_operation"]}):
            exp.add(f"robot time in {name}, {label}, per dock", [d["robot_s_by_operation"].get(name, 0.0)
                                                                 for d in timed], "s",
                    seeds=[int(d["seed"]) for d in timed], over=f"{len(timed)} scenes, 1 dock each")
    for label, struck in (("the table or the platform", lambda other: other in ("table", "platform")),
                          ("anything else (a distractor, the arm itself)",
                           lambda other: other not in ("table", "platform"))):
        counts = [sum(1 for c in d.get("collisions", []) if struck(c["other"])) for d in docks]
        exp.add(f"arm collisions with {label} per dock (rig truth)", counts, "collisions",
                headline=label.startswith("the table"), note=f"{sum(counts)} in all {len(docks)} docks")
    parked = [len(d.get("park_collisions", [])) for d in docks]
    if sum(parked):
        exp.notes.append(f"Parking the arm after a dock (the bench's move, not the controller's) met something "
                         f"{sum(parked)} times; each stop was acknowledged before the next dock.")
    exp.add("navigated exactly where the scene needs it", [1.0 if d["navigated"] == d["expected_navigation"] else 0.0
                                                           for d in docks], "fraction")
    failed = [f"seed {d['seed']}: {d['reason']}" for d in docks if not (d["ok"] and d["held"])]
    exp.notes.append(PAPER_QUOTE)
    exp.notes.append(f"One controller (online learning on) docked the scenes in turn, seeds {seeds}, each from "
                     "its seeded start pose (rig.reset_scene), at the rig's time scale "
                     f"{raw.get('time_scale', TIME_SCALE):g}; success is DockResult.ok and the rig's truth "
                     "held_and_lifted; distance is the true platform path sampled every 0.25 s of wall time "
                     "(harness.demo.follow_truth/path_length_mm, as make run), so turns in place add nothing.")
    exp.notes.append("The rig's clock runs at the time scale whatever the host computes (it is held only while "
                     "the contact physics catches up: clock_held_wall_s per dock in task.json), so the host's "
                     "computing (vision, the background trainer) counts in robot time at that scale: on a loaded "
                     "2-core host the same dock took 155 s and 217 s of robot time (16 s and 22 s wall).")
    exp.notes.append("task-path.png is make run's own plot (harness.demo.plot_path) of the first navigating dock; its "
                     "odometry is moved rigidly onto the true start pose (the rig's odometry runs on across scenes).")
    exp.notes.append("The paper's navigation drove round a table of its own size and set-up; here the navigation "
                     "distances are NavigationConfig's operator settings for the rig's 1000 x 700 mm table.")
    if failed:
        exp.notes.append("Failed: " + "; ".join(failed) + ".")
    unexpected = [d["seed"] for d in docks if d["navigated"] != d["expected_navigation"]]
    if unexpected:
        exp.notes.append(f"Navigated other than the scene needs (tests/test_controller_hil.py): seeds {unexpected}.")
    exp.plots.extend(_plots(docks, out_dir))
    return exp


def _odometry_from_start(path: list[dict[str, float]], start: dict[str, Any] | None) -> list[dict[str, float]]:
    """The path with its odometry moved rigidly so that it starts where the truth does.

    The rig's odometry runs on from the rig's first scene (``reset_scene`` carries the robot
    without it noticing); ``make run`` docks the scene it started with, where the two frames
    agree. Put the odometry pose at the dock's start on the true start pose, so the plot
    shows the dock's own dead-reckoning drift."""
    if not start:
        return path
    pose, odo = start["pose"], start["odometry"]
    turn = math.radians(pose["heading_deg"] - odo["heading_deg"])
    c, s = math.cos(turn), math.sin(turn)
    moved = []
    for p in path:
        dx, dy = p["odo_x"] - odo["x_mm"], p["odo_y"] - odo["y_mm"]
        moved.append({**p, "odo_x": pose["x_mm"] + c * dx - s * dy, "odo_y": pose["y_mm"] + s * dx + c * dy})
    return moved


def _plots(docks: list[dict[str, Any]], out_dir: Path) -> list[str]:
    """``task-path.png``: one navigating dock's true path on the table's outline, drawn by
    ``make run``'s own ``harness.demo.plot_path``; ``task-times.png``: robot time per dock with
    and without navigation, beside the paper's."""
    plt = pyplot()

    names = []
    shown = next((d for d in docks if d["navigated"] and d.get("path")), None)
    if shown is not None:
        from harness.demo import plot_path

        plot_path(_odometry_from_start(shown["path"], shown.get("start")), shown.get("scene"),
                  out_dir / "task-path.png")
        if (out_dir / "task-path.png").is_file():
            names.append("task-path.png")

    groups = [("without navigation", [d for d in docks if not d["navigated"]]),
              ("with navigation", [d for d in docks if d["navigated"]])]
    fig, ax = plt.subplots(figsize=(6, 4))
    data = [[d["robot_s"] for d in group] or [float("nan")] for _, group in groups]
    ax.boxplot(data, positions=[1, 2], widths=0.5, showfliers=False)
    for i, (_, group) in enumerate(groups, 1):
        for k, d in enumerate(group):
            ok = d["ok"] and d["held"]
            x = i + 0.3 * ((k + 0.5) / len(group) - 0.5)  # spread sideways: equal times do not hide each other
            ax.plot(x, d["robot_s"], "o" if ok else "x", color="tab:blue" if ok else "tab:red")
            ax.annotate(str(d["seed"]), (x, d["robot_s"]), textcoords="offset points", xytext=(3, 3), fontsize=7)
    ax.fill_between([0.6, 1.4], PAPER_NEAR_S[0], PAPER_NEAR_S[1], color="tab:orange", alpha=0.25,
                    label="paper: 30 to 90 s")
    ax.plot([1.6, 2.4], [PAPER_NAVIGATION_MIN * 60] * 2, color="tab:orange", lw=2, label="paper: about 7 min")
    ax.set_xticks([1, 2], [f"{label}\n({len(group)} docks)" for label, group in groups])
    ax.set_ylabel("robot time (s)")
    ax.set_title("Docking from the start pose (x: failed)")
    ax.grid(axis="y", alpha=0.3)
    ax.legend(fontsize=8, loc="upper left")
    names.append(save(fig, out_dir, "task-times.png"))
    return names
