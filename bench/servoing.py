"""Servoing bench (issue 5, "Peers on the same scenes"): uncalibrated image-based visual
servoing of the arm's three joints with an online Jacobian estimate (Broyden), beside
NOVICE's reach-then-adjust, on the reaching experiment's scenes.

Run ``python -m bench.servoing [--quick] [--out DIR] [--data-dir STORE]``; writes
``DIR/servoing.json`` and prints a table. Nothing is asserted.

How it is measured
------------------
* The scene: ``bench.reaching.Session`` (standard scene, robot docked 950 mm from the table,
  rig time scale 10, the real drivers and ``noviced.vision``), target placements from
  ``bench.reaching.find_placements`` (image regions of the reachable table area).
* NOVICE: the trained networks from the shared store (``bench.common.ensure_trained``,
  loaded from a private copy, ``learn=False``): ``Skills.reach()`` (the network's first reach
  from the parked posture), then ``Skills.adjust(target)`` with the heuristic (paper eq. 8)
  and its Jacobian-probing fallback, exactly as the controller calls it.
* The servo (``BroydenServo`` below; it uses only the robot's vision: ``robot.look()``,
  ``noviced.training.target_vector`` / ``gripper_vector``, ``noviced.skills.reaching_error`` and
  ``raised``):
  the target's image vector (uL, vL, uR, vR) is looked at once. If the gripper is out of view
  (the parked posture hides it) the arm is lifted (shoulder up, elbow down by
  ``ControllerConfig.raise_deg``) and moved to a fixed ready posture, the middle of the
  controller's joint bounds; if it is in view it is lifted the same way first, so the probes
  never push a target the fingers stand around. Then three exploratory moves,
  one joint at a time by ``EXPLORE_DEG`` each, chained (each from the posture the last one
  left; the other sign if a move leaves the arm's limits or loses the gripper), give the
  initial 4x3 image Jacobian column by column; each iteration then takes the damped least
  squares step ``dq = (J'J + lambda^2 I)^-1 J' (t - s)`` (clipped to a trust radius that halves
  after a move that did not help and regrows after one that did), looks, and updates J by
  Broyden's rank-one rule. The goal is first a hover point ``HOVER_PX`` above the target in
  both images (rows; to within twice the threshold), then the target itself: the gripper comes
  down onto the target, as NOVICE's reach arrives from above, instead of sweeping into it.
  A move that loses the gripper from view is undone (one more move) and the radius halved
  (more than ``MAX_LOST`` such moves in a row: "gripper lost from view"); a step leaving the
  arm's limits is shortened three times, then the run fails "joint limits". Stop: error under
  ``SERVO_THRESHOLD_PX`` or after ``MAX_MOVES`` moves; the arm is left at
  the best posture seen (a move back if needed).
* Starts: "parked" (the arm's park posture, where the reach starts; the gripper is out of both
  views there, so the servo's first move is to a fixed ready posture, the middle of the
  controller's joint bounds, counted as a move) and "rough" (the posture
  of NOVICE's first reach on that placement, put there by the bench from above as the reach
  does; those moves are not counted). NOVICE from parked counts the reach's motions; NOVICE
  from the rough start is the same run counted from after the reach (its adjusting alone).
* The servo from the rough start is judged (mm, true px, target pushed) against the target as
  it stands once the arm is at the rough start (NOVICE's reach can push it: ``start_pushed_mm``).
* Moves: arm motions commanded (``Robot.set_arm`` calls, counted by wrapping the robot
  object), the servo's lift / ready, exploratory, undo and return-to-best motions included. The reach counts its
  motions too (from above, then down: 2).
* Errors: px (vision) = ``reaching_error`` of the gripper seen against the target seen before
  the run; px (true) = the same from the rig's true image points; mm = rig truth grasp point
  to the target's centre as placed. Per move, the error after that move (vision px when the
  gripper is seen) gives the curves; finals are measured at the posture the arm is left in.
* Failures are counted, never dropped: "gripper not seen at start", "gripper lost from view",
  "joint limits", "target out of reach" (NOVICE's reach refused), not converged in N moves.
* Collisions: the arm stops on contact (the rig's collision stop). NOVICE's skills handle their
  own stops (lift clear, carry on); the servo treats a move that ends in one like a move that
  loses the gripper: acknowledged (``arm.clear_faults()``), undone, the trust radius halved
  (``collision_stops``). Every collision of a run is recorded from rig truth (``collisions``)
  and reported per run; any other stop is acknowledged and ends the run.
* Camera perturbation: left camera 4 deg about y, right 4 deg about x (``rig.rotate_camera``),
  everything above repeated, ``rig.reset_cameras()`` after. NOVICE does not re-learn here
  (``learn=False``: its first reach uses the networks trained before the knock); the servo
  has nothing to re-learn.

Output ``servoing.json``: bench, schema, units, quick, started_utc, wall_time_s, seeds,
threshold_px, max_moves, explore_deg, regions, placements, perturbation, store,
runs: [{condition: "clean" | "camera", start: "parked" | "rough", method: "broyden servo" |
"novice", region, ok, reason, converged, moves, moves_to_threshold, explore_moves,
final_px, final_px_true, final_mm, target_displaced_mm, curve: [{move, px, px_true, mm}],
wall_s}].
"""

from __future__ import annotations

import argparse
import datetime as _dt
import json
import math
import os
import statistics
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

if __package__ in (None, ""):  # run as a script: make the repository importable
    sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import numpy as np

KEY = "servoing"
SERVO = "broyden servo"
NOVICE = "novice"
METHODS = (SERVO, NOVICE)
STARTS = ("parked", "rough")
CONDITIONS = ("clean", "camera")
QUICK_REGIONS = ("centre", "left", "right")
EXPLORE_DEG = 2.0  # each exploratory joint move
DAMPING = 1.0  # lambda of the damped least-squares step (px per deg scale)
MAX_STEP_DEG = 8.0  # trust radius at the start (largest joint change of a step)
# The servo's stopping error, paper eq. 1 in px: the controller's reach threshold before its
# thresholds became millimetres at the gripper (NOVICE's adjust stops at adjust_threshold_mm).
SERVO_THRESHOLD_PX = 4.0
MIN_STEP_DEG = 0.25
MAX_MOVES = 25
HOVER_PX = 12.0  # the first goal: this far above the target in both images (rows), then down onto it
MAX_LOST = 3  # consecutive moves that lose the gripper from view before the servo gives up
PERTURBATION: dict[str, dict[str, Any]] = {"left": {"axis": "y", "deg": 4.0}, "right": {"axis": "x", "deg": 4.0}}
SIDES = ("left", "right")

_T0 = time.monotonic()


def say(message: str) -> None:
    sys.stderr.write(f"[servoing {time.monotonic() - _T0:6.0f} s] {message}\n")
    sys.stderr.flush()


# -- the servo -------------------------------------------------------------------------------------

class BroydenServo:
    """Uncalibrated image-based visual servoing of (rotor, shoulder, elbow) on the stereo image
    vector of the gripper, with a Broyden-updated Jacobian (see the module doc)."""

    def __init__(self, robot: Any, threshold_px: float, max_moves: int = MAX_MOVES,
                 explore_deg: float = EXPLORE_DEG, damping: float = DAMPING, max_step_deg: float = MAX_STEP_DEG,
                 observe: Callable[[int], None] | None = None, ready: list[float] | None = None,
                 hover_px: float = HOVER_PX) -> None:
        self.robot = robot
        self.threshold = threshold_px
        self.max_moves = max_moves
        self.explore = explore_deg
        self.damping = damping
        self.max_step = max_step_deg
        self.hover_px = hover_px
        self.observe = observe or (lambda move: None)  # the bench's hook after each look (judging only)
        self.moves = 0
        self.collision_stops = 0  # moves ended by the arm's collision stop (each undone, like a lost gripper)
        # Where to go first when the gripper is not in view (the parked posture hides it):
        # a fixed posture, the middle of the controller's joint bounds unless given.
        self.ready = ready if ready is not None else [(lo + hi) / 2.0 for lo, hi in robot.config.bounds()]

    def _gripper(self) -> list[float] | None:
        from noviced.training import gripper_vector
        seen = gripper_vector(self.robot.look())
        self.observe(self.moves)
        return seen

    def _move(self, joints: list[float]) -> bool:
        """One arm motion; False if a collision stop ended it (acknowledged, as the servo's
        operator would: the arm stays where it touched, and the caller undoes the move)."""
        from drivers import ArmCollision

        self.moves += 1
        try:
            self.robot.set_arm(joints)
        except ArmCollision:
            self.robot.arm.clear_faults()
            self.collision_stops += 1
            return False
        return True

    def run(self, target: list[float]) -> dict[str, Any]:
        from noviced.skills import raised, reaching_error
        cfg = self.robot.config
        q = [float(v) for v in self.robot.arm_joints3()]
        s = self._gripper()
        out: dict[str, Any] = {"ok": False, "reason": "", "errors_px": [], "explore_moves": 0, "ready_move": False,
                               "lift_move": False}
        if s is None and self.ready and self.robot.posture_allowed(self.ready):
            # Out of view: lift first (as the reach arrives, never sweeping low across the table), then ready.
            lifted = raised(q, cfg.raise_deg)
            if self.robot.posture_allowed(lifted):
                self._move(lifted)
            q = [float(v) for v in self.ready]
            self._move(q)
            out["ready_move"] = True
            s = self._gripper()
        elif s is not None and self.hover_px > 0:
            # Seen, maybe low at the target: lift before exploring, so the probes do not push it.
            lifted = raised(q, cfg.raise_deg)
            if self.robot.posture_allowed(lifted):
                self._move(lifted)
                seen = self._gripper()
                if seen is not None:
                    q, s = lifted, seen
                    out["lift_move"] = True
                else:
                    self._move(q)
        if s is None:
            out["reason"] = "gripper not seen at start"
            return out
        t = np.asarray(target, float)
        errors = [reaching_error(s, target)]
        best = (errors[0], list(q), list(s))
        before_explore = self.moves
        # Exploration: one chained move per joint gives J column by column.
        columns = []
        for k in range(3):
            column, tried = None, False
            for sign in (1.0, -1.0):
                probe = list(q)
                probe[k] += sign * self.explore
                if not self.robot.posture_allowed(probe):
                    continue
                tried = True
                seen = self._gripper() if self._move(probe) else None
                if seen is None:
                    self._move(q)  # undo (lost from view, or stopped on a collision): back where it was seen
                    continue
                column = (np.subtract(seen, s)) / (sign * self.explore)
                q, s = probe, seen
                errors.append(reaching_error(s, target))
                if errors[-1] < best[0]:
                    best = (errors[-1], list(q), list(s))
                break
            if column is None:
                out.update(reason="gripper lost from view" if tried else "joint limits", errors_px=errors)
                return self._finish(out, best, q, target)
            columns.append(column)
        out["explore_moves"] = self.moves - before_explore
        J = np.stack(columns, axis=1)
        radius, lost = self.max_step, 0
        # Two goals: hover above the target in both images (rows smaller by hover_px), then the target.
        hover = t - np.array([0.0, self.hover_px, 0.0, self.hover_px])
        goals = [(hover, 2.0 * self.threshold)] if self.hover_px > 0 else []
        goals.append((t, self.threshold))
        phase = 0
        goal, tolerance = goals[0]
        held = reaching_error(s, goal.tolist())  # best error to the current goal
        while self.moves < self.max_moves:
            if held <= tolerance:
                if phase + 1 == len(goals):
                    break
                phase += 1
                goal, tolerance = goals[phase]
                held = reaching_error(s, goal.tolist())
                radius = self.max_step
                continue
            e = goal - np.asarray(s)
            dq = np.linalg.solve(J.T @ J + self.damping ** 2 * np.eye(3), J.T @ e)
            norm = float(np.max(np.abs(dq)))
            if norm > radius:
                dq *= radius / norm
            proposed = [c + float(d) for c, d in zip(q, dq)]
            for _ in range(3):
                if self.robot.posture_allowed(proposed):
                    break
                proposed = [(c + p) / 2.0 for c, p in zip(q, proposed)]
            else:
                out.update(reason="joint limits", errors_px=errors)
                return self._finish(out, best, q, target)
            seen = self._gripper() if self._move(proposed) else None
            if seen is None:  # lost from view, or the move met the table: undone the same way
                lost += 1
                if lost > MAX_LOST or self.moves >= self.max_moves:
                    out.update(reason="gripper lost from view", errors_px=errors)
                    return self._finish(out, best, proposed, target)
                self._move(q)
                radius = max(radius / 2.0, MIN_STEP_DEG)
                continue
            lost = 0
            delta = np.subtract(proposed, q)
            moved = np.subtract(seen, s)
            if float(delta @ delta) > 1e-12:
                J = J + np.outer(moved - J @ delta, delta) / float(delta @ delta)
            errors.append(reaching_error(seen, target))
            if errors[-1] < best[0]:
                best = (errors[-1], list(proposed), list(seen))
            to_goal = reaching_error(seen, goal.tolist())
            if to_goal < held:
                held = to_goal
                radius = min(radius * 1.5, self.max_step)
            else:
                radius = max(radius / 2.0, MIN_STEP_DEG)
            q, s = proposed, seen
        out["errors_px"] = errors
        out["ok"] = best[0] <= self.threshold
        out["reason"] = "" if out["ok"] else f"not under {self.threshold:g} px in {self.max_moves} moves"
        return self._finish(out, best, q, target)

    def _finish(self, out: dict[str, Any], best: tuple[float, list[float], list[float]],
                current: list[float], target: list[float]) -> dict[str, Any]:
        if list(best[1]) != list(current):
            self._move(best[1])
            self._gripper()
        out.update(moves=self.moves, best_error_px=best[0], joints_deg=best[1], collision_stops=self.collision_stops)
        return out


# -- measuring ---------------------------------------------------------------------------------------

class Meter:
    """Counts the robot's arm motions and judges each look against the rig's truth (the
    robot's decisions never see it)."""

    def __init__(self, session: Any) -> None:
        self.session = session
        self.moves = 0
        self.curve: list[dict[str, Any]] = []
        self.before: dict[str, Any] | None = None
        self.target: list[float] | None = None
        self.counting = False
        robot = session.robot
        set_arm = robot.set_arm

        def counted(joints: Any) -> None:
            set_arm(joints)
            if self.counting:
                self.moves += 1
        robot.set_arm = counted

    def start(self, before: dict[str, Any], target: list[float]) -> None:
        self.moves, self.curve, self.before, self.target, self.counting = 0, [], before, target, True

    def judge(self, seen: list[float] | None = None, move: int | None = None) -> dict[str, Any]:
        from noviced.skills import reaching_error
        assert self.before is not None and self.target is not None
        truth = self.session.rig.truth()
        was = self.before["image"]
        image = truth["image"]
        px_true = None
        if all(image[s]["gripper"] is not None and was[s]["target"] is not None for s in SIDES):
            px_true = float(reaching_error([*image["left"]["gripper"], *image["right"]["gripper"]],
                                           [*was["left"]["target"], *was["right"]["target"]]))
        return {"move": self.moves if move is None else move,
                "px": None if seen is None else float(reaching_error(seen, self.target)), "px_true": px_true,
                "mm": float(math.dist(truth["arm"]["grasp_point_mm"], self.before["target"]["position_mm"]))}

    def record(self, seen: list[float] | None) -> None:
        if self.counting:
            self.curve.append(self.judge(seen))


def _finals(meter: Meter, run: dict[str, Any], best_px: float | None, threshold: float) -> None:
    final = meter.judge(None)
    run["final_px"] = None if best_px is None else round(float(best_px), 3)
    run["final_px_true"] = final["px_true"]
    run["final_mm"] = final["mm"]
    now = meter.session.rig.truth()["target"]["position_mm"]
    assert meter.before is not None  # set by start()
    run["target_displaced_mm"] = float(math.dist(now, meter.before["target"]["position_mm"]))
    held = math.inf
    for point in run["curve"]:
        if point["px"] is not None:
            held = min(held, point["px"])
            if held <= threshold and run.get("moves_to_threshold") is None:
                run["moves_to_threshold"] = point["move"]


def _blank(**fields: Any) -> dict[str, Any]:
    run = {"ok": False, "reason": "", "converged": False, "moves": None, "moves_to_threshold": None,
           "explore_moves": None, "final_px": None, "final_px_true": None, "final_mm": None,
           "target_displaced_mm": None, "curve": []}
    run.update(fields)
    return run


def run_novice(session: Any, skills: Any, meter: Meter, place: tuple[float, float], threshold: float,
               labels: dict[str, Any]) -> tuple[list[dict[str, Any]], list[float] | None]:
    """Reach + adjust once; two runs: counted from parked, and from after the reach (rough)."""
    from bench.common import acknowledge_stop, take_collisions
    from drivers import DriverError
    from noviced.training import target_vector
    started = time.monotonic()
    before = session.place_target(place)
    take_collisions(session.rig)  # placing the target (parking) is not the run's
    target = target_vector(session.robot.look())
    parked = _blank(method=NOVICE, start="parked", **labels)
    rough = _blank(method=NOVICE, start="rough", **labels)
    if target is None:
        for r in (parked, rough):
            r["reason"] = "target not seen in both images"
        return [parked, rough], None
    meter.start(before, target)
    observe = skills._observe_gripper

    def watched(joints: list[float]) -> list[float] | None:
        seen = observe(joints)
        meter.record(seen)
        return seen
    skills._observe_gripper = watched
    reach_joints = None
    reach_moves: int | None = None
    try:
        reach = skills.reach()
        reach_moves = meter.moves
        reach_joints = reach.data.get("joints_deg") if reach.ok or "gripper" in reach.reason else None
        if not reach.ok:
            for r in (parked, rough):
                r["reason"] = reach.reason
            if reach_moves:
                parked["moves"] = reach_moves
                parked["curve"] = list(meter.curve)
                _finals(meter, parked, None, threshold)
            parked["collisions"] = take_collisions(session.rig)
            return [parked, rough], reach_joints
        adjust = skills.adjust(target)
        ok, reason = adjust.ok, adjust.reason
    except DriverError as exc:
        stop = acknowledge_stop(session.robot, exc)
        ok, reason, adjust = False, f"{'collision stop' if stop else 'device error'}: {exc}", None
        if reach_moves is None:
            reach_moves = meter.moves
    finally:
        skills._observe_gripper = observe
        meter.counting = False
    collisions = take_collisions(session.rig)  # rig truth: the reach's and the adjusting's (all counted once)
    parked["collisions"], rough["collisions"] = collisions, []
    best = None if adjust is None else adjust.data.get("best_error_px")
    assert reach_moves is not None  # set by the try block, or by its except
    for r, offset in ((parked, 0), (rough, reach_moves)):
        r.update(ok=ok, reason=reason if ok else _reason(reason), converged=ok, moves=meter.moves - offset,
                 explore_moves=3 * int(adjust.data.get("probes", 0) / 3) if adjust is not None else None,
                 curve=[dict(p, move=p["move"] - offset) for p in meter.curve if p["move"] >= offset])
        _finals(meter, r, best, threshold)
        r["wall_s"] = round(time.monotonic() - started, 2)
    return [parked, rough], reach_joints


def _reason(reason: str) -> str:
    if "limits" in reason:
        return "joint limits"
    if "not seen" in reason or "lost" in reason:
        return "gripper lost from view"
    return reason


def run_servo(session: Any, meter: Meter, place: tuple[float, float], start: str, threshold: float,
              rough_joints: list[float] | None, labels: dict[str, Any]) -> dict[str, Any]:
    from bench.common import acknowledge_stop, take_collisions
    from drivers import DriverError
    from noviced.skills import raised
    from noviced.training import target_vector
    started = time.monotonic()
    run = _blank(method=SERVO, start=start, **labels)
    before = session.place_target(place)  # parks the arm, gripper open
    take_collisions(session.rig)  # placing the target (parking) is not the run's
    robot = session.robot
    if start == "rough":
        if rough_joints is None:
            run["reason"] = "no rough start (NOVICE's reach refused)"
            return run
        above = raised(rough_joints, robot.config.raise_deg)
        stopped = robot.set_arm_until_contact(above) if robot.posture_allowed(above) else None
        if stopped is None:
            stopped = robot.set_arm_until_contact(list(rough_joints))
        if stopped is not None:  # the bench's own placing met something: the servo starts where it stopped
            run["start_contact"] = True
        run["start_collisions"] = take_collisions(session.rig)  # the bench's, not the servo's
        session.shown()
        placed = before["target"]["position_mm"]
        before = session.rig.truth()  # judged against the target as it stands at the rough start
        run["start_pushed_mm"] = float(math.dist(before["target"]["position_mm"], placed))
    target = target_vector(robot.look())
    if target is None:
        run["reason"] = "target not seen in both images"
        return run
    meter.start(before, target)
    servo = BroydenServo(robot, threshold)
    from noviced.training import gripper_vector
    look = robot.look

    def watched_look() -> Any:
        features = look()
        meter.record(gripper_vector(features))
        return features
    robot.look = watched_look
    try:
        result = servo.run(target)
    except DriverError as exc:
        stop = acknowledge_stop(robot, exc)
        result = {"ok": False, "reason": f"{'collision stop' if stop else 'device error'}: {exc}",
                  "moves": servo.moves, "best_error_px": None}
    finally:
        robot.look = look
        meter.counting = False
    run["collisions"] = take_collisions(session.rig)  # rig truth, the servo's own moves
    run["collision_stops"] = servo.collision_stops
    run.update(ok=bool(result["ok"]), reason=result["reason"], converged=bool(result["ok"]),
               moves=int(result.get("moves", servo.moves)), explore_moves=result.get("explore_moves"),
               ready_move=result.get("ready_move"),
               curve=list(meter.curve))
    _finals(meter, run, result.get("best_error_px"), threshold)
    run["wall_s"] = round(time.monotonic() - started, 2)
    return run


def run(quick: bool, out_dir: Path, data_dir: Path, regions: tuple[str, ...]) -> dict[str, Any]:
    from bench.common import FINGERPRINT, copy_of, ensure_trained
    from bench.reaching import Session, find_placements
    from noviced.master import Controller
    from noviced.robot import ControllerConfig
    from noviced.skills import Skills

    started = time.monotonic()
    threshold = SERVO_THRESHOLD_PX
    say(f"shared store {data_dir} (trained now if empty)")
    cost = ensure_trained(data_dir)
    store = copy_of(data_dir)
    out: dict[str, Any] = {
        "bench": KEY, "schema": 1,
        "units": {"*_px / px": "px, paper eq. 1, mean of both images (vision unless *_true)",
                  "*_mm / mm": "mm, rig ground truth, grasp point to target centre as placed",
                  "moves / moves_to_threshold / explore_moves / move": "arm motions (Robot.set_arm calls)",
                  "*_s": "s (wall clock)", "*_deg": "deg"},
        "quick": quick, "started_utc": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
        "seeds": [0], "threshold_px": threshold, "max_moves": MAX_MOVES, "explore_deg": EXPLORE_DEG,
        "damping": DAMPING, "max_step_deg": MAX_STEP_DEG, "max_adjust_steps": ControllerConfig().max_adjust_steps,
        "adjust_threshold_mm": ControllerConfig().adjust_threshold_mm,
        "regions": list(regions), "perturbation": PERTURBATION,
        "store": {"dir": str(data_dir), "training_cost": {k: cost.get(k) for k in ("wall_s", "robot_s")}},
    }
    runs: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory(prefix="bench-servoing-") as tmp:
        session = Session(Path(tmp) / "rig")
        try:
            controller = Controller(session.robot, store, fingerprint=FINGERPRINT, seed=0, learn=False)
            if not controller.load():
                raise SystemExit(f"bench.servoing: no trained networks in {store}")
            skills = Skills(session.robot, controller.nets, learn=False)
            meter = Meter(session)
            placements = find_placements(session.rig, session.robot, regions)
            out["placements"] = placements
            for condition in CONDITIONS:
                if condition == "camera":
                    for side in SIDES:
                        session.rig.rotate_camera(side, PERTURBATION[side]["axis"], PERTURBATION[side]["deg"])
                try:
                    for region in regions:
                        place = tuple(placements[region]["table_mm"])
                        labels = {"condition": condition, "region": region}
                        novice, rough_joints = run_novice(session, skills, meter, place, threshold, labels)
                        batch = novice + [run_servo(session, meter, place, start, threshold, rough_joints, labels)
                                          for start in STARTS]
                        for r in batch:
                            runs.append(r)
                            say(_line(r))
                finally:
                    if condition == "camera":
                        session.rig.reset_cameras()
            session.robot.arm.open_gripper()
            session.robot.park()
        finally:
            session.close()
    out["runs"] = runs
    out["wall_time_s"] = round(time.monotonic() - started, 1)
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / f"{KEY}.json").write_text(json.dumps(out, indent=1) + "\n")
    return out


def _f(v: float | None) -> str:
    return "-" if v is None else f"{v:.1f}"


def _line(r: dict[str, Any]) -> str:
    return (f"{r['condition']:6s} {r['start']:6s} {r['method']:13s} {r['region']:12s} moves {r['moves']} "
            f"final {_f(r['final_px'])} px ({_f(r['final_px_true'])} true) {_f(r['final_mm'])} mm "
            f"{'ok' if r['ok'] else r['reason']}")


# -- the summary ---------------------------------------------------------------------------------------

def _group(raw: dict[str, Any], condition: str, start: str, method: str) -> list[dict[str, Any]]:
    return [r for r in raw["runs"] if r["condition"] == condition and r["start"] == start and r["method"] == method]


def rows(raw: dict[str, Any]) -> list[dict[str, Any]]:
    table = []
    for condition in CONDITIONS:
        for start in STARTS:
            for method in METHODS:
                mine = _group(raw, condition, start, method)
                if not mine:
                    continue

                def mean(key: str, only: list[dict[str, Any]] | None = None) -> float | None:
                    values = [r[key] for r in (mine if only is None else only) if r.get(key) is not None]  # noqa: B023 - called at once, within this iteration
                    return statistics.fmean(values) if values else None
                converged = [r for r in mine if r["converged"]]
                failures: dict[str, int] = {}
                for r in mine:
                    if not r["converged"]:
                        failures[r["reason"] or "?"] = failures.get(r["reason"] or "?", 0) + 1
                table.append({"condition": condition, "start": start, "method": method, "runs": len(mine),
                              "converged": len(converged), "moves_converged": mean("moves", converged),
                              "moves": mean("moves"), "final_px": mean("final_px"),
                              "final_px_true": mean("final_px_true"), "final_mm": mean("final_mm"),
                              "failures": failures})
    return table


def print_table(raw: dict[str, Any]) -> None:
    print(f"servoing: reach threshold {raw['threshold_px']} px, servo at most {raw['max_moves']} moves; "
          f"moves are arm motions (exploratory / probing ones included)")
    print(f"{'condition':9s} {'start':6s} {'method':13s} {'conv':>5s} {'moves(conv)':>11s} {'moves':>6s} "
          f"{'px':>6s} {'px true':>7s} {'mm':>6s}  failures")
    for row in rows(raw):
        print(f"{row['condition']:9s} {row['start']:6s} {row['method']:13s} {row['converged']:>2d}/{row['runs']:<2d} "
              f"{_f(row['moves_converged']):>11s} {_f(row['moves']):>6s} {_f(row['final_px']):>6s} "
              f"{_f(row['final_px_true']):>7s} {_f(row['final_mm']):>6s}  {row['failures'] or ''}")


def summarize(raw: dict[str, Any], out_dir: Path) -> Any:
    from bench.results import Experiment, collisions_with, seeds_text
    seeds = list(raw.get("seeds", [0]))
    exp = Experiment(key=KEY, title="Uncalibrated visual servoing (Broyden) beside NOVICE's reach + adjust",
                     paper_section="issue 5 peers (paper 5.3 set-up; no paper figure)", seeds=seeds,
                     wall_s=raw.get("wall_time_s"), source=f"{KEY}.json")
    placements = len(raw["regions"])
    exp.basis = (f"{seeds_text(seeds)} × {placements} placements: one run per placement, start, condition and "
                 "method; spread over the runs (moves over the converged ones only)")
    exp.over = f"{seeds_text(seeds)} × {placements} placements"
    where = {"clean": "", "camera": ", cameras knocked"}
    for condition in CONDITIONS:
        for start in STARTS:
            for method in METHODS:
                mine = _group(raw, condition, start, method)
                if not mine:
                    continue
                converged = [r for r in mine if r["converged"]]
                head = condition == "clean" and start == "parked"
                label = f"from {start}{where[condition]}"
                exp.add(f"moves to converge, {label}", [r["moves"] for r in converged], "moves", method=method,
                        headline=head, note="" if converged else "no run converged")
                exp.add(f"final error, {label}", [r["final_mm"] for r in mine], "mm", method=method,
                        headline=head or (condition == "camera" and start == "parked"))
                exp.add(f"final error, {label} (vision)", [r["final_px"] for r in mine], "px", method=method)
                exp.add(f"final error, {label} (true image points)", [r["final_px_true"] for r in mine], "px",
                        method=method)
                exp.add(f"target pushed, {label}", [r["target_displaced_mm"] for r in mine], "mm", method=method)
                exp.add(f"converged, {label}", [100.0 * len(converged) / len(mine)], "%", method=method)
                for reason in ("gripper lost from view", "joint limits"):
                    exp.add(f"failures: {reason}, {label}", [sum(1 for r in mine if r["reason"] == reason)],
                            "runs", method=method)
                # NOVICE's "rough" run is its parked run counted after the reach: its collisions are there.
                if any("collisions" in r for r in mine) and not (method == NOVICE and start == "rough"):
                    counts = [collisions_with(r.get("collisions")) for r in mine]
                    exp.add(f"arm collisions with the table or the platform per run, {label} (rig truth)", counts,
                            "collisions", method=method, note=f"{sum(counts)} in {len(mine)} runs")
    exp.notes.append(f"Same placements as bench.reaching (find_placements; regions {', '.join(raw['regions'])}); "
                     f"robot docked; the servo stops at {raw['threshold_px']} px of paper eq. 1"
                     + (f", NOVICE's adjust at {raw['adjust_threshold_mm']:g} mm at the gripper (the pads size the "
                        "pixels). " if "adjust_threshold_mm" in raw else ". ")
                     + "Moves are arm motions: the servo's 3 exploratory moves and undo/return-to-best motions "
                     "included; NOVICE from parked counts its reach (2 motions: above, then down) and adjust's "
                     "probes and returns; 'from rough' is the same NOVICE run counted after the reach, the servo "
                     "started at NOVICE's first-reach posture.")
    exp.notes.append(f"Servo: damped least squares (lambda {raw.get('damping', DAMPING)}), Broyden rank-one updates, "
                     f"trust radius {raw.get('max_step_deg', MAX_STEP_DEG)} deg halving on no progress, at most "
                     f"{raw['max_moves']} moves; NOVICE's adjust stops after {raw.get('max_adjust_steps', 8)} "
                     "corrections, so their move budgets differ. Camera knock: left 4 deg about y, right 4 deg "
                     "about x; NOVICE does not re-learn (learn=False), the servo needs no learning. Final errors "
                     "are means over all runs (failed ones at the posture they stopped in); moves over converged runs.")
    exp.notes.append("The parked posture hides the gripper from both cameras, so from parked (and from any start "
                     "where it is not seen) the servo lifts the arm and moves to a fixed ready posture, the middle of "
                     "the controller's joint bounds (2 moves); where it is seen it lifts first (1 move) so its probes "
                     "do not push the target, and it servos to a hover point above the target before coming down. "
                     "The target is re-placed before every run; 'target pushed' is how far a run moved it. With "
                     "the cameras knocked NOVICE's first reach leaves the "
                     "gripper out of view, so its 'rough' start gives the servo that same detour and NOVICE's own "
                     "adjusting has nothing to start from (the controller would then run a re-learning sweep, "
                     "learn=True, measured in bench.adaptation, not here).")
    exp.notes.append("px to mm: convergence is judged in vision px (under the threshold), so the final mm carry the "
                     "rig's ~3 mm per px plus the grasp point's offset from the target centre; rig-truth px beside "
                     "vision px show where the vision's centroids mislead (pads partly hidden near the target).")
    exp.plots.append(_plot(raw, out_dir))
    return exp


def _series(runs: list[dict[str, Any]], key: str, best: bool) -> tuple[list[int], list[float]]:
    """Mean over runs of ``key`` after each move: the best so far (``best``) or the value at
    that move; a run that has stopped holds its last value."""
    top = max([p["move"] for r in runs for p in r["curve"]] or [-1])
    xs, ys = [], []
    for k in range(top + 1):
        values = []
        for r in runs:
            seen = [p[key] for p in r["curve"] if p["move"] <= k and p[key] is not None]
            if seen:
                values.append(min(seen) if best else seen[-1])
        if values:
            xs.append(k)
            ys.append(statistics.fmean(values))
    return xs, ys


def _plot(raw: dict[str, Any], out_dir: Path) -> str:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 2, figsize=(10, 6.6), sharex=True)
    styles = {(SERVO, "parked"): ("C0", "-"), (SERVO, "rough"): ("C0", "--"),
              (NOVICE, "parked"): ("C3", "-"), (NOVICE, "rough"): ("C3", "--")}
    for col, condition in enumerate(CONDITIONS):
        for row, (key, best) in enumerate((("px", True), ("mm", False))):
            ax = axes[row][col]
            for (method, start), (colour, dash) in styles.items():
                xs, ys = _series(_group(raw, condition, start, method), key, best)
                if xs:
                    ax.plot(xs, ys, color=colour, linestyle=dash, marker=".", label=f"{method}, from {start}")
            if key == "px":
                ax.axhline(raw["threshold_px"], color="k", linewidth=0.8, linestyle=":", label="reach threshold")
                ax.set_title("cameras as trained" if condition == "clean" else "cameras knocked (4 deg)")
            ax.set_yscale("log")
            ax.grid(alpha=0.3)
            if row == 1:
                ax.set_xlabel("arm moves")
    axes[0][0].set_ylabel("best error so far\n(px, vision, mean of runs)")
    axes[1][0].set_ylabel("error after the move\n(mm, rig truth, mean of runs)")
    axes[0][0].legend(fontsize=7)
    fig.tight_layout()
    name = f"{KEY}.png"
    fig.savefig(out_dir / name, dpi=110)
    plt.close(fig)
    return name


def main(argv: list[str] | None = None) -> int:
    from bench.reaching import REGIONS
    parser = argparse.ArgumentParser(prog="python -m bench.servoing", description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help=f"regions {', '.join(QUICK_REGIONS)}")
    parser.add_argument("--out", type=Path, default=Path(__file__).resolve().parent / "out")
    parser.add_argument("--data-dir", type=Path, default=None, help="the shared trained store (default OUT/store)")
    args = parser.parse_args(argv)
    regions = QUICK_REGIONS if args.quick else REGIONS
    raw = run(args.quick, args.out, args.data_dir or args.out / "store", regions)
    print_table(raw)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
