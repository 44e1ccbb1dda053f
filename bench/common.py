"""What the experiments share: the trained networks. Training all five from nothing takes
about one minute of wall time (10 of robot time at the rig's time scale 10; 3.5 at time
scale 1, where robot time is not inflated by the host: ``bench.realtime``), so one run of
``bench.report`` trains once into ``--data-dir`` (by default ``bench/out/store``) and every
experiment that needs trained networks loads a copy from there; ``ensure_trained`` trains
only when the directory holds none, and records what the training cost next to the store.

They also share how a dock's robot time is split by operation (``OperationClock``), and how a
collision stop of the arm is handled, as in a lab: the rig records every collision
(``take_collisions`` counts them per trial, from rig truth, for the report) and the arm holds
until the stop is acknowledged (``acknowledge_stop``). Nothing here makes
the rig forgive a collision.
"""

from __future__ import annotations

import atexit
import json
import logging
import shutil
import tempfile
import time
from pathlib import Path
from typing import Any

from noviced import config as configuration
from noviced.daemon import store_fingerprint
from noviced.master import Controller, TrainingPlan
from noviced.robot import open_robot
from noviced.store import NoStoredState, Store
from simrig.rig import Rig
from simrig.scene import Scene

log = logging.getLogger(__name__)

FINGERPRINT = store_fingerprint(configuration.default())  # what noviced itself would load
TRAINING_SEED = 1  # the scene the networks are trained on (the standard scene, robot facing the table)
COST_FILE = "training-cost.json"


def has_networks(data_dir: Path) -> bool:
    try:
        Store(data_dir, FINGERPRINT).load(FINGERPRINT)
    except NoStoredState:
        return False
    return True


def ensure_trained(data_dir: Path, plan: TrainingPlan | None = None, time_scale: float = 10.0) -> dict[str, Any]:
    """Networks trained from nothing in ``data_dir`` (trained now unless it holds some);
    returns the training's cost record (``COST_FILE`` beside the store)."""
    data_dir.mkdir(parents=True, exist_ok=True)
    cost_file = data_dir / COST_FILE
    if has_networks(data_dir) and cost_file.is_file():
        return json.loads(cost_file.read_text())
    plan = plan or TrainingPlan()
    procedures: dict[str, dict[str, float]] = {}
    with Rig(Scene.from_seed(TRAINING_SEED), time_scale=time_scale) as rig:
        with open_robot(rig.info(), speed_pct=100) as robot:
            with Controller(robot, data_dir, fingerprint=FINGERPRINT, seed=0) as controller:
                marks: dict[str, Any] = {"wall": time.monotonic(), "robot": rig.clock.now(), "procedure": None}

                def progress(procedure: str, done: int, wanted: int) -> None:
                    now_wall, now_robot = time.monotonic(), rig.clock.now()
                    if marks["procedure"] is not None:
                        spent = procedures.setdefault(str(marks["procedure"]), {"wall_s": 0.0, "robot_s": 0.0})
                        spent["wall_s"] += now_wall - float(marks["wall"])
                        spent["robot_s"] += now_robot - float(marks["robot"])
                    marks.update(wall=now_wall, robot=now_robot, procedure=procedure)

                started_wall, started_robot = time.monotonic(), rig.clock.now()
                log.info("training all five networks from nothing into %s", data_dir)
                reports = controller.train_all(plan, progress=progress)
                cost = {"wall_s": time.monotonic() - started_wall, "robot_s": rig.clock.now() - started_robot,
                        "time_scale": time_scale, "scene_seed": TRAINING_SEED,
                        "collecting": procedures, "reports": [vars(r) for r in reports],
                        # After the last sample: parking, fitting every network, saving.
                        "fitting_wall_s": time.monotonic() - float(marks["wall"]),
                        "plan": {"reaching": plan.reaching, "adjusting_perturbations": plan.adjusting_perturbations,
                                 "turning_rotations": plan.turning_rotations,
                                 "approaching": plan.approaching_headings * plan.approaching_per_heading,
                                 "train_steps": plan.train_steps}}
    cost_file.write_text(json.dumps(cost, indent=2, default=str))
    return cost


def copy_of(data_dir: Path) -> Path:
    """A private copy of a trained store (controllers save into their data directory),
    removed when the process exits."""
    target = Path(tempfile.mkdtemp(prefix="novice-bench-store-")) / "data"
    atexit.register(shutil.rmtree, target.parent, True)
    shutil.copytree(data_dir, target)
    return target


def take_collisions(rig: Any) -> list[dict[str, Any]]:
    """The arm collisions the rig recorded since the last call (rig truth: time, link, what it
    hit, depth), forgotten there so that the next call counts only new ones. Judging only: the
    robot's decisions never see them."""
    found = list(rig.collisions())
    rig.clear_collisions()
    return found


def acknowledge_stop(robot: Any, exc: BaseException) -> bool:
    """If ``exc`` is the arm's collision stop (``drivers.ArmCollision``), acknowledge it as an
    operator would (``arm.clear_faults()``; the arm stays where it stopped) and return True;
    False for anything else (left to the caller)."""
    from drivers import ArmCollision

    if not isinstance(exc, ArmCollision):
        return False
    log.warning("arm collision stop: %s (acknowledged)", exc)
    robot.arm.clear_faults()
    return True


class OperationClock:
    """Where a dock's robot time goes, as ``Controller.dock(on_step=...)``: each operation's
    record is made as it ends, so the rig's clock between one record and the next is that
    operation's (its looks, decisions and motions); what follows the last record is "after the
    last operation". ``spent`` sums the robot seconds by operation."""

    def __init__(self, clock: Any) -> None:
        self.clock = clock
        self.spent: dict[str, float] = {}
        self._mark = clock.now()

    def __call__(self, step: dict[str, Any]) -> None:
        now = self.clock.now()
        self.spent[step["operation"]] = self.spent.get(step["operation"], 0.0) + now - self._mark
        self._mark = now

    def finish(self) -> dict[str, float]:
        """The sums, rounded to 0.01 s, with the time since the last record."""
        self.spent["after the last operation"] = self.clock.now() - self._mark
        return {name: round(value, 2) for name, value in self.spent.items()}
