"""Adaptation after a reconfiguration (paper 3: NOVICE is "easily trainable after a
reconfiguration of the camera positions, a change in the focal characteristics of the lenses,
or even a change of the arm or platform"), tried as a new user would: change the robot after
training, dock on, then train again from the start pose and dock once more.

Run ``python -m bench.reconfiguration [--quick] [--out DIR] [--data-dir STORE] [--scenes SEEDS]
[--sequences N]``. Figures are measured and printed, nothing is asserted.
``DIR/reconfiguration.json`` holds the raw measurements.

How it is measured
------------------
* The networks: the shared trained store (``bench.common.ensure_trained``); each condition's
  controller learns (online training on) on its own copy, from the trained state.
* Conditions (``CONDITIONS``), each alone and then all together, made after training and
  unknown to the controller: both lenses 4 degrees wider and, apart, 4 degrees narrower
  (``Rig.set_camera_fov``, 30 -> 34 and 26 degrees); the forearm 15 mm longer (254 -> 269 mm,
  the scene's arm build, so every ``reset_scene`` keeps it); the left camera moved 40 mm
  outwards along the camera bar (``Rig.move_camera``); all (the wider lenses, the forearm and
  the moved camera).
* Per condition and scene (near-side scenes of ``tests/test_controller_hil.py``): the scene
  docked ``sequences`` times in a row from its start pose (``Controller.dock``, one rig at time
  scale 10, the real drivers); then, from the start pose again, ``Controller.train_all()`` (what
  ``novice train`` runs) and one more dock. Per dock: grasped and held (``DockResult.ok`` and
  the rig's truth ``held_and_lifted``), reason, reach attempts, adjusting steps, corrective
  rotations, re-learning sweeps, robot time (by operation), arm collisions (rig truth). Per
  training: its samples per procedure, or the error that ended it.
* "Grasped by the third sequence": a dock among the first three grasped and held.

Writes ``DIR/reconfiguration.json``: ``{"bench": "reconfiguration", "quick", "scenes",
"sequences", "time_scale", "conditions": [{"name", "what", "scene", "docks": [...],
"train": {"ok", "reason", "reports", "robot_s"}, "dock_after_train": {...}}], "wall_s"}``.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

from bench.common import FINGERPRINT, OperationClock, copy_of, ensure_trained, take_collisions
from noviced.master import Controller, DockResult

if TYPE_CHECKING:
    from bench.results import Experiment

KEY = "reconfiguration"
TIME_SCALE = 10.0
SCENES = (3, 10)  # near-side scenes (tests/test_controller_hil.py)
QUICK_SCENES = (3,)
SEQUENCES = 3
LENS_CHANGE_DEG = 4.0
FOREARM_LONGER_MM = 15.0
CAMERA_MOVED_MM = 40.0


def _lens(rig: Any, scene: Any, sign: float) -> None:
    for side in ("left", "right"):
        rig.set_camera_fov(side, scene.cameras.hfov_deg + sign * LENS_CHANGE_DEG)


def _forearm(scene: Any) -> None:
    scene.arm.forearm_mm += FOREARM_LONGER_MM


def _camera(rig: Any) -> None:
    rig.move_camera("left", y_mm=CAMERA_MOVED_MM)  # the left camera sits at +y: outwards


def _lenses_and_camera(rig: Any, scene: Any) -> None:
    _lens(rig, scene, 1.0)
    _camera(rig)


# name -> (what, cameras(rig, scene), arm(scene)): the cameras' change is made once, the arm's in
# every scene the rig is reset to.
Change = tuple[str, Callable[[Any, Any], None] | None, Callable[[Any], None] | None]
CONDITIONS: dict[str, Change] = {
    "lenses wider": (f"both lenses {LENS_CHANGE_DEG:g} deg wider", lambda rig, scene: _lens(rig, scene, 1.0), None),
    "lenses narrower": (f"both lenses {LENS_CHANGE_DEG:g} deg narrower", lambda rig, scene: _lens(rig, scene, -1.0),
                        None),
    "forearm longer": (f"the forearm {FOREARM_LONGER_MM:g} mm longer", None, _forearm),
    "camera moved": (f"the left camera {CAMERA_MOVED_MM:g} mm outwards", lambda rig, scene: _camera(rig), None),
    "all together": ("the wider lenses, the longer forearm and the moved camera",
                     _lenses_and_camera, _forearm),
}


def _scene(seed: int, arm: Callable[[Any], None] | None) -> Any:
    from simrig.scene import Scene

    scene = Scene.from_seed(seed)
    if arm is not None:
        arm(scene)
    return scene


def _dock(rig: Any, robot: Any, controller: Controller, scene: Any) -> dict[str, Any]:
    rig.reset_scene(scene)
    robot.base.clear_faults()
    robot.arm.clear_faults()
    take_collisions(rig)  # the bench's parking after the last dock, not this dock's
    robot_time = rig.clock.now()
    timed = OperationClock(rig.clock)
    try:
        result = controller.dock(on_step=timed)
    except Exception as exc:  # noqa: BLE001 - a dock that raised is a failed dock, not the end
        result = DockResult(ok=False, reason=f"{type(exc).__name__}: {exc}", steps=[])
    row = {"ok": result.ok, "held": bool(rig.truth()["target"]["held_and_lifted"]), "reason": result.reason,
           "reach_attempts": result.reach_attempts, "adjust_steps": result.adjust_steps,
           "corrective_rotations": result.corrective_rotations, "navigated": result.navigated,
           "sweeps": sum(1 for s in result.steps if s["operation"] == "explore"),
           "first_reach_error_mm": result.first_reach_error_mm, "final_error_mm": result.final_error_mm,
           "robot_s": rig.clock.now() - robot_time, "robot_s_by_operation": timed.finish(),
           "collisions": take_collisions(rig)}
    if not (row["ok"] and row["held"]):
        row["steps"] = result.steps  # every operation of a failed dock, to tell why
    try:
        robot.arm.open_gripper()
        robot.park()
    except Exception as exc:  # noqa: BLE001 - the next dock acknowledges and parks again
        row["park_error"] = f"{type(exc).__name__}: {exc}"
    return row


def _train(rig: Any, robot: Any, controller: Controller, scene: Any) -> dict[str, Any]:
    rig.reset_scene(scene)
    robot.base.clear_faults()
    robot.arm.clear_faults()
    robot_time = rig.clock.now()
    try:
        reports = controller.train_all()
        out: dict[str, Any] = {"ok": True, "reason": "",
                               "reports": [{"procedure": r.procedure, "samples": r.samples, "wanted": r.wanted,
                                            "motions": r.motions} for r in reports]}
    except Exception as exc:  # noqa: BLE001 - a training that failed is a measurement (novice train's error)
        out = {"ok": False, "reason": f"{type(exc).__name__}: {exc}", "reports": []}
    out["robot_s"] = rig.clock.now() - robot_time
    take_collisions(rig)
    return out


def run(scenes: list[int], sequences: int, store: Path, conditions: list[str], quick: bool) -> dict[str, Any]:
    from noviced.robot import open_robot
    from simrig.rig import Rig

    started = time.monotonic()
    ensure_trained(store)
    out: dict[str, Any] = {"bench": KEY, "quick": quick, "scenes": scenes, "sequences": sequences,
                           "time_scale": TIME_SCALE, "conditions": [],
                           "unit": {"robot_s": "s of robot time (the rig's clock)", "*_mm": "mm at the gripper "
                                    "(vision, the pads sizing the pixels)"}}
    with Rig(_scene(scenes[0], None), time_scale=TIME_SCALE) as rig, open_robot(rig.info(), speed_pct=100) as robot:
        for name in conditions:
            what, cameras, arm = CONDITIONS[name]
            for seed in scenes:
                rig.reset_cameras()
                rig.reset_scene(_scene(seed, arm))
                if cameras is not None:
                    cameras(rig, rig.scene)
                row: dict[str, Any] = {"name": name, "what": what, "scene": seed, "docks": []}
                with Controller(robot, copy_of(store), fingerprint=FINGERPRINT, seed=seed) as controller:
                    if not controller.load():
                        raise RuntimeError(f"{store}: no networks to load")
                    for k in range(sequences):
                        row["docks"].append(_dock(rig, robot, controller, _scene(seed, arm)))
                        _say(f"{name}, scene {seed}, sequence {k + 1}: {_line(row['docks'][-1])}")
                    row["train"] = _train(rig, robot, controller, _scene(seed, arm))
                    _say(f"{name}, scene {seed}: train {'ok' if row['train']['ok'] else row['train']['reason']}, "
                         f"{row['train']['robot_s']:.0f} s robot")
                    row["dock_after_train"] = _dock(rig, robot, controller, _scene(seed, arm))
                    _say(f"{name}, scene {seed}, dock after training: {_line(row['dock_after_train'])}")
                out["conditions"].append(row)
        rig.reset_cameras()
    out["wall_s"] = time.monotonic() - started
    return out


def _line(dock: dict[str, Any]) -> str:
    return (f"{'grasped' if dock['ok'] and dock['held'] else 'FAILED: ' + (dock['reason'] or 'not held')}, "
            f"{dock['reach_attempts']} reaches, {dock['adjust_steps']} adjusting steps, {dock['sweeps']} sweeps, "
            f"{dock['robot_s']:.0f} s robot")


def _say(text: str) -> None:
    sys.stderr.write(text + "\n")
    sys.stderr.flush()


def _grasped(dock: dict[str, Any]) -> bool:
    return bool(dock["ok"] and dock["held"])


def summarize(raw: dict[str, Any], out_dir: Path) -> Experiment:
    """The report's view: per condition, grasped by the third sequence, the sequence of the
    first grasp, training from the start pose and the dock after it."""
    from bench.results import Experiment, seeds_text

    rows = raw["conditions"]
    scenes = sorted({int(r["scene"]) for r in rows})
    exp = Experiment(KEY, "Adaptation after a reconfiguration: lenses, forearm, camera position", "3", scenes)
    exp.basis = (f"{seeds_text(scenes, 'scene')} per condition, {raw['sequences']} docks in a row after the change, "
                 "then training from the start pose and one dock; a figure is over the scenes")
    exp.over = f"{seeds_text(scenes, 'scene')} per condition"
    for name in dict.fromkeys(r["name"] for r in rows):
        mine = [r for r in rows if r["name"] == name]
        over = f"{len(mine)} scene(s) × {raw['sequences']} docks"
        firsts = [r["docks"][:3] for r in mine]
        exp.add(f"{name}: grasped by the third sequence", [1.0 if any(map(_grasped, f)) else 0.0 for f in firsts],
                "fraction", headline=True, seeds=[int(r["scene"]) for r in mine], over=over)
        first = [next((k + 1 for k, d in enumerate(r["docks"]) if _grasped(d)), None) for r in mine]
        exp.add(f"{name}: sequence of the first grasp", first, "sequence", seeds=[int(r["scene"]) for r in mine],
                note=f"{sum(1 for v in first if v is None)} scene(s) with no grasp" if None in first else "",
                over=over)
        exp.add(f"{name}: grasped, all docks after the change",
                [1.0 if _grasped(d) else 0.0 for r in mine for d in r["docks"]], "fraction",
                seeds=[int(r["scene"]) for r in mine], over=over)
        exp.add(f"{name}: train from the start pose, then one dock, grasped",
                [1.0 if r["train"]["ok"] and _grasped(r["dock_after_train"]) else 0.0 for r in mine], "fraction",
                headline=True, seeds=[int(r["scene"]) for r in mine], over=f"{len(mine)} scene(s)")
        exp.add(f"{name}: training from the start pose, robot time", [r["train"]["robot_s"] / 60.0 for r in mine],
                "min", seeds=[int(r["scene"]) for r in mine])
        sweeps = [d["sweeps"] for r in mine for d in r["docks"]]
        exp.add(f"{name}: re-learning sweeps per dock after the change", sweeps, "sweeps",
                seeds=[int(r["scene"]) for r in mine])
    failed = [f"{r['name']}, scene {r['scene']}, sequence {k + 1}: {d['reason'] or 'not held'}"
              for r in rows for k, d in enumerate(r["docks"]) if not _grasped(d)]
    failed += [f"{r['name']}, scene {r['scene']}, training: {r['train']['reason']}" for r in rows
               if not r["train"]["ok"]]
    failed += [f"{r['name']}, scene {r['scene']}, dock after training: {r['dock_after_train']['reason'] or 'not held'}"
               for r in rows if not _grasped(r["dock_after_train"])]
    if failed:
        exp.notes.append("Failed: " + "; ".join(failed) + ".")
    exp.notes.append("The changes: " + "; ".join(f"{name}: {what}" for name, (what, _c, _a) in CONDITIONS.items())
                     + ". Each is made after training, unknown to the controller; its controller learns online on "
                     "its own copy of the trained store.")
    exp.notes.append(f"Rig time scale {raw.get('time_scale', TIME_SCALE):g} (robot times at 10 count the host's and "
                     "the lines' wall time ten times over: bench.realtime).")
    return exp


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.reconfiguration", description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help=f"scene {QUICK_SCENES[0]} only (full: {list(SCENES)})")
    parser.add_argument("--scenes", type=int, nargs="+", help="these near-side scene seeds instead")
    parser.add_argument("--sequences", type=int, default=SEQUENCES, help="docks in a row after the change")
    parser.add_argument("--conditions", nargs="+", choices=list(CONDITIONS), default=list(CONDITIONS))
    parser.add_argument("--out", type=Path, default=Path("bench/out"))
    parser.add_argument("--data-dir", type=Path, help="the shared store (default: OUT/store)")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    scenes = args.scenes or list(QUICK_SCENES if args.quick else SCENES)
    raw = run(scenes, args.sequences, args.data_dir or args.out / "store", args.conditions, args.quick)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / f"{KEY}.json").write_text(json.dumps(raw, indent=2, default=str))
    for row in raw["conditions"]:
        grasped = [_grasped(d) for d in row["docks"]]
        sys.stdout.write(f"{row['name']:>16}, scene {row['scene']}: grasped {grasped}; train "
                         f"{'ok' if row['train']['ok'] else 'FAILED (' + row['train']['reason'] + ')'}; dock after "
                         f"training {'grasped' if _grasped(row['dock_after_train']) else 'FAILED'}\n")
    sys.stdout.write(f"wall time {raw['wall_s']:.0f} s; written: {args.out / (KEY + '.json')}\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
