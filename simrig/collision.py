"""The arm's collision probe: a PyBullet client of its own that checks the arm's links
against the table, the platform (with its mast, camera bar and cameras) and each other.

The main world mirrors the device models kinematically and runs contact physics only
around the target, so nothing there stops a link entering the table. The probe holds
the same robot (every link with a collision shape), the table and the static obstacles
standing in the world (the scene's distractors that collide: a cup or a book on the
table), and nothing else: the target is not an obstacle (fingers on it are a grasp; a gripper pushing it moves it in
the main world as before). Because it is a separate client, its joints can be reset to
any point of the motion models' trajectories and queried with ``getClosestPoints``
without disturbing the main world's contact solver.

``Probe.first_contact`` walks a trajectory in steps small enough that no point of the arm
moves more than ``STEP_TRAVEL_MM`` between two looks (or half the smallest gap to anything,
when that is larger: conservative advancement; a pair far apart is not queried again until
the arm has travelled half its gap), and bisects the step where a new contact appears down
to ``REFINE_S`` of robot time, so a slow world loop cannot let a
link pass through and the arm stops where it touched. A contact that was already there
at the last look and does not deepen is not new (an arm resting on the table may move away).
Links sharing a joint point (adjacent links, the palm and the forearm at the wrist, the
two fingers) and the waist column on the platform never count.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import pybullet as p

from simrig.scene import Scene

STEP_TRAVEL_MM = 3.0  # most any point of the arm moves between two looks at the trajectory
REFINE_S = 0.0005  # robot seconds: the contact time is found to within this
DEEPEN_MM = 0.05  # a contact counts as new when it is this much deeper than at the last look
GAP_MARGIN_MM = 100.0  # gaps are measured up to this (larger steps while far from everything)
ARM_LINKS = ("waist_link", "upper_arm", "forearm", "wrist", "gripper", "finger_left", "finger_right")
# What each arm link is checked against: the table, the platform body and other arm links.
_TABLE_LINKS = ("upper_arm", "forearm", "wrist", "gripper", "finger_left", "finger_right")
_PLATFORM_LINKS = ("upper_arm", "forearm", "wrist", "gripper", "finger_left", "finger_right")
_SELF_PAIRS = (
    ("waist_link", "forearm"), ("waist_link", "wrist"), ("waist_link", "gripper"),
    ("waist_link", "finger_left"), ("waist_link", "finger_right"),
    ("upper_arm", "wrist"), ("upper_arm", "gripper"), ("upper_arm", "finger_left"), ("upper_arm", "finger_right"),
    ("forearm", "finger_left"), ("forearm", "finger_right"),
)


@dataclass(frozen=True)
class Obstacle:
    """A static body in the world the arm must not enter: a box (size x, y, z) or an upright
    cylinder (size radius, height), mm, centred at ``centre_mm``, turned ``yaw_deg``."""

    name: str
    shape: str
    size: tuple[float, ...]
    centre_mm: tuple[float, float, float]
    yaw_deg: float = 0.0


@dataclass(frozen=True)
class Pose:
    """Everything the probe needs to place the robot: platform (mm, rad), link angles (deg),
    finger opening (mm)."""

    base: tuple[float, float, float]
    joints_deg: tuple[float, ...]
    opening_mm: float


Travel = Callable[["Pose", "Pose", bool], float]


@dataclass(frozen=True)
class Contact:
    """One contact: which arm link touched what (``table``, ``platform`` or an arm link's
    name), how deep (mm) and where (world mm)."""

    link: str
    other: str
    depth_mm: float
    point_mm: tuple[float, float, float]


class Probe:
    """A DIRECT PyBullet client holding the robot and the table of ``scene``."""

    def __init__(self, scene: Scene, urdf_path: Path, urdf_text: str, obstacles: Sequence[Obstacle] = ()) -> None:
        self._client = p.connect(p.DIRECT)
        self.checks = 0  # poses queried (for cost figures)
        self.rebuild(scene, urdf_path, urdf_text, obstacles)

    def rebuild(self, scene: Scene, urdf_path: Path, urdf_text: str, obstacles: Sequence[Obstacle] = ()) -> None:
        c = self._client
        p.resetSimulation(physicsClientId=c)
        t = scene.table
        half = [t.depth_mm / 2000, t.length_mm / 2000, t.height_mm / 2000]
        col = p.createCollisionShape(p.GEOM_BOX, halfExtents=half, physicsClientId=c)
        self.table = p.createMultiBody(0, col, -1, [t.x_mm / 1000, t.y_mm / 1000, t.height_mm / 2000],
                                       p.getQuaternionFromEuler([0, 0, math.radians(t.yaw_deg)]), physicsClientId=c)
        self._world_bodies = {self.table}
        placed_obstacles = []
        for obstacle in obstacles:
            if obstacle.shape == "cylinder":
                shape = p.createCollisionShape(p.GEOM_CYLINDER, radius=obstacle.size[0] / 1000,
                                               height=obstacle.size[1] / 1000, physicsClientId=c)
            else:
                shape = p.createCollisionShape(p.GEOM_BOX, halfExtents=[v / 2000 for v in obstacle.size],
                                               physicsClientId=c)
            body = p.createMultiBody(0, shape, -1, [v / 1000 for v in obstacle.centre_mm],
                                     p.getQuaternionFromEuler([0, 0, math.radians(obstacle.yaw_deg)]),
                                     physicsClientId=c)
            self._world_bodies.add(body)
            placed_obstacles.append((body, obstacle.name))
        urdf_path.write_text(urdf_text)
        self.robot = p.loadURDF(str(urdf_path), [0, 0, 0], useFixedBase=True, physicsClientId=c)
        names = {p.getJointInfo(self.robot, j, physicsClientId=c)[12].decode(): j
                 for j in range(p.getNumJoints(self.robot, physicsClientId=c))}
        self._link = {name: names[name] for name in ARM_LINKS}
        self._name = {index: name for name, index in self._link.items()}
        self._joints = [self._link[n] for n in ARM_LINKS[:5]]
        self._fingers = [self._link["finger_left"], self._link["finger_right"]]
        self._cache: tuple[Pose, dict[tuple[str, str], Contact], float, float] | None = None
        self._queries = (
            [(self.table, self._link[n], -1, "table") for n in _TABLE_LINKS]
            + [(body, self._link[n], -1, name) for body, name in placed_obstacles for n in _TABLE_LINKS]
            + [(self.robot, self._link[n], -1, "platform") for n in _PLATFORM_LINKS]
            + [(self.robot, self._link[b], self._link[a], a) for a, b in _SELF_PAIRS]
        )
        # Per query: the pose of its last look and the gap then (None: in contact, or never seen).
        self._seen: list[tuple[Pose, float] | None] = [None] * len(self._queries)

    def close(self) -> None:
        if self._client is not None:
            p.disconnect(physicsClientId=self._client)
            self._client = None

    def place(self, pose: Pose) -> None:
        c = self._client
        x, y, heading = pose.base
        p.resetBasePositionAndOrientation(self.robot, [x / 1000, y / 1000, 0],
                                          p.getQuaternionFromEuler([0, 0, heading]), physicsClientId=c)
        for j, angle in zip(self._joints, pose.joints_deg):
            p.resetJointState(self.robot, j, math.radians(angle), physicsClientId=c)
        for j in self._fingers:
            p.resetJointState(self.robot, j, pose.opening_mm / 2000, physicsClientId=c)

    def contacts(self, pose: Pose) -> dict[tuple[str, str], Contact]:
        """Every pair of the checked set in contact at ``pose``, deepest point each."""
        return self._look(pose)[0]

    def _look(self, pose: Pose, travel_mm: Travel | None = None
              ) -> tuple[dict[tuple[str, str], Contact], float, float]:
        """The contacts at ``pose`` and the smallest gaps (mm, up to GAP_MARGIN_MM) of the pairs
        not in contact: to the table, and within the robot (the arm against the platform and
        itself, which the platform's own motion does not change).

        With ``travel_mm``, a pair whose gap at its last look is more than twice the travel
        since then cannot be touching and is not queried again (its gap, less that travel,
        still bounds the next step): most pairs are far apart most of the time.
        """
        if self._cache is not None and self._cache[0] == pose:
            return dict(self._cache[1]), self._cache[2], self._cache[3]
        placed = False
        c = self._client
        found: dict[tuple[str, str], Contact] = {}
        gaps = {True: GAP_MARGIN_MM, False: GAP_MARGIN_MM}  # with the platform's motion (table) or not
        travelled: dict[tuple[int, bool], float] = {}  # most pairs were last looked at from the same pose
        for index, (body_b, link_a, link_b, other) in enumerate(self._queries):
            with_base = body_b in self._world_bodies  # the platform's motion moves the arm past these
            seen = self._seen[index]
            if travel_mm is not None and seen is not None:
                key = (id(seen[0]), with_base)
                moved = travelled.get(key)
                if moved is None:
                    moved = travelled[key] = travel_mm(seen[0], pose, with_base)
                slack = seen[1] - 2 * moved
                if slack > 0:
                    gaps[with_base] = min(gaps[with_base], slack)
                    continue
            if not placed:
                self.place(pose)
                self.checks += 1
                placed = True
            points = p.getClosestPoints(self.robot, body_b, GAP_MARGIN_MM / 1000, linkIndexA=link_a,
                                        linkIndexB=link_b, physicsClientId=c)
            pair_gap = GAP_MARGIN_MM
            if points:
                deepest = min(points, key=lambda pt: pt[8])
                pair_gap = deepest[8] * 1000.0
                if deepest[8] <= 0.0:
                    name = (self._name[link_a], other)
                    found[name] = Contact(name[0], other, -pair_gap,
                                          tuple(v * 1000.0 for v in deepest[5]))
            if pair_gap > 0:
                gaps[with_base] = min(gaps[with_base], pair_gap)
            self._seen[index] = (pose, pair_gap) if pair_gap > 0 else None
        self._cache = (pose, dict(found), gaps[True], gaps[False])
        return found, gaps[True], gaps[False]

    def first_contact(self, pose_at: Callable[[float], Pose], since: float, until: float,
                      travel_mm: Travel) -> tuple[float, list[Contact]] | None:
        """The earliest robot time in (``since``, ``until``] at which a new contact appears on the
        trajectory ``pose_at``, with the contacts that are new then; None if there is none.
        ``travel_mm(a, b, with_base)`` bounds how far any point of the arm moves from pose ``a``
        to ``b``, in the world (``with_base``) or relative to the platform."""
        pose = pose_at(since)
        before, table_gap, robot_gap = self._look(pose, travel_mm)
        t = since
        while t < until:
            # Conservative advancement: no point of the arm moves more than STEP_TRAVEL_MM, or
            # half the smallest gap when that is larger (two moving links close at most twice
            # as fast as either point moves), so nothing can pass through between two looks.
            allow_world = max(STEP_TRAVEL_MM, table_gap / 2)
            allow_robot = max(STEP_TRAVEL_MM, robot_gap / 2)
            dt = until - t
            nxt = pose_at(t + dt)
            while dt > REFINE_S and (travel_mm(pose, nxt, True) > allow_world
                                     or travel_mm(pose, nxt, False) > allow_robot):
                dt /= 2
                nxt = pose_at(t + dt)
            current, table_gap, robot_gap = self._look(nxt, travel_mm)
            found = _new(before, current)
            if found:
                lo, hi, hit = t, t + dt, found
                while hi - lo > REFINE_S:
                    mid = (lo + hi) / 2
                    mid_found = _new(before, self.contacts(pose_at(mid)))
                    if mid_found:
                        hi, hit = mid, mid_found
                    else:
                        lo = mid
                return hi, hit
            before = current  # as the bumper: a contact counts when it appears or deepens
            t, pose = t + dt, nxt
        return None


def _new(before: dict[tuple[str, str], Contact], now: dict[tuple[str, str], Contact]) -> list[Contact]:
    """Contacts in ``now`` that were not in ``before`` or are deeper than they were."""
    return [c for key, c in now.items()
            if key not in before or c.depth_mm > before[key].depth_mm + DEEPEN_MM]


def travel_bound_mm(a: Pose, b: Pose, reach_mm: float, base_reach_mm: float, with_base: bool = True) -> float:
    """An upper bound on how far any point of the arm moves from pose ``a`` to ``b``: each
    joint's turn times the arm's reach, half the change of the finger opening, and (``with_base``:
    in the world, not relative to the platform) the platform's translation and its turn times
    the farthest the arm reaches from the platform's centre."""
    joints = sum(abs(math.radians(x - y)) for x, y in zip(a.joints_deg, b.joints_deg)) * reach_mm
    moved = joints + abs(a.opening_mm - b.opening_mm) / 2
    if with_base:
        moved += math.hypot(a.base[0] - b.base[0], a.base[1] - b.base[1]) + abs(a.base[2] - b.base[2]) * base_reach_mm
    return moved


__all__ = ["ARM_LINKS", "REFINE_S", "STEP_TRAVEL_MM", "Contact", "Pose", "Probe", "travel_bound_mm"]
