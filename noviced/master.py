"""The master controller: the task-selection loop of the paper's Figure 10, ending with the
target grasped and the arm raised, or a clear failure reason after a bounded number of
steps; and ``Controller``, which owns the networks, their training and their storage.

Navigation round the table follows Figure 10: choose the side of the nearer corner
(the side the target is on), parallel to the edge, turn 90°, drive past the table,
turn 90°, drive forward, turn 90° to face the table. The distances are the
operator's settings (``NavigationConfig``): no table geometry is estimated, as in the
paper; along the side edge the robot drives in steps, squaring up to the edge and looking
at the table after each, until the target shows. A bumper stop anywhere in the dock is a
handled event (back off, re-plan the motion, go on); only other device faults end it.
"""

from __future__ import annotations

import contextlib
import logging
import math
from collections.abc import Callable, Collection, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Self

import numpy as np

from drivers import DeviceError
from noviced.journal import Replay
from noviced.nets import (
    DEFAULT_IMAGE_SIZE,
    PAPER_SIZES,
    Network,
    NetworksConfig,
    adjusting_net,
    approaching_net,
    centering_gaussian_net,
    centering_net,
    paralleling_gaussian_net,
    paralleling_net,
    reaching_net,
)
from noviced.robot import NavigationConfig, Robot, back_away, bumped, collided, turn_back
from noviced.skills import HEURISTIC, Networks, Result, Skills
from noviced.store import NoStoredState, Store
from noviced.trainer import BackgroundTrainer
from noviced.training import (
    TrainingError,
    TrainingReport,
    ViewChange,
    find_closest_legal_position,
    inside_images,
    revisit_reaching,
    spread_postures,
    train_adjusting,
    train_approaching,
    train_reaching,
    train_turning,
)
from noviced.vision import StereoFeatures

log = logging.getLogger(__name__)

Progress = Callable[[str, int, int], None]
NETWORKS = ("approaching", "centering", "paralleling", "reaching", "adjusting")
SEARCH_TURN_DEG = 6.0  # a look-around turn when only one camera sees the target
# Background refinement after a training set changes (about 1.5 s of one core at duty 0.5),
# then none until it changes again: an idle robot costs no CPU.
SETTLE_STEPS = 20000


@dataclass
class TrainingPlan:
    """How many samples each procedure collects (the paper's sizes for reaching: 8, 22, 63, 143)."""

    reaching: int = 63
    adjusting_perturbations: int = 20
    turning_rotations: int = 12
    approaching_headings: int = 5
    approaching_per_heading: int = 8
    turning_behind_legal_mm: float = 400.0
    # Presentations per network after collecting. Reaching's default fit (Adam, batches of
    # 16) makes 600000 of them in the wall time the paper's rule takes for 60000.
    train_steps: dict[str, int] = field(default_factory=lambda: {
        "approaching": 20000, "centering": 20000, "paralleling": 20000, "reaching": 600000, "adjusting": 40000,
        "centering_gaussian": 20000, "paralleling_gaussian": 20000})


@dataclass
class DockResult:
    ok: bool
    reason: str
    steps: list[dict[str, Any]]
    corrective_rotations: int = 0
    adjust_steps: int = 0
    navigated: bool = False
    reach_attempts: int = 0
    first_reach_error_px: float | None = None
    final_error_px: float | None = None
    # The same errors at the gripper, as the pads size the pixels (Skills.error_mm; vision's
    # estimate, not the rig's truth).
    first_reach_error_mm: float | None = None
    final_error_mm: float | None = None


def build_networks(robot: Robot, seed: int = 0, image_size: tuple[int, int] = DEFAULT_IMAGE_SIZE,
                   sizes: NetworksConfig = PAPER_SIZES) -> Networks:
    """Fresh, untrained networks for the cameras' ``image_size`` (columns, rows), this robot's
    joint bounds and the hidden-layer ``sizes`` (the ``[networks]`` section)."""
    width, height = image_size
    bounds = robot.config.bounds()
    return Networks(
        approaching=approaching_net(image_height=height, hidden=sizes.approaching_hidden, seed=seed + 11),
        centering=centering_net(image_width=width, hidden=sizes.centering_hidden, seed=seed + 12),
        paralleling=paralleling_net(hidden=sizes.paralleling_hidden, seed=seed + 13),
        reaching=reaching_net(image_size=image_size, joint_ranges_deg=bounds, hidden=sizes.reaching_hidden,
                              seed=seed + 16, options=sizes.reaching_options()),
        adjusting=adjusting_net(image_size=image_size, max_increment_deg=(robot.config.adjust_perturbation_deg,) * 3,
                                hidden=sizes.adjusting_hidden, seed=seed + 17),
        extra={"centering_gaussian": centering_gaussian_net(image_width=width, hidden=sizes.centering_gaussian_hidden,
                                                            seed=seed + 14),
               "paralleling_gaussian": paralleling_gaussian_net(hidden=sizes.paralleling_gaussian_hidden,
                                                                seed=seed + 15)},
    )


# A re-learning sweep revisits stored postures whose gripper showed at least this far inside
# both images (a camera turned 4 deg shifts its image about 33 px at the rig's lens).
REVISIT_MARGIN_PX = 40.0


class Controller:
    """Networks + robot: train from nothing, store and reload, dock and reach. Fresh networks
    are built for ``image_size`` with the hidden-layer ``sizes``; stored ones bring their own
    (the daemon's store fingerprint covers both, so a store of other sizes is refused)."""

    def __init__(self, robot: Robot, data_dir: Path | str | None = None, fingerprint: str | None = None,
                 seed: int = 0, learn: bool = True, adjust_method: str = HEURISTIC,
                 navigation: NavigationConfig | None = None, image_size: tuple[int, int] = DEFAULT_IMAGE_SIZE,
                 sizes: NetworksConfig = PAPER_SIZES) -> None:
        self.robot = robot
        self.nets = build_networks(robot, seed, image_size, sizes)
        self.rng = np.random.default_rng(seed)
        self.store = Store(data_dir, fingerprint) if data_dir is not None else None
        self.fingerprint = fingerprint
        self.skills = Skills(robot, self.nets, learn=learn)
        self.adjust_method = adjust_method
        self.navigation = navigation or robot.config.navigation
        # Online refinement (paper 5): the trainer keeps fitting every set while the robot works.
        self.trainer = (BackgroundTrainer(self.nets.all(), duty=0.5, settle_steps=SETTLE_STEPS, seed=seed, start=False)
                        if learn else None)
        self.recovered: Replay | None = None  # what the last load replayed from the sample journal
        # Every sample is journaled as it is taken (noviced.journal). Saved networks and a
        # journal left by an earlier run belong together: ``load`` replays it onto them and
        # records from there; only an empty data directory is recorded into from the start.
        if self.store is not None and not self.store.exists() and not self.store.journal.has_records():
            self.store.journal.attach(self.nets.all())

    def close(self) -> None:
        if self.trainer is not None:
            self.trainer.close()
        if self.store is not None:
            self.store.journal.close()

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _refresh_trainer(self) -> None:
        if self.trainer is None:
            return
        for net in self.nets.all():
            self.trainer.register(net)
        self.trainer.start()  # idempotent

    # -- training and storage --------------------------------------------------------------
    def train_all(self, plan: TrainingPlan | None = None, progress: Progress | None = None,
                  networks: Collection[str] | None = None) -> list[TrainingReport]:
        """Collect the training sets of ``networks`` (default: all five) from the robot's own
        motions, then fit them; the others are left as they are.

        Starts anywhere facing the table with the target in view; ends back off the table.
        Centering and paralleling are trained together (one turning procedure); adjusting
        perturbs postures from the reaching set, so it needs reaching samples.
        """
        wanted = set(NETWORKS if networks is None else networks)
        unknown = wanted - set(NETWORKS)
        if unknown or not wanted:
            raise ValueError(f"networks must be some of {', '.join(NETWORKS)}, got {sorted(wanted) or 'none'}")
        if "adjusting" in wanted and "reaching" not in wanted and not len(self.nets.reaching.training_set):
            raise ValueError("adjusting perturbs reaching postures: train reaching first (or with it)")
        if wanted & {"centering", "paralleling"}:
            wanted |= {"centering", "paralleling"}
        plan = plan or TrainingPlan()
        say = progress or (lambda *_: None)
        robot, nets, rng = self.robot, self.nets, self.rng
        reports: list[TrainingReport] = []
        closest_legal_mm = None
        approaching: TrainingReport | None = None
        if "approaching" in wanted:
            approaching = train_approaching(robot, nets.approaching, rng, plan.approaching_headings,
                                            plan.approaching_per_heading, say)
            closest_legal_mm = approaching.closest_legal_mm
        if "centering" in wanted:
            # Turn where the table edge and the target are both well in view: a little behind
            # the closest legal position found while approaching (room to turn in place), then
            # back; without a fresh approaching run, where the robot stands.
            closer = max(0.0, (closest_legal_mm or 0.0) - plan.turning_behind_legal_mm)
            robot.base.move(closer)
            reports.append(train_turning(robot, [nets.centering, nets.extra["centering_gaussian"]],
                                         [nets.paralleling, nets.extra["paralleling_gaussian"]],
                                         plan.turning_rotations, rng, say))
            robot.base.move(-closer)
        if approaching is not None:  # "approaching" in wanted
            reports.append(approaching)
        # The arm's procedures from where a dock or an approach left the robot, at the table
        # (train --networks adjusting after a reach there: 12 of 20 perturbations met the table
        # top): backed off as a re-learning sweep is.
        at_table = bool(wanted & {"reaching", "adjusting"}) and approaching is None and \
            self.skills.may_approach(robot.look()) is False
        if at_table:
            robot.park()
        with self._backed_off() if at_table else contextlib.nullcontext():
            if "reaching" in wanted:
                reports.append(train_reaching(robot, nets.reaching, plan.reaching, rng, say))
            if "adjusting" in wanted:
                reports.append(train_adjusting(robot, nets.adjusting, plan.adjusting_perturbations, rng,
                                               nets.reaching.training_set.y, say))
            robot.park()
        # The Gaussian-output comparison nets learn from the same turning samples.
        fit = wanted | {f"{name}_gaussian" for name in wanted}
        for net in nets.all():
            if net.name in fit:
                net.train(plan.train_steps.get(net.name, 20000), rng)
        self.save()
        self._refresh_trainer()
        return reports

    def save(self) -> None:
        if self.store is not None:
            self.store.save(self.nets.all(), self.fingerprint)

    def load(self, adopt: bool = False) -> bool:
        """Load the stored networks, then replay the sample journal on top of them (the
        samples taken since the last save; onto fresh networks when nothing was saved).
        True if stored networks were loaded. A fingerprint mismatch or a damaged store
        raises, and leaves the networks in memory as they were."""
        if self.store is None:
            return False
        journal = self.store.journal
        try:
            loaded: dict[str, Network] | None = self.store.load(self.fingerprint, adopt=adopt)
        except NoStoredState:
            loaded = None
        journal.detach(self.nets.all())
        for name, net in (loaded or {}).items():
            if name in self.nets.extra:
                self.nets.extra[name] = net
            elif name in NETWORKS:
                setattr(self.nets, name, net)
        self.recovered = journal.replay(self.nets.all())
        journal.attach(self.nets.all())
        self.skills.nets = self.nets
        self._refresh_trainer()
        return loaded is not None

    # -- the task ----------------------------------------------------------------------------
    def dock(self, max_steps: int = 60, on_step: Callable[[dict[str, Any]], None] | None = None) -> DockResult:
        """Figure 10: center, approach, navigate if needed, reach, adjust, grasp and raise.

        Ends with the target grasped and raised, or a failure reason. A bumper stop is backed
        off from and the dock goes on; another device fault (an arm collision stop, a
        refused command, a lost device), or a bumper stop that persists after its
        back-offs, ends it with the arm parked.
        ``on_step`` gets each operation's record as it is made (for progress reports).
        """
        steps: list[dict[str, Any]] = []
        result = DockResult(False, "", steps)
        try:
            return self._dock(result, max_steps, on_step or (lambda _: None))
        except DeviceError as exc:
            result.ok = False
            result.reason = f"stopped by a device fault: {exc}"
            log.warning("dock: %s", result.reason)
            if bumped(exc):
                try:
                    self._reverse(self.robot.config.approach_step_mm)
                except DeviceError as again:
                    # The stop was the rear bumper's (a move backwards met the table): stay put,
                    # the fault cleared, rather than end the dock with an unhandled error.
                    log.warning("dock: backing off after the bumper stop: %s", again)
                    self.robot.base.clear_faults()
            if collided(exc):
                # Acknowledged only to park: parking lifts the arm away from what it touched.
                self.robot.arm.clear_faults()
            self.robot.park()
            return result

    def _dock(self, result: DockResult, max_steps: int, on_step: Callable[[dict[str, Any]], None]) -> DockResult:
        robot, skills, cfg = self.robot, self.skills, self.robot.config
        steps = result.steps

        def record(r: Result) -> Result:
            steps.append({"operation": r.operation, "ok": r.ok, "reason": r.reason, **plain(r.data)})
            on_step(steps[-1])
            log.info("%s %s %s", r.operation, "ok" if r.ok else "failed:", r.reason)
            return r

        robot.park()
        touched = False  # the bumper met the table: as close as it gets from this side
        # The last search turn: (towards the right, seen by the left camera).
        last_search: tuple[bool, bool] | None = None
        committed: tuple[bool, bool] | None = None  # a search direction kept after the same camera reversed it
        committed_turns = 0
        explored = False  # a mini reaching sweep was made in this dock
        # A reach that failed to grasp from short of the table: come up to it before the next.
        close_in = False
        # Squarings up to this side's edge after touching it out of reach, and whether one
        # brought the target to the middle of the view.
        line_ups, lined_up = 0, False
        lost_centering = 0  # centering turns that lost the target in a camera
        for _ in range(max_steps):
            features = robot.look()
            skills.disparity.observe(features)
            error = skills.center_error(features)
            if error is None:
                seen = features.left if features.left.target is not None else features.right
                towards_right = skills.search_direction(features)
                if towards_right is None:
                    result.reason = "target not seen by either camera"
                    return result
                search = (towards_right, seen is features.left)
                if committed is not None and committed[1] != search[1]:
                    committed = None  # the other camera has it now: decide afresh
                if committed is not None:
                    search = committed
                elif last_search is not None and search[1] == last_search[1] and search[0] != last_search[0]:
                    # The same camera, the turn reversed: the target crossed that image's middle
                    # and the other camera still misses it, so it lies on the far side of the
                    # other's view (seed 124, before the disparity was known): keep turning
                    # this way rather than back and forth.
                    committed, committed_turns = search, 0
                if committed is not None:
                    committed_turns += 1
                    if committed_turns > MAX_COMMITTED_SEARCH_TURNS:
                        result.reason = (f"target seen by the {'left' if search[1] else 'right'} camera only, "
                                         f"after {MAX_COMMITTED_SEARCH_TURNS} more search turns")
                        return result
                towards_right = search[0]
                if last_search is not None and search[0] != last_search[0] and search[1] != last_search[1]:
                    # Each camera in turn sees it and the other not: not a matter of direction
                    # but of distance. High in the image it is far (step closer), low it is near.
                    assert seen.target is not None  # search_direction found it in one image: seen is that one
                    forward = seen.target[1] < seen.height / 2.0
                    step = cfg.approach_step_mm if forward else -cfg.approach_step_mm
                    if forward and (touched or skills.may_approach(features) is False):
                        result.reason = "target seen by one camera at a time and no room to approach"
                        return result
                    try:
                        robot.base.move(step, speed_mm_s=cfg.approach_speed_mm_s)
                    except DeviceError as exc:
                        if not bumped(exc):
                            raise
                        # As close as it gets from here: back off a margin, as a creep does.
                        self._back_off_bumper(record, "search step", self.navigation.creep_margin_mm)
                        touched = True
                        last_search = None
                        continue
                    record(Result("search", True, data={"moved_mm": step}))
                    last_search = committed = None
                    continue
                # Seen by one camera only: turn towards the stereo middle (Skills.search_direction), look again.
                try:
                    robot.base.turn(-SEARCH_TURN_DEG if towards_right else SEARCH_TURN_DEG)
                except DeviceError as exc:
                    if not bumped(exc):
                        raise
                    self._back_off_bumper(record, "search turn", cfg.approach_step_mm)
                    touched = False
                    continue
                result.corrective_rotations += 1
                record(Result("search", True, data={"towards": "right" if towards_right else "left",
                                                    "seen_by": "left" if search[1] else "right"}))
                last_search = search
                continue
            last_search = committed = None
            turned = 0.0  # by centering, this step
            if error > cfg.center_threshold_px:
                result.corrective_rotations += 1
                try:
                    # After a centering turn lost the target, the next ones turn less.
                    gain = 0.5 ** lost_centering
                    turned = float(record(skills.center(features, gain=gain)).data.get("rotation_deg", 0.0))
                except DeviceError as exc:
                    if not bumped(exc):
                        raise
                    # Turning in place this close, a front corner met the table: back off, look again.
                    self._back_off_bumper(record, "centering turn", cfg.approach_step_mm)
                    touched = False
                    continue
                features = robot.look()
            target = _target(features)
            if target is None:
                # Centering lost it in one camera (behind the cup, at the border): turn back half
                # the turn (all of it if both lost it: it overshot) and look again from the top,
                # where a one-camera sighting is searched for; later centering turns are halved
                # each time. Lost again and again, centering and the search undo each other
                # (seeds 152, 153: 90 operations, no progress; bench seeds 134, 145, 152 lost it
                # 4 times from their start): give up.
                lost_centering += 1
                if lost_centering > MAX_LOST_CENTERING:
                    result.reason = f"target lost after centering ({lost_centering} times)"
                    return result
                lost_by_both = features.left.target is None and features.right.target is None
                back = -turned if lost_by_both else -turned / 2.0
                if turned:
                    self._nav_turn(back, record)
                record(Result("center", False, "target lost after centering; looking again",
                              {"turned_back_deg": back if turned else 0.0}))
                continue
            joints, reachable = skills.predict_reach(target)
            allowed = False if touched else skills.may_approach(features)
            comfortable = reachable and skills.reachable_with_margin(joints)
            if allowed is False and not comfortable and not touched:
                # No room for another full step, and the target is out of reach or at the edge
                # of the workspace, where the networks are least accurate: creep the last few
                # centimetres until the bumper touches the table, then back off a margin (the
                # training procedure's closest legal position, found the same way).
                touched = self._creep(features, record)
                continue
            if reachable and (allowed is False or comfortable):
                if close_in and not touched:
                    # The last attempt could not close the gap from here (with both lenses 4 deg
                    # narrower, the approaching network stopped the robot short and adjusting
                    # ran out of reach, three times): creep to the table first. Its touch also
                    # teaches the approaching network the view it stopped at.
                    close_in = False
                    touched = self._creep(features, record)
                    continue
                if not explored and self._reaching_map_suspect(target):
                    # A map the target's view contradicts may still put the gripper in sight,
                    # and adjusting then closes the gap step by step, dock after dock (with the
                    # cameras knocked, one store took 10, 6 and 3 adjusting steps in three
                    # docks and never re-learned): look at the arm again before reaching.
                    self._explore(record)
                    explored = True
                    touched = False
                    continue
                self._reach_and_grasp(features, result, record)
                result.reach_attempts += 1
                if result.ok or result.reach_attempts >= cfg.max_reach_attempts:
                    return result
                if not explored and self.skills.learn and "gripper not seen" in result.reason:
                    # The posture the network chose put the gripper out of sight: its map is off here.
                    robot.park()
                    self._explore(record)
                    explored = True
                    touched = False
                    continue
                # Figure 10 loops until the target is obtained: open, park, look again. The
                # failed attempt's observations have joined the sets and refine the next.
                close_in = result.reason.startswith(("adjusting failed", "the target stayed on the table"))
                record(Result("retry", True, data={"after": result.reason}))
                robot.arm.open_gripper()
                robot.park()
                continue
            if allowed is False:
                if not explored and self._reaching_map_suspect(target):
                    # "Out of reach" for a view no gripper sighting was ever like is an
                    # extrapolation (a knocked camera shows the target where no gripper ever
                    # was): look at the arm again before driving round the table.
                    self._explore(record)
                    explored = True
                    touched = False
                    continue
                if touched and not lined_up and line_ups < MAX_LINE_UPS and self._skewed(features):
                    # The bumper met the edge with the platform askew, so one front corner
                    # touched first and the arm's waist stands farther from the edge than it
                    # would square on: back off (room to turn), square up, step along the
                    # edge until the target is ahead (centering alone would turn the platform
                    # askew again), and come up to the edge again. A squaring near the table's
                    # corner can swing by 10 deg and lose the target while stepping (seed 8,
                    # 1 run in 8 on a loaded host): the dock then comes up again as before and
                    # tries once more from there.
                    record(Result("reach", False, "target out of reach", {"joints_deg": joints, "target_px": target}))
                    self._back_off_bumper_room(record)
                    lined_up = self._line_up(record)
                    line_ups += 1
                    touched = False
                    continue
                record(Result("reach", False, "target out of reach", {"joints_deg": joints, "target_px": target,
                                                                     "touched": touched}))
                if result.navigated:
                    result.reason = "target out of reach from this side too"
                    return result
                self._navigate(features, record)
                result.navigated = True
                touched = False
                line_ups, lined_up = 0, False
                continue
            try:
                record(skills.approach(features))
            except DeviceError as exc:
                if not bumped(exc):
                    raise
                # The approaching network let us touch the table: back off as a creep does (this
                # is as close as it gets from this side), and learn from it.
                self._back_off_bumper(record, "approach step", self.navigation.creep_margin_mm)
                if features.left.edge_y is not None and features.right.edge_y is not None:
                    skills.learn_sample(self.nets.approaching, [features.left.edge_y, features.right.edge_y], [0.0],
                                        stale_error=cfg.approaching_stale)
                touched = True
        result.reason = f"no grasp after {max_steps} steps"
        return result

    def _back_off_bumper(self, record: Callable, during: str, distance_mm: float) -> None:
        self._reverse(distance_mm)
        record(Result("bumper", False, f"bumper touched the table during the {during}; backed off",
                      {"backed_off_mm": distance_mm}))

    def _reverse(self, distance_mm: float, speed_mm_s: float | None = None) -> None:
        """Back ``distance_mm`` away from the table (``robot.back_away``: a bumper that trips
        again after the touch is acknowledged and the rest backed; one that persists raises)."""
        back_away(self.robot.base, distance_mm, speed_mm_s)

    def _skewed(self, features: StereoFeatures) -> bool:
        """Whether the edge in view says the platform is not square to it (the two images'
        mean slope past the paralleling threshold, as ``Skills.parallel`` judges it)."""
        left, right = features.left.edge_slope, features.right.edge_slope
        if left is None or right is None:
            return False
        return abs((left + right) / 2.0) > self.robot.config.parallel_threshold

    def _line_up(self, record: Callable, max_steps: int = 4) -> bool:
        """Square up to the edge in view, then side-step along it (turn 90°, drive, turn back,
        look) until the target is within ``accept_offset_px`` of the middle of the view, as
        the navigation's last leg does; True once it is. The steps are the navigation's
        search steps, halved on each overshoot: no table or camera geometry is needed.

        Squaring up can turn the target out of both views (the platform had centred it while
        askew to the edge): it then lies on the side the platform turned away from, so the
        robot steps along the edge that way, looking after each step, until it shows again.
        If it never does, or a step goes past it, the steps and turns are undone back to where
        it was last seen."""
        nav = self.navigation
        step = nav.search_step_mm / 2.0
        last: float | None = None  # the last side-step's direction (+1 right) once the target was seen
        taken: list[tuple[float, float]] = []  # side-steps (direction, mm) since the target was last seen
        turned = 0.0  # squaring turns since then
        offset: float | None = None
        for attempt in range(max_steps + 1):
            squared = self._parallel_guarded(record)
            if squared.data.get("turns") or not squared.ok:
                record(squared)
            turned += float(squared.data.get("rotation_deg", 0.0))
            offset = _target_offset(self.robot.look())
            if offset is None:
                if last is None and abs(turned) > 0.0 and attempt < max_steps:
                    # Squaring turned it out of view: it is on the side turned away from (a
                    # turn to the left, +, leaves it on the right).
                    right = 1.0 if turned > 0 else -1.0
                    self._side_step(step, right, record)
                    taken.append((right, step))
                    record(Result("line_up", True, "stepping towards the target turned out of view",
                                  {"towards": "right" if right > 0 else "left", "step_mm": step}))
                    continue
                # Not found that way, or a step went past it: undo, back to where it was seen.
                for right, distance in reversed(taken):
                    self._side_step(-distance, right, record)
                if turned:
                    self._nav_turn(-turned, record)
                record(Result("line_up", False, "target out of view while lining up",
                              {"turned_back_deg": -turned, "stepped_back_mm": sum(d for _, d in taken)}))
                return False
            taken, turned = [], 0.0
            if abs(offset) <= nav.accept_offset_px:
                record(Result("line_up", True, data={"target_offset_px": offset, "steps": attempt}))
                return True
            if attempt == max_steps:
                break
            right = 1.0 if offset > 0 else -1.0  # the target right of the middle: step right
            if last is not None and right != last:
                step /= 2.0  # went past it
            last = right
            move = step if abs(offset) > 2 * nav.accept_offset_px else step / 2.0
            self._side_step(move, right, record)
            taken = [(right, move)]
        record(Result("line_up", False, "target not brought near the middle of the view", {"target_offset_px": offset}))
        return False

    def _side_step(self, distance_mm: float, right: float, record: Callable) -> None:
        """Facing an edge, move ``distance_mm`` along it to the right (``right`` +1) or left
        (-1), keeping the heading: turn 90°, drive, turn back (a negative distance goes back)."""
        # Facing the edge, a step to the right leaves the table on the left: away is right (-1).
        self._nav_turn(-90.0 * right, record)
        self._nav_drive(distance_mm, -right, record)
        self._nav_turn(90.0 * right, record)

    def _back_off_bumper_room(self, record: Callable) -> None:
        """Back away from an edge just touched, far enough to turn a little in place."""
        distance = self.navigation.bumper_backoff_mm
        self._reverse(distance, speed_mm_s=self.navigation.speed_mm_s)
        record(Result("back_off", True, "room to square up", {"backed_off_mm": distance}))

    def _creep(self, features: StereoFeatures, record: Callable) -> bool:
        """Drive slowly up to the table until the bumper touches, then back off; True if it
        touched. The view it started from becomes an approaching sample, labelled as in
        training: legal if a full step from there stays behind the position found."""
        nav, cfg = self.navigation, self.robot.config
        before = self.robot.base.odometry()
        try:
            find_closest_legal_position(self.robot, speed_mm_s=nav.creep_speed_mm_s, margin_mm=nav.creep_margin_mm,
                                        max_travel_mm=nav.creep_max_mm)
            touched = True
        except TrainingError:
            touched = False
        after = self.robot.base.odometry()
        moved = math.hypot(after.x_mm - before.x_mm, after.y_mm - before.y_mm)
        if self.skills.learn and features.left.edge_y is not None and features.right.edge_y is not None:
            legal = not touched or moved >= cfg.approach_step_mm
            self.skills.learn_sample(self.nets.approaching, [features.left.edge_y, features.right.edge_y],
                                     [1.0 if legal else 0.0], stale_error=cfg.approaching_stale)
        record(Result("creep", touched, "" if touched else "no table within reach of a creep", {"moved_mm": moved}))
        return touched

    def _reaching_map_suspect(self, target: list[float]) -> bool:
        """Whether the target's view breaks the stereo relation the robot's own gripper
        sightings obey (the right image's row from the other three coordinates, a linear
        fit over the reaching set): a camera knocked on its mount breaks it, a target that
        is merely far does not."""
        if not self.skills.learn:
            return False
        x = self.nets.reaching.training_set.x
        if len(x) < 8:
            return False
        design = np.c_[np.ones(len(x)), x[:, :3]]
        coef, *_ = np.linalg.lstsq(design, x[:, 3], rcond=None)
        spread = float(np.std(x[:, 3] - design @ coef))
        residual = abs(float(target[3] - np.r_[1.0, target[:3]] @ coef))
        return residual > max(self.robot.config.stereo_residual_px, 5.0 * spread)

    def _explore(self, record: Callable) -> None:
        """A short reaching sweep, away from the table, to re-learn the arm's image map
        where it has changed; its samples replace the ones they contradict, and if most of
        them contradict it the map is re-learned whole.

        The sweep goes back to postures the set already holds, spread over them. If the map
        moved everywhere as one homography per image (a camera turned, a lens changed), the
        rest of the set is carried over through it; otherwise it is swept anew."""
        robot, cfg = self.robot, self.robot.config
        reaching = self.nets.reaching
        first_stamp = reaching.training_set.next_stamp
        _, known_x, known_y = reaching.training_set.view()
        data: dict[str, Any] = {"retired": 0, "carried_over": 0, "view_change_fit_px": None}
        with self._backed_off():
            try:
                # Postures whose gripper showed well inside both images, so that most still show
                # after a camera turned a few degrees (4 deg moves the image about 33 px).
                inside = inside_images(known_x, reaching.in_scaler.hi, REVISIT_MARGIN_PX)
                pool = np.flatnonzero(inside) if inside.sum() >= cfg.explore_samples else np.arange(len(known_y))
                revisit = [int(pool[k]) for k in spread_postures(known_y[pool], cfg.explore_samples, cfg.bounds())]
                if len(revisit) >= ViewChange.MIN_PAIRS:
                    report, seen_at = revisit_reaching(robot, reaching, [known_y[k].tolist() for k in revisit],
                                                       stale_error_deg=cfg.reaching_stale_deg)
                else:
                    report, seen_at = train_reaching(robot, reaching, cfg.explore_samples, self.rng, source="explore",
                                                     stale_error_deg=cfg.reaching_stale_deg), {}
                samples, reason = report.samples, ""
                if report.contradicted * 2 > report.samples:
                    # Most of the arm's image map has moved: what was learned before the sweep
                    # is wrong almost everywhere. Keep only the new, and bring the set back to a
                    # trained one's size (a 22-sample map reaches several pixels worse than a
                    # 63-sample one): through the view's change if one fits, else by sweeping.
                    data["retired"] = reaching.training_set.discard_older_than(first_stamp)
                    shown = sorted(seen_at)
                    change = ViewChange.fit(known_x[[revisit[k] for k in shown]], np.array([seen_at[k] for k in shown]))
                    if change is not None:
                        data["view_change_fit_px"] = round(change.residual_px, 2)
                        log.info("reaching: the revisits fit one homography per camera to %.2f px (90 %% of %d)",
                                 change.residual_px, change.pairs)
                    if change is not None and change.residual_px <= cfg.view_change_fit_px:
                        data["carried_over"] = self._carry_over(known_x, known_y, set(revisit), change)
                    else:
                        refill = cfg.relearn_samples - len(reaching.training_set)
                        if refill > 0:
                            samples += train_reaching(robot, reaching, refill, self.rng, source="relearn").samples
            except TrainingError as exc:
                samples, reason = 0, str(exc)
            robot.park()
            reaching.train(cfg.relearn_train_steps if data["retired"] else cfg.explore_train_steps, self.rng)
        record(Result("explore", samples > 0, reason, {"samples": samples, **data,
                                                       "set_size": len(reaching.training_set)}))

    def _carry_over(self, known_x: np.ndarray, known_y: np.ndarray, revisited: set[int], change: ViewChange) -> int:
        """Add the set's samples the sweep did not revisit, their image points moved as the view
        has (``change``); one the cameras would no longer see is left out. Returns how many."""
        reaching = self.nets.reaching
        moved = change.apply(known_x)
        shown = inside_images(moved, reaching.in_scaler.hi)
        carried = 0
        for k, (x, y) in enumerate(zip(moved, known_y)):
            if k in revisited or not shown[k]:
                continue
            reaching.add(x, y, source="carried over")
            carried += 1
        return carried

    @contextlib.contextmanager
    def _backed_off(self) -> Iterator[None]:
        """Back ``training_backoff_mm`` away from the table for the arm's work (its postures would
        put the fingers into the table top), then most of the way back: the approach (or a
        creep) covers the rest as it did before. Not back if the work raised."""
        robot, cfg = self.robot, self.robot.config
        robot.base.move(-cfg.training_backoff_mm, speed_mm_s=self.navigation.speed_mm_s)
        yield
        robot.base.move(cfg.training_backoff_mm - cfg.approach_step_mm, speed_mm_s=self.navigation.speed_mm_s)

    def _reach_and_grasp(self, features: StereoFeatures, result: DockResult, record: Callable) -> DockResult:
        reach = record(self.skills.reach(features))
        if not reach.ok:
            result.reason = f"reach failed: {reach.reason}"
            return result
        if result.first_reach_error_px is None:
            result.first_reach_error_px = reach.data["error_px"]
            result.first_reach_error_mm = reach.data.get("error_mm")
        result.final_error_px = reach.data["error_px"]
        result.final_error_mm = reach.data.get("error_mm")
        cfg = self.robot.config
        if result.final_error_mm is None or result.final_error_mm > cfg.reach_threshold_mm:
            adjust = record(self.skills.adjust(reach.data["target_px"], self.adjust_method,
                                               seen=reach.data["gripper_px"]))
            result.adjust_steps += adjust.data.get("steps", 0)
            errors = adjust.data.get("errors_px") or [result.final_error_px]
            result.final_error_px = adjust.data.get("best_error_px", min(errors))
            result.final_error_mm = adjust.data.get("best_error_mm", result.final_error_mm)
            if not adjust.ok and (result.final_error_mm is None or result.final_error_mm > cfg.grasp_tolerance_mm):
                self.robot.park()
                result.reason = f"adjusting failed: {adjust.reason}"
                return result
        record(self.skills.grasp())
        # Judged from the target as the closed fingers left it: fingers that close beside it
        # push it sideways (seen: 6-7 px in both images at seeds 141 and 143), which the raise
        # check would take for the target rising with the gripper.
        closed = self.robot.look()
        raised = record(self.skills.raise_arm(before=closed if _target(closed) is not None else features))
        if not raised.ok:
            result.reason = raised.reason
            return result
        result.ok = True
        result.reason = "grasped and raised"
        return result

    def _navigate(self, features: StereoFeatures, record: Callable) -> None:
        """Round the nearer corner to the side edge (Figure 10's navigation branch).

        The side is chosen after paralleling, when the platform faces the near edge
        squarely (``_nearer_corner``: a corner in view, else the target's side). The
        last leg, along the side edge, is driven in steps with a look at the table after
        each (a 90° turn towards it): the table's size is not known, so the robot drives
        until the target shows near the middle of the view, as a person walking round a
        table would, stepping back if it went past.

        Facing the side edge, the robot squares up to it (``do_parallel`` again) before it
        judges the target's offset. The heading it arrives with is the near-edge paralleling
        plus three dead-reckoned 90° turns: with a table corner in view that paralleling can
        end 15° off (one camera's band is the side edge), and approached that skewed, a
        front corner of the platform meets the side edge while the target is still beyond
        the arm's reach (seed 8). Squared, the bumper's whole front meets the edge.

        A bumper stop on the way (a corner turn or a drive meeting the table) is handled
        here: back off, re-plan the rest of the motion, go on (``_nav_turn``, ``_nav_drive``).
        """
        robot, nav = self.robot, self.navigation
        self._reverse(nav.backoff_mm, speed_mm_s=nav.speed_mm_s)
        squared_up = record(self._parallel_guarded(record))
        squared = robot.look()
        side, reason = _nearer_corner(squared, squared_up.data.get("rotation_deg", 0.0), nav.corner_margin_px)
        name = "left" if side > 0 else "right"
        record(Result("corner", True, data={"side": name, "by": reason, "edge_spans": [
            squared.left.edge_span, squared.right.edge_span], "target_offset_px": _target_offset(squared)}))
        # On every drive below the table is on the far side of a +90*side turn: away is +side.
        self._nav_turn(90.0 * side, record)
        self._nav_drive(nav.past_table_mm, side, record)
        self._nav_turn(-90.0 * side, record)
        self._nav_drive(nav.forward_mm, side, record)
        travelled = nav.forward_mm
        step = nav.search_step_mm
        for leg in range(nav.search_legs + 1):
            self._nav_turn(-90.0 * side, record)  # face the table's side edge
            squared_side = self._parallel_guarded(record)
            if squared_side.data.get("turns") or not squared_side.ok:
                record(squared_side)
            offset = _target_offset(robot.look())
            # Facing the table, the direction of travel is on the image's left when going
            # round to the left (side > 0): the target there is still ahead.
            if offset is not None and abs(offset) <= nav.accept_offset_px:
                record(Result("navigate", True, data={"side": name, "legs": leg, "along_edge_mm": travelled}))
                return
            if leg == nav.search_legs:
                break
            if offset is None:
                move = step  # not in view yet: further ahead
            elif offset * side < 0:
                move = step if abs(offset) > 2 * nav.accept_offset_px else step / 2
            else:
                move = -step / 2  # went past it
                step /= 2
            self._nav_turn(90.0 * side, record)
            self._nav_drive(move, side, record)
            travelled += move
        record(Result("navigate", False, "target not found near the middle of the view along the side edge",
                      {"side": name, "along_edge_mm": travelled}))

    def _parallel_guarded(self, record: Callable) -> Result:
        """``do_parallel``, with a bumper stop during one of its turns backed off from and the
        squaring taken up again from there (its turns are small, so once is enough mostly)."""
        nav = self.navigation
        for attempt in range(nav.bumper_retries + 1):
            try:
                return self.skills.parallel()
            except DeviceError as exc:
                if not bumped(exc) or attempt == nav.bumper_retries:
                    raise
                self._back_off_bumper(record, "paralleling turn", nav.bumper_backoff_mm)
        raise AssertionError("unreachable")  # pragma: no cover

    def _nav_turn(self, angle_deg: float, record: Callable) -> None:
        """Turn by ``angle_deg`` in place; a bumper stop part way (a front corner sweeping into
        the table) is turned back from a little (``robot.turn_back``) and backed off from, and
        the rest of the turn, re-planned from odometry, is made from there. The same corner
        meeting the table again means the back-off left it too close: each retry backs off one
        ``bumper_backoff_mm`` more (the issue-11 run with a 10 mm navigation back-off met it four
        times at 120 mm each). Only a stop that persists after ``bumper_retries`` back-offs
        raises."""
        nav, base = self.navigation, self.robot.base
        goal = base.odometry().heading_rad + math.radians(angle_deg)
        for attempt in range(nav.bumper_retries + 1):
            heading = base.odometry().heading_rad
            remaining = math.degrees(_wrap(goal - heading))
            if abs(remaining) < 0.2:
                return
            try:
                base.turn(remaining)
                return
            except DeviceError as exc:
                if not bumped(exc) or attempt == nav.bumper_retries:
                    raise
                try:
                    turn_back(base, math.degrees(_wrap(base.odometry().heading_rad - heading)))
                except DeviceError as stuck:
                    # Pressed flat on the edge, the turn back meets it too (seed 8 with a 10 mm
                    # back-off: three turn-backs, each stopped at once, ended the dock as a
                    # fault). Backing straight away is what is left; the turn is re-planned after.
                    if not bumped(stuck):
                        raise
                    log.warning("navigation turn: turning back met the table as well (%s); backing away", stuck)
                self._back_off_bumper(record, "navigation turn", nav.bumper_backoff_mm * (attempt + 1))

    def _nav_drive(self, distance_mm: float, away: float, record: Callable) -> None:
        """Drive ``distance_mm`` along a table edge; after a bumper stop (the table nearer than
        planned), back off, side-step away from the table (a turn towards ``away``, +1 left,
        a short drive, the turn back) and drive what is left of the leg along the heading.
        A leg that meets the table again runs towards it (its heading dead-reckoned a few
        degrees off the edge's): each retry side-steps one ``bumper_backoff_mm`` further (with
        a 10 mm navigation back-off, three 120 mm side-steps of one leg each met the table
        again and the dock ended as a device fault)."""
        nav, base = self.navigation, self.robot.base
        start = base.odometry()
        for attempt in range(nav.bumper_retries + 1):
            now = base.odometry()
            done = (now.x_mm - start.x_mm) * math.cos(start.heading_rad) + \
                (now.y_mm - start.y_mm) * math.sin(start.heading_rad)
            remaining = distance_mm - done
            if abs(remaining) < 1.0:
                return
            try:
                base.move(remaining, speed_mm_s=nav.speed_mm_s)
                return
            except DeviceError as exc:
                if not bumped(exc) or attempt == nav.bumper_retries:
                    raise
                self._back_off_bumper(record, "navigation drive", nav.bumper_backoff_mm)
                self._nav_turn(90.0 * away, record)
                try:
                    base.move(nav.bumper_backoff_mm * (attempt + 1), speed_mm_s=nav.speed_mm_s)
                except DeviceError as again:
                    # Driving away from the edge met it again (at a corner, the platform still
                    # touching): back off that too and drive the leg on from here.
                    if not bumped(again):
                        raise
                    self._back_off_bumper(record, "side-step away from the edge", nav.bumper_backoff_mm / 2.0)
                self._nav_turn(-90.0 * away, record)


MAX_COMMITTED_SEARCH_TURNS = 5  # turns of SEARCH_TURN_DEG kept in one direction after a reversal
MAX_LINE_UPS = 2  # squarings up to one side's edge per dock, while none has brought the target ahead
MAX_LOST_CENTERING = 3  # centering turns that lose the target, per dock, before it ends


def _nearer_corner(squared: StereoFeatures, squaring_turn_deg: float, margin_px: float) -> tuple[float, str]:
    """Which way the nearer table corner lies (+1 left, -1 right) and what told us.

    Squared up to the near edge, a corner in view (the edge band ending inside an image
    rather than at its border) is the nearer one. Otherwise the corner on the target's
    side: the target is unreachable from the near edge, so it lies deep and near the side
    edge it is closer to. Out of view, that side is the opposite of the squaring turn (the
    target was straight ahead before it).
    """
    votes = 0
    # The cameras are toed in: the left one looks to the right of the robot's line and the
    # right one to the left; one that sees no edge at its centre while the other does looks
    # past the table's end.
    for view, looks_towards in ((squared.left, -1), (squared.right, 1)):
        if view.edge_span is None:
            votes += looks_towards if view.edge_y is None else 0
            continue
        first, last = view.edge_span
        votes += (first > margin_px) - (last < view.width - 1 - margin_px)
    if votes:
        return (1.0 if votes > 0 else -1.0), "corner in view"
    offset = _target_offset(squared)
    if offset is None:
        return (1.0 if squaring_turn_deg < 0 else -1.0), "squaring turn"
    # A target right of centre (positive offset) is towards the right-hand corner.
    return (-1.0 if offset > 0 else 1.0), "target side"


def _target_offset(features: StereoFeatures) -> float | None:
    """The target's mean horizontal offset from the image centres (px, + to the right),
    from whichever cameras see it."""
    offsets = [view.target[0] - view.centre_x for view in (features.left, features.right) if view.target is not None]
    return sum(offsets) / len(offsets) if offsets else None


def _wrap(angle_rad: float) -> float:
    return (angle_rad + math.pi) % (2 * math.pi) - math.pi


def _target(features: StereoFeatures) -> list[float] | None:
    left, right = features.left.target, features.right.target
    if left is None or right is None:
        return None
    return [left[0], left[1], right[0], right[1]]


def plain(data: dict[str, Any]) -> dict[str, Any]:
    """An operation's data as JSON-ready values: arrays as lists, non-finite numbers as None."""
    out = {}
    for key, value in data.items():
        if isinstance(value, np.ndarray):
            value = value.tolist()
        if isinstance(value, float) and not math.isfinite(value):
            value = None
        out[key] = value
    return out


__all__ = ["NETWORKS", "Controller", "DockResult", "NavigationConfig", "TrainingPlan", "build_networks", "plain"]
