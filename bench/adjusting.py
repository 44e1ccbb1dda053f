"""Adjusting bench (issue 5, experiments 2 and 3): the heuristic (paper eq. 8) against the
adjusting network, error after each correction step,

* after corrupting the reaching network's training data by +-5 % (paper 5.4.3, Figure 9), and
* after turning the cameras, left 4 degrees about y and right 4 degrees about x, with online
  training off (paper 7, Figure 12).

Run ``python -m bench.adjusting [--quick] [--seeds N] [--out DIR] [--data-dir STORE]``.
Figures are measured and printed, nothing is asserted. ``DIR/adjusting.json`` holds the raw
measurements; ``summarize(raw, out_dir)`` is the report's view (``bench.report``).

How it is measured
------------------
* The networks: the shared trained store (``bench.common.ensure_trained(STORE)``, trained once
  when empty), loaded from a private copy with ``Controller(..., learn=False)``. The paper's
  reaching network for both figures had 10 samples, so the reaching set used here is the first
  ``REACH_SAMPLES`` = 10 of the store's 63 reaching samples in sweep-sequence (Halton index)
  order (``bench.reaching.halton_order``): the postures ``train_reaching(10)`` would visit.
  - Corrupted (Figure 9): "the reaching network training data was corrupted by randomly
    perturbing the joint angles corresponding to each training sample by +-5%" — each joint
    angle (rotor, shoulder, elbow) of each sample is multiplied by 1 + u, u uniform in
    [-0.05, 0.05], drawn per joint and sample (5 % of the angle's own value, in the rig's joint
    convention: so the rotor, near 0 deg, moves little, shoulder and elbow up to about 6 deg);
    an angle pushed past the reaching bounds is clipped to them (counted). The image sides of
    the samples are untouched. A fresh reaching net (as ``build_networks`` makes it, init seed
    16 + seed) is fitted to the corrupted set for ``TrainingPlan().train_steps["reaching"]``
    steps; a second one to the clean 10 for the reference first reach and for Figure 12.
  - Adjusting networks: fresh ones (``build_networks``, init seed 17 + seed), each from its own
    ``noviced.training.train_adjusting`` run of ``n / 2`` perturbations (two samples each, the
    mapping being reversible) of the 10 reaching postures (their true, commanded joints: the
    procedure is physical), fitted ``train_steps["adjusting"]`` steps. Sizes ``ADJUST_SIZES``
    = 10, 20, 40 samples: the paper's Figure 9 has three graphs whose sizes its text does not
    give; Figure 12's adjusting network had 20 samples, so Figure 12 here uses the 20-sample one.
    Collected with the robot carried ``training_backoff_mm`` back from the table (as the
    controller trains, and as ``bench.reaching`` does), then carried back.
* The scene: ``bench.reaching.Session`` (standard scene, robot docked 950 mm from the table,
  time scale 10, the real drivers and ``noviced.vision``), targets placed with
  ``rig.move_target`` at ``bench.reaching.find_placements``'s region positions (inside the
  reachable area, seen by both cameras, true grasp posture inside the bounds by the margin).
  The same placements serve both experiments; they are found before the cameras are turned.
* One run: target placed (arm parked, gripper open, fresh frame), one ``Skills.reach()`` with
  the reaching net under test (``learn=False``: nothing joins any set), then one
  ``Skills.adjust(target_px, method, threshold_px=THRESHOLD_PX)``: the paper's figures are image
  errors, so this bench stops at 4 px of paper eq. 1 (the controller's threshold before its
  thresholds became millimetres at the gripper), at most ``max_adjust_steps`` (8). The
  target is put back before every run; each method gets its own reach (the same net and
  target give the same first reach). When the reach leaves the gripper unseen (after the
  camera turn it lands beyond the target, low, the fingers at the table top) adjusting cannot
  start; the bench then raises that posture as the reach's own approach from above does
  (shoulder up, elbow down by ``raise_deg``, up to ``MAX_LIFTS`` times) until both cameras see
  the gripper, and both methods start there (``start`` says which). A raise that meets
  something ends in a collision stop, acknowledged (the run is then unmeasurable).
* Collisions: every arm collision of a run (reach, raise, adjusting) is recorded from rig
  truth (``bench.common.take_collisions``) and reported per run; a stop the skills do not
  handle themselves is acknowledged (``acknowledge_stop``) and ends that run.
* Per-step errors: ``Skills.adjust``'s result carries ``errors_px`` (the error after each
  correction it observed), which is what the summary's vision-px rows use; a step after which
  the gripper was not seen has no entry there. To also have millimetres and the rig's true
  image points per step, the bench wraps the skills object's gripper sighting
  (``_observe_gripper``) on its instance: each sighting is kept with ``rig.truth()`` at that
  moment (the robot's decisions never see it), and ``_probe_jacobian`` to mark sightings made
  while probing. The step sightings are checked against ``errors_px`` and ``steps``
  (``per_step_source`` says which was used).
  - error after step k: what the adjusting loop holds after k corrections — the best posture
    seen so far (the loop undoes a correction that made things worse and returns to the best
    at the end); step 0 is where adjusting starts (its own first look at the first reach's
    posture, or at the raised one). After the loop stops (under the threshold, out of
    steps, or gripper lost) the value is held: the arm stays there.
  - px: paper eq. 1 from ``noviced.vision``, mean of both images; px (true): the same from the
    rig's true image points (grasp point vs the target centre as placed); mm: the rig's grasp
    point (middle of the finger pads) to the target centre as placed.
  - ``Skills.adjust`` is the controller's loop, not only the paper's: after two corrections in
    a row that did not help it measures the local image Jacobian (three probe motions) and
    steps by least squares on it. Runs where that happened are counted (``jacobian_from_step``:
    the first correction made with it); up to then a run is the method's own map.
  - Unmeasurable runs are counted, never dropped: reach refused (target out of reach), target
    not seen, gripper not seen after the reach even when raised.
  - ``--quick``: one seed, three regions, adjusting nets of 20 and 40 samples (about 3 min
    once the store is trained); full: three seeds, the seven regions of ``bench.reaching``,
    10, 20 and 40 samples.

JSON (``"schema": 1``): bench, schema, units, quick, started_utc, wall_time_s, seeds [int],
regions [str], threshold_px, max_steps, reach_samples, adjust_sizes [samples],
camera_adjust_samples, corruption {fraction, how}, perturbation {left: {axis, deg}, right},
table_top_below_target_mm,
store {dir, training_cost}, placements {region: ...as bench.reaching},
training [{seed, subset_order, reach_postures_deg, clipped, corruption_deg {mean_abs, max_abs},
reaching_fit_rms_deg {clean, corrupted}, adjusting {samples: {perturbations, motions, rejected,
collect_s, train_s, fit_rms_deg}}}],
trials [{seed, experiment: "corrupted" | "camera" | "reference", method: "heuristic" |
"network" | "reach", adjust_samples, label, region, reach_ok, reach_reason, reach_px, reach_mm,
reach_below_target_mm, start ("reach" | "raised N deg" | null), adjust_ok, adjust_reason, steps,
probes, jacobian_from_step, errors_px, per_step_source,
step_px [vision, per step from 0, null where not seen], step_px_true, step_mm,
step_dz_mm [grasp point height above the target centre],
held_px, held_px_true, held_mm [the loop's held best per step from 0],
final_px, final_px_true, final_mm, steps_to_threshold, target_displaced_mm, wall_s}].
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
from typing import TYPE_CHECKING, Any, cast

if __package__ in (None, ""):  # run as a script: make the repository importable
    sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import numpy as np

from bench.common import FINGERPRINT, acknowledge_stop, copy_of, ensure_trained, take_collisions
from bench.reaching import DOCKED_X_MM, REGIONS, SIDES, Session, find_placements, halton_order
from drivers import DriverError
from noviced.master import Controller, TrainingPlan, build_networks
from noviced.nets import Network
from noviced.robot import ControllerConfig
from noviced.skills import HEURISTIC, NETWORK, Skills, raised, reaching_error
from noviced.training import TrainingError, gripper_vector, train_adjusting

if TYPE_CHECKING:
    from bench.results import Experiment

KEY = "adjusting"
REACH_SAMPLES = 10  # the paper's reaching set for Figures 9 and 12
ADJUST_SIZES = (10, 20, 40)  # adjusting samples (2 per perturbation); Figure 9's sizes are only in its plot
CAMERA_ADJUST_SAMPLES = 20  # Figure 12's adjusting network
CORRUPTION = 0.05  # +-5 % of each joint angle (paper 5.4.3)
# The paper's Figures 9 and 12 are image errors: stop at paper eq. 1's 4 px, as the controller
# did before its thresholds became millimetres at the gripper.
THRESHOLD_PX = 4.0
PERTURBATION: dict[str, dict[str, Any]] = {"left": {"axis": "y", "deg": 4.0}, "right": {"axis": "x", "deg": 4.0}}
QUICK_REGIONS = ("centre", "left", "right")
QUICK_SIZES = (20, 40)  # --quick: the largest and Figure 12's (collecting and running 10 too overruns 3 min)
MAX_LIFTS = 4  # raises of the first reach's posture tried when it leaves the gripper unseen
GRIPPER_HIDDEN = "gripper not seen after reaching"  # Skills.reach's reason
EXPERIMENTS = {"corrupted": "reaching data corrupted by ±5%", "camera": "cameras turned (L 4° about y, R 4° about x)"}

_T0 = time.monotonic()


def say(message: str) -> None:
    sys.stderr.write(f"[adjusting {time.monotonic() - _T0:6.0f} s] {message}\n")
    sys.stderr.flush()


def label_of(method: str, samples: int | None) -> str:
    if method == HEURISTIC:
        return "heuristic"
    if method == NETWORK:
        return f"network {samples}"
    return "reach only"


# -- the networks ----------------------------------------------------------------------------

def reaching_subset(store_net: Network, bounds: list[tuple[float, float]],
                    count: int) -> tuple[np.ndarray, np.ndarray, str]:
    """The first ``count`` of the store's reaching samples in sweep-sequence order."""
    x, y = store_net.training_set.x, store_net.training_set.y
    samples = [(list(map(float, a)), list(map(float, b))) for a, b in zip(x, y)]
    order = halton_order(samples, bounds)
    how = "halton index"
    if order is None:  # not the sweep's points (a topped-up set): insertion order
        order, how = [int(k) for k in np.argsort(store_net.training_set.stamps)], "insertion order"
    chosen = order[:count]
    return x[chosen], y[chosen], how


def corrupt(y: np.ndarray, rng: np.random.Generator, bounds: list[tuple[float, float]],
            fraction: float = CORRUPTION) -> tuple[np.ndarray, int]:
    """Each joint angle times 1 + u, u uniform in [-fraction, fraction]; clipped to the bounds."""
    perturbed = y * (1.0 + rng.uniform(-fraction, fraction, size=y.shape))
    lo, hi = np.array([b[0] for b in bounds]), np.array([b[1] for b in bounds])
    clipped = int(np.sum((perturbed < lo) | (perturbed > hi)))
    return np.clip(perturbed, lo, hi), clipped


def fit_reaching(robot: Any, seed: int, x: np.ndarray, y: np.ndarray, steps: int, rng_seed: int) -> Network:
    net = build_networks(robot, seed).reaching
    for a, b in zip(x, y):
        net.add(a, b, source="training")
    net.train(steps, np.random.default_rng(rng_seed))
    return net


def train_seed(session: Session, store_reaching: Network, seed: int, sizes: tuple[int, ...]
               ) -> tuple[dict[str, Any], dict[str, Any]]:
    """This seed's nets: clean and corrupted 10-sample reaching nets, one adjusting net per size."""
    robot = session.robot
    cfg, plan = robot.config, TrainingPlan()
    bounds = cfg.bounds()
    x, y, how = reaching_subset(store_reaching, bounds, REACH_SAMPLES)
    rng = np.random.default_rng(1000 * seed)
    y_bad, clipped = corrupt(y, rng, bounds)
    steps = plan.train_steps["reaching"]
    clean = fit_reaching(robot, seed, x, y, steps, 1000 * seed + 1)
    corrupted = fit_reaching(robot, seed, x, y_bad, steps, 1000 * seed + 2)
    change = np.abs(y_bad - y)
    info: dict[str, Any] = {
        "seed": seed, "subset_order": how, "reach_postures_deg": np.round(y, 2).tolist(), "clipped": clipped,
        "corruption_deg": {"mean_abs": round(float(change.mean()), 2), "max_abs": round(float(change.max()), 2)},
        "reaching_fit_rms_deg": {"clean": round(clean.error(), 3), "corrupted": round(corrupted.error(), 3),
                                 "corrupted_vs_clean_targets": round(corrupted.error(x, y), 3)},
        "adjusting": {}}
    adjusting: dict[int, Network] = {}
    session.carry_robot(DOCKED_X_MM - cfg.training_backoff_mm)
    try:
        for size in sizes:
            net = build_networks(robot, seed).adjusting
            t0 = time.monotonic()
            report = train_adjusting(robot, net, size // 2, np.random.default_rng(1000 * seed + 10 + size), y)
            collect_s = time.monotonic() - t0
            t1 = time.monotonic()
            net.train(plan.train_steps["adjusting"], np.random.default_rng(1000 * seed + 100 + size))
            info["adjusting"][str(size)] = {"perturbations": size // 2, "samples": len(net.training_set),
                                            "motions": report.motions, "rejected": dict(report.rejected),
                                            "skipped": dict(report.skipped),
                                            "collect_s": round(collect_s, 1),
                                            "train_s": round(time.monotonic() - t1, 1),
                                            "fit_rms_deg": round(net.error(), 3)}
            adjusting[size] = net
            say(f"seed {seed}: adjusting net {size} samples ({report.motions} moves, {collect_s:.0f} s)")
    finally:
        robot.park()
        session.carry_robot(DOCKED_X_MM)
    say(f"seed {seed}: reaching nets on {REACH_SAMPLES} samples ({how}); corruption mean |change| "
        f"{info['corruption_deg']['mean_abs']} deg, max {info['corruption_deg']['max_abs']} deg, {clipped} clipped")
    return {"clean": clean, "corrupted": corrupted, "adjusting": adjusting}, info


# -- watching the skills -------------------------------------------------------------------------

class Watch:
    """Every gripper sighting the skills make, with the rig's truth at that moment (to judge
    the run; the robot's decisions never see it), and which were made while probing."""

    def __init__(self, session: Session, skills: Skills) -> None:
        self.session = session
        self.records: list[dict[str, Any]] = []
        self.probing = False
        self.active = hasattr(skills, "_observe_gripper") and hasattr(skills, "_probe_jacobian")
        if not self.active:
            return
        observe: Callable[..., Any] = skills._observe_gripper
        probe: Callable[..., Any] = skills._probe_jacobian

        def watched_observe(joints: list[float]) -> list[float] | None:
            seen = observe(joints)
            truth = self.session.rig.truth()
            self.records.append({"seen": seen, "probe": self.probing, "grasp_mm": truth["arm"]["grasp_point_mm"],
                                 "image": {side: truth["image"][side]["gripper"] for side in SIDES}})
            return seen

        def watched_probe(joints: list[float], seen: list[float]) -> Any:
            self.probing = True
            self.records.append({"probe_start": True})
            try:
                return probe(joints, seen)
            finally:
                self.probing = False

        skills._observe_gripper = watched_observe  # type: ignore[method-assign]  # the bench watches the skill
        skills._probe_jacobian = watched_probe  # type: ignore[method-assign]  # (restored after the run)

    def clear(self) -> None:
        self.records = []


def _judge(record: dict[str, Any], target_px: list[float], before: dict[str, Any]) -> dict[str, float | None]:
    """Vision px, true px and mm of one sighting."""
    start = before["target"]["position_mm"]
    was = before["image"]
    seen = record.get("seen")
    true_px = None
    if all(record["image"][s] is not None and was[s]["target"] is not None for s in SIDES):
        true_px = reaching_error([*record["image"]["left"], *record["image"]["right"]],
                                 [*was["left"]["target"], *was["right"]["target"]])
    return {"px": None if seen is None else reaching_error(seen, target_px), "px_true": true_px,
            "mm": float(math.dist(record["grasp_mm"], start)), "dz_mm": float(record["grasp_mm"][2] - start[2])}


# -- one run ---------------------------------------------------------------------------------------

def run_once(session: Session, skills: Skills, watch: Watch, reacher: Network, adjuster: Network | None,
             method: str | None, place: tuple[float, float]) -> dict[str, Any]:
    """Place the target, reach, adjust (unless ``method`` is None); everything measured."""
    robot = session.robot
    started = time.monotonic()
    before = session.place_target(place)
    skills.nets.reaching = reacher
    if adjuster is not None:
        skills.nets.adjusting = adjuster
    run: dict[str, Any] = {"reach_ok": False, "reach_reason": "", "reach_px": None, "reach_mm": None,
                           "reach_below_target_mm": None, "start": None, "adjust_ok": None, "adjust_reason": "",
                           "steps": None, "probes": None, "jacobian_from_step": None, "errors_px": None,
                           "per_step_source": None, "step_px": [], "step_px_true": [], "step_mm": [],
                           "step_dz_mm": [], "held_px": [], "held_px_true": [], "held_mm": [], "final_px": None,
                           "final_px_true": None,
                           "final_mm": None, "steps_to_threshold": None, "target_displaced_mm": None}
    watch.clear()
    take_collisions(session.rig)  # placing the target (parking) is not the run's
    try:
        reach = skills.reach()
    except DriverError as exc:
        run["reach_reason"] = (f"collision stop: {exc}" if acknowledge_stop(robot, exc) else f"device error: {exc}")
        return _done(run, started, session)
    run["reach_ok"], run["reach_reason"] = reach.ok, reach.reason
    # Skills.reach sets target_px whenever it moved the arm: the only runs that read it below.
    target = cast("list[float]", reach.data.get("target_px"))
    joints = reach.data.get("joints_deg")
    if reach.ok or reach.reason == GRIPPER_HIDDEN:  # the arm moved: judge where it went
        grasp = session.rig.truth()["arm"]["grasp_point_mm"]
        start = before["target"]["position_mm"]
        run["reach_mm"] = float(math.dist(grasp, start))
        run["reach_below_target_mm"] = float(start[2] - grasp[2])
        if "error_px" in reach.data:
            run["reach_px"] = float(reach.data["error_px"])
    if method is None:  # the reference: the first reach alone
        sighting = next((r for r in reversed(watch.records) if "grasp_mm" in r), None)
        if reach.ok and sighting is not None:
            first = _judge(sighting, target, before)
            first["px"] = run["reach_px"]
            for key in ("px", "px_true", "mm"):
                run[f"step_{key}"].append(first[key])
                run[f"held_{key}"].append(first[key])
                run[f"final_{key}"] = first[key]
            run["start"] = "reach"
            run["steps_to_threshold"] = 0 if run["final_px"] <= THRESHOLD_PX else None
        return _done(run, started, session, before)
    run["reach_contact"] = bool(reach.data.get("contact"))
    if reach.ok:
        run["start"] = "reach"
    elif reach.reason == GRIPPER_HIDDEN and joints is not None:
        try:
            run["start"] = lift_into_view(robot, joints)
        except DriverError as exc:  # a camera that timed out while looking: this run is unmeasurable, counted
            acknowledge_stop(robot, exc)
            run["adjust_ok"], run["adjust_reason"] = False, f"device error while raising into view: {exc}"
    if run["start"] is None:
        return _done(run, started, session, before)
    watch.clear()
    try:
        adjust = skills.adjust(target, method, threshold_px=THRESHOLD_PX)
    except DriverError as exc:
        run["adjust_ok"] = False
        run["adjust_reason"] = (f"collision stop: {exc}" if acknowledge_stop(robot, exc) else f"device error: {exc}")
        return _done(run, started, session, before)
    data = adjust.data
    run.update(adjust_ok=adjust.ok, adjust_reason=adjust.reason, steps=int(data.get("steps", 0)),
               probes=int(data.get("probes", 0)), errors_px=[float(e) for e in data.get("errors_px", [])])
    if not run["errors_px"]:  # the gripper was not seen at the start after all
        return _done(run, started, session, before)
    _per_step(run, watch, target, before, THRESHOLD_PX)
    truth = session.rig.truth()
    run["final_px"] = float(data.get("best_error_px", min(run["errors_px"])))
    run["final_mm"] = float(math.dist(truth["arm"]["grasp_point_mm"], before["target"]["position_mm"]))
    image, was = truth["image"], before["image"]
    if all(image[s]["gripper"] is not None and was[s]["target"] is not None for s in SIDES):
        run["final_px_true"] = float(reaching_error([*image["left"]["gripper"], *image["right"]["gripper"]],
                                                    [*was["left"]["target"], *was["right"]["target"]]))
    return _done(run, started, session, before)


def lift_into_view(robot: Any, joints: list[float]) -> str | None:
    """When the first reach leaves the gripper unseen (beyond the target and under the table
    top, after the camera turn), the posture raised as the reach's own approach from above
    raises it (shoulder up, elbow down by ``raise_deg``), up to ``MAX_LIFTS`` times, until
    both cameras see the gripper: where adjusting starts then. None if it never shows."""
    lift = robot.config.raise_deg
    for m in range(1, MAX_LIFTS + 1):
        lifted = raised(joints, m * lift)
        if not robot.posture_allowed(lifted):
            break
        try:
            robot.set_arm(lifted)
        except DriverError as exc:
            if not acknowledge_stop(robot, exc):
                raise
            return None  # the raise met something: adjusting does not start (counted by the run)
        if gripper_vector(robot.look()) is not None:
            return f"raised {m * lift:g} deg"
    return None


def _per_step(run: dict[str, Any], watch: Watch, target: list[float], before: dict[str, Any],
              threshold: float) -> None:
    """Per-step errors and the loop's held best (step 0: adjusting's own first look), from the
    sightings (checked against the result's ``errors_px`` and ``steps``) or else from
    ``errors_px`` alone (vision px only)."""
    errors, steps = run["errors_px"], run["steps"]
    records = watch.records
    step_records: list[dict[str, Any]] = []
    jacobian_from = None
    probed = False
    initial = records[0] if records and "grasp_mm" in records[0] and not records[0]["probe"] else None
    for r in records[1:] if initial is not None else []:
        if r.get("probe_start"):
            probed = True
            continue
        if r["probe"]:
            continue
        step_records.append(r)
        if probed and jacobian_from is None:
            jacobian_from = len(step_records)
    seen_errors = [reaching_error(r["seen"], target) for r in step_records if r["seen"] is not None]
    # A correction refused for leaving the joint limits counts as a step but is never looked at.
    observed_steps = steps - (1 if run["adjust_reason"].startswith("correction leaves") else 0)
    consistent = (watch.active and initial is not None and len(step_records) == observed_steps
                  and len(seen_errors) + 1 == len(errors)
                  and all(abs(a - b) < 1e-6 for a, b in zip(seen_errors, errors[1:])))
    run["jacobian_from_step"] = jacobian_from if consistent else (None if not run["probes"] else -1)
    if consistent and initial is not None:  # (consistent implies a first sighting)
        run["per_step_source"] = "sightings"
        first = _judge(initial, target, before)
        first["px"] = float(errors[0])
        best = (float(errors[0]), first)
        for judged in [first] + [_judge(r, target, before) for r in step_records]:
            for key in ("px", "px_true", "mm", "dz_mm"):
                run[f"step_{key}"].append(judged[key])
            if judged["px"] is not None and judged["px"] < best[0]:
                best = (judged["px"], judged)
            run["held_px"].append(best[0])
            run["held_px_true"].append(best[1]["px_true"])
            run["held_mm"].append(best[1]["mm"])
    else:
        run["per_step_source"] = "errors_px"
        best_px = math.inf
        for e in errors:
            run["step_px"].append(float(e))
            best_px = min(best_px, float(e))
            run["held_px"].append(best_px)
    run["steps_to_threshold"] = next((k for k, e in enumerate(run["held_px"]) if e <= threshold), None)


def _done(run: dict[str, Any], started: float, session: Session | None = None,
          before: dict[str, Any] | None = None) -> dict[str, Any]:
    if session is not None:
        run["collisions"] = take_collisions(session.rig)  # rig truth, the reach's and the adjusting's
    if session is not None and before is not None:
        now = session.rig.truth()["target"]["position_mm"]
        run["target_displaced_mm"] = float(math.dist(now, before["target"]["position_mm"]))
    run["wall_s"] = round(time.monotonic() - started, 2)
    return run


# -- the experiment --------------------------------------------------------------------------------

def run(quick: bool, seeds: int, out_dir: Path, data_dir: Path, regions: tuple[str, ...],
        sizes: tuple[int, ...] = ADJUST_SIZES) -> dict[str, Any]:
    started = time.monotonic()
    cfg = ControllerConfig()
    if CAMERA_ADJUST_SAMPLES not in sizes:
        sizes = tuple(sorted({*sizes, CAMERA_ADJUST_SAMPLES}))
    say(f"shared store {data_dir} (trained now if empty)")
    cost = ensure_trained(data_dir)
    store = copy_of(data_dir)
    out: dict[str, Any] = {
        "bench": KEY, "schema": 1,
        "units": {"*_px / errors_px / held_px / step_px": "px, paper eq. 1, mean of both images (vision unless *_true)",
                  "*_mm": "mm, rig ground truth, grasp point to target centre as placed",
                  "steps / steps_to_threshold / jacobian_from_step": "correction steps", "*_s": "s (wall clock)",
                  "*_deg": "deg"},
        "quick": quick, "started_utc": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
        "seeds": list(range(seeds)), "regions": list(regions), "threshold_px": THRESHOLD_PX,
        "max_steps": cfg.max_adjust_steps, "reach_samples": REACH_SAMPLES, "adjust_sizes": list(sizes),
        "camera_adjust_samples": CAMERA_ADJUST_SAMPLES,
        "corruption": {"fraction": CORRUPTION, "how": "each joint angle of each reaching sample times 1 + u, "
                       "u uniform in [-0.05, 0.05] per joint and sample; clipped to the reaching bounds"},
        "perturbation": PERTURBATION,
        "table_top_below_target_mm": None,
        "store": {"dir": str(data_dir), "training_cost": {k: cost.get(k) for k in ("wall_s", "robot_s", "plan")}},
    }
    trials: list[dict[str, Any]] = []
    training: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory(prefix="bench-adjusting-") as tmp:
        session = Session(Path(tmp) / "rig")
        try:
            controller = Controller(session.robot, store, fingerprint=FINGERPRINT, seed=0, learn=False)
            if not controller.load():
                raise SystemExit(f"bench.adjusting: no trained networks in {store}")
            store_reaching = controller.nets.reaching
            skills = Skills(session.robot, controller.nets, learn=False)
            watch = Watch(session, skills)
            if not watch.active:
                say("warning: Skills has no _observe_gripper/_probe_jacobian: per-step errors from errors_px only")
            out["table_top_below_target_mm"] = session.rig.scene.target.height_mm / 2.0
            placements = find_placements(session.rig, session.robot, regions)
            out["placements"] = placements
            for seed in range(seeds):
                try:
                    nets, info = train_seed(session, store_reaching, seed, sizes)
                except TrainingError as exc:
                    say(f"seed {seed}: training failed: {exc}")
                    training.append({"seed": seed, "error": str(exc)})
                    continue
                training.append(info)
                plan: list[tuple[str, str | None, int | None, Network, Network | None]] = [
                    ("reference", None, None, nets["clean"], None),
                    ("corrupted", HEURISTIC, None, nets["corrupted"], None),
                    *[("corrupted", NETWORK, n, nets["corrupted"], nets["adjusting"][n]) for n in sizes]]
                camera_plan = [("camera", HEURISTIC, None, nets["clean"], None),
                               ("camera", NETWORK, CAMERA_ADJUST_SAMPLES, nets["clean"],
                                nets["adjusting"][CAMERA_ADJUST_SAMPLES])]
                for stage, runs in (("corrupted", plan), ("camera", camera_plan)):
                    if stage == "camera":
                        session.rig.rotate_camera("left", PERTURBATION["left"]["axis"], PERTURBATION["left"]["deg"])
                        session.rig.rotate_camera("right", PERTURBATION["right"]["axis"], PERTURBATION["right"]["deg"])
                    try:
                        for region in regions:
                            place = tuple(placements[region]["table_mm"])
                            for experiment, method, samples, reacher, adjuster in runs:
                                result = run_once(session, skills, watch, reacher, adjuster, method, place)
                                trial = {"seed": seed, "experiment": experiment, "method": method or "reach",
                                         "adjust_samples": samples, "label": label_of(method or "", samples),
                                         "region": region, **result}
                                trials.append(trial)
                                say(_line(trial))
                    finally:
                        if stage == "camera":
                            session.rig.reset_cameras()
                session.robot.arm.open_gripper()
                session.robot.park()
        finally:
            session.close()
    out["training"] = training
    out["trials"] = trials
    out["wall_time_s"] = round(time.monotonic() - started, 1)
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / f"{KEY}.json"
    path.write_text(json.dumps(out, indent=1) + "\n")
    out["_path"] = str(path)
    return out


def _line(t: dict[str, Any]) -> str:
    def f(v: float | None) -> str:
        return "-" if v is None else f"{v:.1f}"
    head = f"seed {t['seed']} {t['experiment']:9s} {t['label']:10s} {t['region']:12s}"
    if not t["held_px"]:
        return f"{head} {_why(t)}"
    held = " ".join(f(v) for v in t["held_px"])
    tail = "" if t["method"] == "reach" else f" -> {'ok' if t['adjust_ok'] else t['adjust_reason']}"
    start = "" if t["start"] in (None, "reach") else f" (reach: {t['reach_reason']}; from the posture {t['start']})"
    return f"{head} px by step [{held}] final {f(t['final_px'])} px {f(t['final_mm'])} mm{tail}{start}"


# -- the summary -------------------------------------------------------------------------------

def _held(trial: dict[str, Any], key: str, k: int) -> float | None:
    """The loop's held value after step k (held at the last one once the loop stopped)."""
    values = trial.get(f"held_{key}") or []
    if not values:
        return None
    return values[min(k, len(values) - 1)]


def _labels(trials: list[dict[str, Any]], experiment: str) -> list[str]:
    labels = []
    for t in trials:
        if t["experiment"] == experiment and t["label"] not in labels:
            labels.append(t["label"])
    return sorted(labels, key=lambda s: (s != "heuristic", int(s.split()[-1]) if s[-1].isdigit() else 0))


def table_rows(raw: dict[str, Any]) -> dict[str, dict[str, dict[str, Any]]]:
    """Per experiment and method: mean held px by step, steps to threshold, finals (for printing)."""
    trials, max_steps = raw["trials"], int(raw["max_steps"])
    rows: dict[str, dict[str, dict[str, Any]]] = {}
    for experiment in EXPERIMENTS:
        for label in _labels(trials, experiment):
            mine = [t for t in trials if t["experiment"] == experiment and t["label"] == label]
            measured = [t for t in mine if t["held_px"]]
            by_step = []
            for k in range(max_steps + 1):
                values = [v for v in (_held(t, "px", k) for t in measured) if v is not None]
                by_step.append(statistics.fmean(values) if values else None)
            reached = [t["steps_to_threshold"] for t in measured if t["steps_to_threshold"] is not None]

            def mean(key: str) -> float | None:
                values = [t[key] for t in measured if t.get(key) is not None]  # noqa: B023 - called at once, within this iteration
                return statistics.fmean(values) if values else None

            rows.setdefault(experiment, {})[label] = {
                "by_step": by_step, "runs": len(mine), "measured": len(measured), "reached": len(reached),
                "steps_to_threshold": statistics.fmean(reached) if reached else None,
                "final_px": mean("final_px"), "final_px_true": mean("final_px_true"), "final_mm": mean("final_mm"),
                "reach_mm": _mean([t["reach_mm"] for t in mine]),
                "start_mm": _mean([_held(t, "mm", 0) for t in measured]),
                "raised": sum(1 for t in measured if t.get("start") not in (None, "reach")),
                "jacobian": sum(1 for t in measured if t.get("probes")),
            }
    return rows


def print_tables(raw: dict[str, Any]) -> None:
    rows = table_rows(raw)
    max_steps = int(raw["max_steps"])
    print(f"bench.adjusting: reaching error (px, vision, the adjusting loop's held best) after each correction step; "
          f"seeds {raw['seeds']}, regions {', '.join(raw['regions'])}; reaching net {raw['reach_samples']} samples; "
          f"threshold {raw['threshold_px']} px")

    def f(v: float | None, w: int = 6) -> str:
        return f"{'-':>{w}s}" if v is None or not math.isfinite(v) else f"{v:{w}.1f}"

    for experiment, title in EXPERIMENTS.items():
        if experiment not in rows:
            continue
        print(f"\n{title}")
        print(f"  {'method':12s} " + " ".join(f"{'s' + str(k):>6s}" for k in range(max_steps + 1))
              + f" {'steps<thr':>9s} {'reached':>8s} {'final px':>8s} {'true px':>8s} {'reach mm':>8s} {'mm 0':>6s}"
              f" {'mm end':>6s} {'jacobian':>8s} {'raised':>6s}")
        for label, row in rows[experiment].items():
            print(f"  {label:12s} " + " ".join(f(v) for v in row["by_step"])
                  + f" {f(row['steps_to_threshold'], 9)} {row['reached']:>3d}/{row['measured']:<4d}"
                  f" {f(row['final_px'], 8)} {f(row['final_px_true'], 8)} {f(row['reach_mm'], 8)} {f(row['start_mm'])}"
                  f" {f(row['final_mm'])} {row['jacobian']:>4d}/{row['measured']:<3d}"
                  f" {row['raised']:>3d}/{row['measured']}")
        unmeasured = [t for t in raw["trials"] if t["experiment"] == experiment and not t["held_px"]]
        if unmeasured:
            print(f"  unmeasurable runs: {len(unmeasured)} ({_count(_why(t) for t in unmeasured)})")
        below = [t["reach_below_target_mm"] for t in raw["trials"] if t["experiment"] == experiment
                 and t["reach_below_target_mm"] is not None]
        hidden = sum(1 for t in raw["trials"] if t["experiment"] == experiment and t["reach_reason"] == GRIPPER_HIDDEN)
        if below:
            mean_below = statistics.fmean(below)
            print(f"  first reach: grasp point {abs(mean_below):.0f} mm {'below' if mean_below >= 0 else 'above'} the "
                  "target centre on average "
                  f"(table top {raw.get('table_top_below_target_mm', '?')} mm below it); gripper unseen after "
                  f"{hidden} of {len(below)} reaches")
    reference = [t for t in raw["trials"] if t["experiment"] == "reference" and t["held_px"]]
    if reference:
        px = statistics.fmean(t["held_px"][0] for t in reference)
        mm = statistics.fmean(t["held_mm"][0] for t in reference)
        print(f"\nreference: first reach with the uncorrupted {raw['reach_samples']}-sample net: {px:.1f} px, "
              f"{mm:.1f} mm "
              f"({len(reference)} reaches)")
    for info in raw["training"]:
        if "error" in info:
            print(f"seed {info['seed']}: training failed: {info['error']}")
            continue
        print(f"seed {info['seed']}: corruption mean |change| {info['corruption_deg']['mean_abs']} deg "
              f"(max {info['corruption_deg']['max_abs']}), {info['clipped']} clipped; reaching fit rms "
              f"{info['reaching_fit_rms_deg']}")
    print(f"\nJSON: {raw.get('_path', '')}   wall time {raw['wall_time_s']:.0f} s")


def _mean(values: Any) -> float | None:
    values = [v for v in values if v is not None and math.isfinite(v)]
    return statistics.fmean(values) if values else None


def _why(trial: dict[str, Any]) -> str:
    """Why a run has no curve."""
    if not trial["reach_ok"] and trial["reach_reason"] != GRIPPER_HIDDEN:
        return trial["reach_reason"] or "?"
    if trial["start"] is None:
        return f"{GRIPPER_HIDDEN}, nor when raised"
    return trial["adjust_reason"] or "no sighting at the start of adjusting"


def _count(items: Any) -> dict[str, int]:
    counts: dict[str, int] = {}
    for item in items:
        counts[item or "?"] = counts.get(item or "?", 0) + 1
    return counts


def summarize(raw: dict[str, Any], out_dir: Path) -> Experiment:
    """The report's view: per experiment and method, the held error after each step (mean and
    spread over placements and seeds), steps to the threshold, final px and mm; one plot per
    experiment (error vs step, a line per method)."""
    from bench.results import Experiment, collisions_with, seeds_text

    seeds = [int(s) for s in raw["seeds"]]
    trials, max_steps, threshold = raw["trials"], int(raw["max_steps"]), float(raw["threshold_px"])
    exp = Experiment(KEY, "Adjusting: heuristic vs adjusting network, error after each correction step",
                     "5.4.3, Figure 9; 7, Figure 12", seeds)
    regions = list(raw.get("regions") or [])
    exp.basis = (f"{seeds_text(seeds)} × {len(regions)} placements, one reach and one adjusting run per placement, "
                 "seed and method; spread over the measurable runs (placements and seeds); how many runs were "
                 "measurable is in the notes")
    exp.over = f"{seeds_text(seeds)} × {len(regions)} placements"
    headline = {("corrupted", "heuristic"), ("corrupted", f"network {max(raw['adjust_sizes'])}"),
                ("camera", "heuristic"), ("camera", f"network {raw['camera_adjust_samples']}")}
    for experiment, title in EXPERIMENTS.items():
        for label in _labels(trials, experiment):
            mine = [t for t in trials if t["experiment"] == experiment and t["label"] == label]
            measured = [t for t in mine if t["held_px"]]
            used = sorted({int(t["seed"]) for t in mine})
            name = f"{title}: {label}"
            over = (f"{seeds_text(used)} × {len({t['region'] for t in mine})} placements: {len(measured)} of "
                    f"{len(mine)} runs measurable")
            # Millimetres by rig truth first, then the loop's own vision px.
            for unit in ("mm", "px"):
                for k in range(max_steps + 1):
                    exp.add(f"{name}, error after step {k}", [_held(t, unit, k) for t in measured], unit,
                            seeds=used, note="" if measured else "no run measurable")
            reached = [t["steps_to_threshold"] for t in measured if t["steps_to_threshold"] is not None]
            exp.add(f"{name}, steps to get under {threshold:g} px", reached, "steps", seeds=used,
                    note=f"{len(reached)} of {len(measured)} runs got under it" + (
                        "" if reached else "; none did"))
            exp.add(f"{name}, runs under {threshold:g} px at the end",
                    [1.0 if t["steps_to_threshold"] is not None else 0.0 for t in measured], "fraction", seeds=used)
            # Millimetres by rig truth first; the loop's own vision px, and the true px, after.
            exp.add(f"{name}, final error", [t["final_mm"] for t in measured], "mm", seeds=used,
                    headline=(experiment, label) in headline, over=over)
            exp.add(f"{name}, final error", [t["final_px"] for t in measured], "px", seeds=used,
                    headline=(experiment, label) in headline, over=over)
            exp.add(f"{name}, final error (true image points)", [t["final_px_true"] for t in measured], "px",
                    seeds=used)
            exp.add(f"{name}, first reach", [t["reach_mm"] for t in mine], "mm", seeds=used)
            exp.add(f"{name}, first reach left the gripper unseen", [1.0 if t["reach_reason"] == GRIPPER_HIDDEN else 0.0
                                                                    for t in mine if t["reach_mm"] is not None],
                    "fraction", seeds=used)
            exp.add(f"{name}, error at the start of adjusting", [_held(t, "mm", 0) for t in measured], "mm", seeds=used)
            exp.add(f"{name}, runs that fell back to the measured Jacobian",
                    [1.0 if t.get("probes") else 0.0 for t in measured], "fraction", seeds=used)
            corrections = [t for t in measured if t["per_step_source"] == "sightings" and len(t["step_px"]) > 1]
            exp.add(f"{name}, corrections after which the gripper was not seen",
                    [sum(v is None for v in t["step_px"][1:]) / (len(t["step_px"]) - 1) for t in corrections],
                    "fraction", seeds=used)
            exp.add(f"{name}, closest any correction came, seen or not",
                    [min(v for v in t["step_mm"] if v is not None) for t in corrections], "mm", seeds=used)
            if any("collisions" in t for t in mine):
                counts = [collisions_with(t.get("collisions")) for t in mine]
                exp.add(f"{name}, arm collisions with the table or the platform per run (rig truth)", counts,
                        "collisions", seeds=used, note=f"{sum(counts)} in {len(mine)} runs (reach and adjusting; "
                        "each stop handled by the skills: lifted clear and carried on)")
                contact = sum(1 for t in mine if t.get("reach_contact"))
                if contact:
                    exp.notes.append(f"{title}, {label}: {contact} of {len(mine)} first reaches ended on a collision "
                                     "stop (fingers on the table) and were lifted clear by the reach itself.")
            unmeasured = len(mine) - len(measured)
            if unmeasured:
                exp.notes.append(f"{title}, {label}: {unmeasured} of {len(mine)} runs unmeasurable "
                                 f"({_count(_why(t) for t in mine if not t['held_px'])}).")
            raised = [t for t in measured if t.get("start") not in (None, "reach")]
            if raised:
                exp.notes.append(f"{title}, {label}: {len(raised)} of {len(measured)} runs started adjusting from the "
                                 "first reach's posture raised until the gripper showed (the reach left it unseen).")
    reference = [t for t in trials if t["experiment"] == "reference" and t["held_px"]]
    if reference:
        name = f"first reach, uncorrupted {raw['reach_samples']}-sample reaching net"
        used = sorted({int(t["seed"]) for t in reference})
        exp.add(name, [t["held_mm"][0] for t in reference], "mm", seeds=used)
        exp.add(name, [t["held_px"][0] for t in reference], "px", seeds=used)
    sizes = ", ".join(str(s) for s in raw["adjust_sizes"])
    exp.notes += [
        ("The paper gives Figures 9 and 12 only as plots: its text has no number for either, so no figure here has a "
         "paper value. Its claims: after the corruption \"the adjusting network outperforms the heuristic method for "
         "sufficiently large training sets\"; after the camera turn the heuristic \"outperforms the adjusting network "
         "which was trained for making corrective movements no larger than 10 mm\"."),
        (f"Reaching net: the first {raw['reach_samples']} of the shared store's reaching samples (the paper's 10); "
         f"corrupted: {raw['corruption']['how']} (5 % of each angle's own value). "
         f"Adjusting nets: {sizes} samples, each "
         "from its own train_adjusting run (two samples per perturbation of up to "
         f"{ControllerConfig().adjust_perturbation_deg:g} deg per joint) of those 10 postures, fitted fresh; Figure 12 "
         f"uses the {raw['camera_adjust_samples']}-sample one (the paper's) and the uncorrupted reaching net, online "
         "training off."),
        ("error after step k: the posture the adjusting loop holds after k corrections (the best seen: Skills.adjust "
         "undoes a worse correction), step 0 where adjusting starts (the first reach's posture, "
         "or that raised when the "
         "reach left the gripper unseen); held at its last value once the loop stops. Vision px "
         "from Skills.adjust's own errors_px; mm and true px from the rig's truth at each of the robot's own sightings "
         "(the bench wraps the skills object's sighting call to read it; the robot never sees it). Spread: standard "
         "deviation over placements and seeds."),
        (f"Skills.adjust stops under the controller's threshold ({threshold:g} px) or after {max_steps} corrections; "
         "after two corrections in a row that did not help it measures the local image Jacobian (three probe motions) "
         "and steps on that: a run that did is no longer the method's own map from then on ('fell back' rows). The "
         "paper's loops had no such fallback."),
    ]
    unseen = [(m, dz) for t in trials if t["per_step_source"] == "sightings"
              for px, m, dz in zip(t["step_px"][1:], t["step_mm"][1:], t.get("step_dz_mm", [])[1:] or
                                   [None] * len(t["step_mm"][1:])) if px is None and m is not None]
    if unseen:
        close = sum(1 for m, _ in unseen if m <= 10.0)
        table_top = float(raw.get("table_top_below_target_mm") or 20.0)
        under = sum(1 for m, dz in unseen if m > 10.0 and dz is not None and dz < -table_top)
        n_corrections = sum(len(t["step_px"]) - 1 for t in trials if t["per_step_source"] == "sightings")
        below = (f"; {under} more had the grasp point under the table top"
                 if any(dz is not None for _, dz in unseen) else "")
        exp.notes.append(
            f"{len(unseen)} of {n_corrections} corrections left the gripper unseen by the vision "
            f"(rig truth: {close} had "
            f"put it within 10 mm of the target, where a finger pad can be behind the target from a camera{below}). "
            "Skills.adjust counts an "
            "unseen gripper as a worse error and undoes the correction (after the third it gives up, 'gripper not "
            "seen'), so such postures are thrown away; the 'closest any correction came' rows show how near the "
            "methods themselves got.")
    camera = [t for t in trials if t["experiment"] == "camera" and t["reach_below_target_mm"] is not None]
    hidden = [t for t in camera if t["reach_reason"] == GRIPPER_HIDDEN]
    if hidden:
        below_mm = statistics.fmean(t["reach_below_target_mm"] for t in camera)
        contact = sum(1 for t in hidden if t.get("reach_contact"))
        exp.notes.append(
            f"After the camera turn, {len(hidden)} of {len(camera)} first reaches left the gripper unseen: the grasp "
            f"point ended {below_mm:.0f} mm below the target centre on average (the table top is "
            f"{raw.get('table_top_below_target_mm', 20):g} mm below it), beyond the target and low, hidden from the "
            f"cameras ({contact} of them ended on a collision stop with the fingers on the table top and were lifted "
            "clear by the reach; the arm collides on this rig, it does not pass through the table). "
            "With online training off "
            "NOVICE cannot adjust from there, so the bench raised that posture (shoulder up and elbow down by "
            f"raise_deg, up to {MAX_LIFTS} times) until both cameras saw the gripper and started both methods there; "
            "the paper saw only a \"slight\" reaching degradation.")
    fell_back = []
    for experiment, title in EXPERIMENTS.items():
        runs = [t for t in trials if t["experiment"] == experiment and t["label"] == "heuristic" and t["held_px"]]
        if runs:
            fell_back.append(f"{title}: {sum(1 for t in runs if t.get('probes'))} of {len(runs)}")
    exp.notes.append(
        "Skills.adjust's heuristic (noviced.skills, HEURISTIC) steps by f(D) − f(C), f the reaching net, D the "
        "target's image points, C the gripper's as seen: the net's posture for the target less its posture for where "
        "the gripper is, added to the current posture. On the first correction after a reach, where the arm stands "
        "at f(D), that is eq. 8's Θ_C − Θ_G (Θ_D = Θ_C + (Θ_C − Θ_G)); on later corrections and from a raised "
        "start it still aims at the target, where eq. 8 as printed would repeat the net's local error. Heuristic "
        "runs that fell back to the measured Jacobian: " + ("; ".join(fell_back) or "none measurable") + ".")
    exp.plots += [_plot(raw, experiment, out_dir) for experiment in EXPERIMENTS
                  if any(t["experiment"] == experiment for t in trials)]
    if not exp.plots:
        exp.plots.append(_plot(raw, "corrupted", out_dir))
    return exp


def _plot(raw: dict[str, Any], experiment: str, out_dir: Path) -> str:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    trials, max_steps = raw["trials"], int(raw["max_steps"])
    steps = list(range(max_steps + 1))
    fig, (ax_px, ax_mm) = plt.subplots(1, 2, figsize=(9.5, 3.8))
    for label in _labels(trials, experiment):
        measured = [t for t in trials if t["experiment"] == experiment and t["label"] == label and t["held_px"]]
        for ax, key in ((ax_px, "px"), (ax_mm, "mm")):
            means, spreads = [], []
            for k in steps:
                values = [v for v in (_held(t, key, k) for t in measured) if v is not None]
                means.append(statistics.fmean(values) if values else math.nan)
                spreads.append(statistics.stdev(values) if len(values) > 1 else 0.0)
            m, s = np.array(means), np.array(spreads)
            line, = ax.plot(steps, m, marker="o", label=f"{label} ({len(measured)} runs)")
            ax.fill_between(steps, m - s, m + s, color=line.get_color(), alpha=0.12)
    ax_px.axhline(float(raw["threshold_px"]), color="k", linestyle=":", linewidth=1, label="reach threshold")
    for ax, unit in ((ax_px, "px, vision"), (ax_mm, "mm, rig truth")):
        ax.set_xlabel("correction step (0 = start of adjusting)")
        ax.set_ylabel(f"reaching error ({unit})")
        ax.set_xticks(steps)
        ax.set_ylim(bottom=0)
        ax.grid(alpha=0.3)
    ax_px.legend(fontsize=7)
    figure_no = 9 if experiment == "corrupted" else 12
    fig.suptitle(f"Adjusting after {EXPERIMENTS[experiment]} (paper Figure {figure_no}); mean ± sd over "
                 "placements and seeds", fontsize=10)
    fig.tight_layout()
    name = f"adjusting-{experiment}.png"
    out_dir.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_dir / name, dpi=110)
    plt.close(fig)
    return name


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.adjusting", description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help=f"1 seed, regions {', '.join(QUICK_REGIONS)}, adjusting "
                        f"nets of {' and '.join(map(str, QUICK_SIZES))} samples; about 3 min")
    parser.add_argument("--seeds", type=int, default=None, help="seeds (default 3, --quick 1)")
    parser.add_argument("--out", type=Path, default=Path(__file__).resolve().parent / "out",
                        help="directory for adjusting.json (default bench/out)")
    parser.add_argument("--data-dir", type=Path, default=None,
                        help="the shared trained store (default OUT/store; trained once when empty)")
    args = parser.parse_args(argv)
    seeds = args.seeds or (1 if args.quick else 3)
    if seeds < 1:
        parser.error("--seeds must be at least 1")
    regions = QUICK_REGIONS if args.quick else REGIONS
    out = run(args.quick, seeds, args.out, args.data_dir or args.out / "store", regions,
              QUICK_SIZES if args.quick else ADJUST_SIZES)
    print_tables(out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
