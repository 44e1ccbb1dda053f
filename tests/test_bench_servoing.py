"""bench.servoing: the summary of a hand-made raw dict (shaped like the bench's output)
validates and plots; and the Broyden servo converges on a fake linear robot. No rig."""

from __future__ import annotations

import math
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from bench import servoing
from bench.results import document, validate


def _run(condition: str, start: str, method: str, region: str, errors: list[float | None], ok: bool = True,
         reason: str = "") -> dict:
    curve = [{"move": k, "px": e, "px_true": None if e is None else e + 0.5, "mm": 3.0 * (e or 40.0)}
             for k, e in enumerate(errors)]
    final = min(e for e in errors if e is not None)
    return {"condition": condition, "start": start, "method": method, "region": region, "ok": ok, "reason": reason,
            "converged": ok, "moves": len(errors) - 1, "moves_to_threshold": len(errors) - 1 if ok else None,
            "explore_moves": 3 if method == servoing.SERVO else 0, "final_px": final, "final_px_true": final + 0.5,
            "final_mm": 3.0 * final, "target_displaced_mm": 0.0, "curve": curve, "wall_s": 4.0}


def _raw() -> dict:
    runs = []
    for condition in servoing.CONDITIONS:
        for region in ("centre", "left"):
            runs.append(_run(condition, "parked", servoing.NOVICE, region, [None, None, 3.0]))
            runs.append(_run(condition, "rough", servoing.NOVICE, region, [3.0]))
            runs.append(_run(condition, "parked", servoing.SERVO, region, [None, 60.0, 55.0, 50.0, 20.0, 5.0, 2.0]))
            runs.append(_run(condition, "rough", servoing.SERVO, region, [5.0, 8.0, None, 9.0, 6.0],
                             ok=False, reason="gripper lost from view"))
    return {"bench": "servoing", "schema": 1, "quick": True, "seeds": [0], "threshold_px": 4.0, "max_moves": 25,
            "explore_deg": 2.0, "damping": 1.0, "max_step_deg": 8.0, "max_adjust_steps": 8,
            "regions": ["centre", "left"], "perturbation": servoing.PERTURBATION, "runs": runs, "wall_time_s": 100.0}


def test_summary_validates_and_plots(tmp_path: Path) -> None:
    exp = servoing.summarize(_raw(), tmp_path)
    validate(document([exp], True, "t", 2))
    assert exp.plots and all((tmp_path / p).is_file() for p in exp.plots)
    methods = {f.method for f in exp.figures}
    assert methods == {"novice", "broyden servo"}
    heads = [f for f in exp.figures if f.headline]
    assert {f.unit for f in heads} == {"moves", "mm"}
    moves = next(f for f in exp.figures if f.method == servoing.SERVO and f.name == "moves to converge, from parked")
    assert moves.value == 6 and moves.n == 2
    lost = next(f for f in exp.figures if f.name == "failures: gripper lost from view, from rough")
    assert lost.method  # one per method
    servoing.print_table(_raw())


class _FakeRobot:
    """Image vector nearly linear in the joints (a fixed 4x3 map the servo never sees)."""

    def __init__(self) -> None:
        self.J = np.array([[4.0, 0.5, -1.0], [0.3, -3.0, 2.0], [4.2, 0.4, -0.8], [0.2, -3.1, 2.2]])
        self.q = np.array([0.0, 60.0, -60.0])
        self.config = SimpleNamespace(bounds=lambda: [(-25.0, 25.0), (20.0, 110.0), (-125.0, -5.0)], raise_deg=12.0)

    def image(self, q: np.ndarray) -> list[float]:
        return (np.array([120.0, 120.0, 100.0, 120.0]) + self.J @ (q - [0.0, 60.0, -60.0])
                + 0.002 * float(np.sum((q - [0.0, 60.0, -60.0]) ** 2))).tolist()

    def arm_joints3(self) -> list[float]:
        return self.q.tolist()

    def set_arm(self, joints: list[float]) -> None:
        self.q = np.asarray(joints, float)

    def posture_allowed(self, joints: list[float]) -> bool:
        return all(lo - 20 <= j <= hi + 20 for j, (lo, hi) in zip(joints, self.config.bounds()))

    def look(self) -> SimpleNamespace:
        v = self.image(self.q)
        side = lambda u, w: SimpleNamespace(gripper=(u, w), target=None)  # noqa: E731
        return SimpleNamespace(left=side(v[0], v[1]), right=side(v[2], v[3]))


def test_servo_converges_on_a_nearly_linear_map() -> None:
    robot = _FakeRobot()
    target = robot.image(np.array([8.0, 75.0, -50.0]))
    result = servoing.BroydenServo(robot, threshold_px=2.0).run(target)
    assert result["ok"], result
    assert result["lift_move"] and result["explore_moves"] == 3 and result["moves"] <= servoing.MAX_MOVES
    assert math.isclose(result["best_error_px"], min(result["errors_px"]))
