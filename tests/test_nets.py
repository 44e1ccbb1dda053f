"""Networks, scalers, Gaussian code, training sets and the background trainer (noviced.nets, noviced.trainer).

Stated accuracies (all seeded, so they are reproducible rather than lucky):
XOR 2-3-1 classified with every output within 0.05 of its target; a smooth 2-D mapping
to RMS < 0.01 in unit activations; the reaching net from 63 samples of a made-up stereo
camera + arm model to a held-out joint RMS < 2.5 deg and a pixel reaching error < 8 px.
"""

from __future__ import annotations

import math
import threading
import time

import numpy as np
import pytest

from noviced.nets import (
    MLP,
    OUTPUT_HIGH,
    OUTPUT_LOW,
    GaussianCode,
    NetOptions,
    Network,
    Scaler,
    TrainingSet,
    adjusting_net,
    approaching_net,
    centering_gaussian_net,
    centering_net,
    may_approach,
    paper_networks,
    paralleling_gaussian_net,
    paralleling_net,
    reachable,
    reaching_net,
)
from noviced.trainer import THREAD_NAME, BackgroundTrainer

# --------------------------------------------------------------------------------------
# A made-up, non-linear stereo camera + arm (the controller never sees it; tests only)
# --------------------------------------------------------------------------------------

JOINT_RANGES = ((-25.0, 25.0), (20.0, 80.0), (-110.0, -40.0))


class StereoArm:
    """Rotor/shoulder/elbow (deg) -> gripper pixels (LX, LY, RX, RY) in two verged cameras.

    Arm frame: x forward, y left, z up, origin at the shoulder. Shoulder elevation from the
    horizontal, elbow relative to the upper arm, gripper 160 mm below the wrist. Cameras
    600 mm apart, 400 mm behind and 250 mm above the shoulder, both aimed at one point in
    the workspace, 30 deg field of view over 256 columns, with barrel distortion.
    """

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
        """n (target pixels, joints) samples with the gripper visible in both images."""
        pixels, joints = [], []
        while sum(len(p) for p in pixels) < n:
            j = np.column_stack([rng.uniform(lo, hi, 64) for lo, hi in JOINT_RANGES])
            px = self.image(j)
            seen = self.visible(px)
            pixels.append(px[seen])
            joints.append(j[seen])
        return np.concatenate(pixels)[:n], np.concatenate(joints)[:n]

    def reaching_error_px(self, joints: np.ndarray, targets: np.ndarray) -> np.ndarray:
        """Paper eq. (1) per image, averaged over the two images."""
        got = self.image(joints)
        left = np.hypot(got[:, 0] - targets[:, 0], got[:, 1] - targets[:, 1])
        right = np.hypot(got[:, 2] - targets[:, 2], got[:, 3] - targets[:, 3])
        return (left + right) / 2


# --------------------------------------------------------------------------------------
# MLP: the paper's rule
# --------------------------------------------------------------------------------------


def _hand_net() -> MLP:
    mlp = MLP([2, 2, 1], rng_seed=0)
    mlp.weights = [np.array([[0.1, 0.2], [0.15, 0.05]]), np.array([[0.12, 0.18]])]
    mlp.biases = [np.array([0.05, 0.1]), np.array([0.07])]
    return mlp


def test_delta_rule_matches_a_hand_computed_step():
    mlp = _hand_net()
    mlp.train_step([1.0, -0.5], [0.75])
    # Worked by hand from equations (2)-(5): h = s(0.05), s(0.225); o = s(0.12 h1 + 0.18 h2 + 0.07)
    # = 0.557638; delta_o = (0.75 - o) o (1 - o) = 0.0474514; delta_h = h (1 - h) delta_o w.
    assert mlp.weights[1] == pytest.approx(np.array([[0.12729561539273687, 0.18791509093755526]]), abs=1e-14)
    assert mlp.biases[1] == pytest.approx(np.array([0.08423541942414851]), abs=1e-14)
    assert mlp.weights[0] == pytest.approx(
        np.array([[0.1004267957797851, 0.19978660211010746], [0.15063255427764313, 0.04968372286117844]]), abs=1e-14)
    assert mlp.biases[0] == pytest.approx(np.array([0.050426795779785094, 0.10063255427764313]), abs=1e-14)


def _scalar_reference_step(w1, b1, w2, b2, prev, x, t, eta=0.3, alpha=0.9):
    """The same rule written out unit by unit (w2: weights into the one output unit)."""
    s = lambda z: 1.0 / (1.0 + math.exp(-z))  # noqa: E731
    h = [s(w1[j][0] * x[0] + w1[j][1] * x[1] + b1[j]) for j in range(2)]
    o = s(w2[0] * h[0] + w2[1] * h[1] + b2)
    d_o = (t - o) * o * (1 - o)
    d_h = [h[j] * (1 - h[j]) * d_o * w2[j] for j in range(2)]
    dw2 = [eta * d_o * h[j] + alpha * prev["w2"][j] for j in range(2)]
    db2 = eta * d_o + alpha * prev["b2"]
    dw1 = [[eta * d_h[j] * x[i] + alpha * prev["w1"][j][i] for i in range(2)] for j in range(2)]
    db1 = [eta * d_h[j] + alpha * prev["b1"][j] for j in range(2)]
    new = ([[w1[j][i] + dw1[j][i] for i in range(2)] for j in range(2)], [b1[j] + db1[j] for j in range(2)],
           [w2[j] + dw2[j] for j in range(2)], b2 + db2)
    return new, {"w1": dw1, "b1": db1, "w2": dw2, "b2": db2}


def test_momentum_carries_the_previous_update():
    mlp = _hand_net()
    state = ([[0.1, 0.2], [0.15, 0.05]], [0.05, 0.1], [0.12, 0.18], 0.07)
    prev = {"w1": [[0.0, 0.0], [0.0, 0.0]], "b1": [0.0, 0.0], "w2": [0.0, 0.0], "b2": 0.0}
    for x, t in (([1.0, -0.5], 0.75), ([-0.3, 0.8], 0.25), ([0.6, 0.6], 0.5)):
        mlp.train_step(x, [t])
        state, prev = _scalar_reference_step(*state, prev, x, t)
    w1, b1, w2, b2 = state
    assert mlp.weights[0] == pytest.approx(np.array(w1), abs=1e-14)
    assert mlp.biases[0] == pytest.approx(np.array(b1), abs=1e-14)
    assert mlp.weights[1] == pytest.approx(np.array([w2]), abs=1e-14)
    assert mlp.biases[1] == pytest.approx(np.array([b2]), abs=1e-14)
    assert mlp.weight_deltas[1] == pytest.approx(np.array([prev["w2"]]), abs=1e-14)


@pytest.mark.parametrize("sizes", [[2, 3, 1], [4, 16, 3], [8, 16, 3], [2, 8, 15], [3, 5, 4, 2]])
def test_weights_and_biases_start_uniform_in_0_to_0_2(sizes):
    values = np.concatenate([a.ravel() for seed in range(5) for a in
                             (*MLP(sizes, seed).weights, *MLP(sizes, seed).biases)])
    assert values.min() >= 0.0 and values.max() <= 0.2
    assert values.std() > 0.03  # spread over the range, not a constant
    assert not np.array_equal(MLP(sizes, 1).weights[0], MLP(sizes, 2).weights[0])
    assert np.array_equal(MLP(sizes, 3).weights[0], MLP(sizes, 3).weights[0])  # seeded


def test_outputs_stay_within_the_sigmoid_and_targets_within_0_25_0_75():
    mlp = MLP([2, 3, 1], 0)
    extreme = np.array([[1e6, -1e6], [-1e300, 1e300], [0.0, 0.0]])
    out = mlp.forward(extreme)
    assert np.all(np.isfinite(out)) and np.all((out >= 0.0) & (out <= 1.0))
    with pytest.raises(ValueError, match="0.25..0.75"):
        mlp.train_step([0.0, 0.0], [0.9])
    with pytest.raises(ValueError, match="0.25..0.75"):
        mlp.train_step([0.0, 0.0], [0.1])
    mlp.train_step([0.0, 0.0], [OUTPUT_HIGH])
    mlp.train_step([0.0, 0.0], [OUTPUT_LOW])
    with pytest.raises(ValueError, match="shape"):
        mlp.forward([1.0, 2.0, 3.0])


def test_forward_one_example_or_a_batch():
    mlp = MLP([4, 16, 3], 0)
    batch = np.random.default_rng(0).uniform(-1, 1, (5, 4))
    assert mlp.forward(batch).shape == (5, 3)
    assert mlp.forward(batch[2]) == pytest.approx(mlp.forward(batch)[2])


def test_xor_is_learned():
    mlp = MLP([2, 3, 1], rng_seed=4)
    xs = np.array([[-1.0, -1.0], [-1.0, 1.0], [1.0, -1.0], [1.0, 1.0]])
    ts = np.array([[0.25], [0.75], [0.75], [0.25]])
    rng = np.random.default_rng(0)
    for i in rng.integers(0, 4, 20000):
        mlp.train_step(xs[i], ts[i])
    out = mlp.forward(xs)
    assert np.all((out > 0.5) == (ts > 0.5))
    assert np.max(np.abs(out - ts)) < 0.05


def test_a_smooth_2d_mapping_is_learned_to_rms_0_01():
    rng = np.random.default_rng(1)
    xs = rng.uniform(-1, 1, (100, 2))

    def target(x: np.ndarray) -> np.ndarray:
        return (0.5 + 0.2 * np.sin(1.5 * x[:, 0]) * np.cos(x[:, 1]))[:, None]

    mlp = MLP([2, 8, 1], rng_seed=2)
    ts = target(xs)
    for i in rng.integers(0, len(xs), 40000):
        mlp.train_step(xs[i], ts[i])
    held_out = rng.uniform(-1, 1, (400, 2))
    rms = float(np.sqrt(np.mean((mlp.forward(held_out) - target(held_out)) ** 2)))
    assert rms < 0.01


def test_mlp_state_round_trip_and_malformed_state():
    mlp = MLP([4, 16, 3], 9)
    mlp.train_step(np.ones(4) * 0.3, np.full(3, 0.6))
    copy = MLP.from_state(mlp.state())
    x = np.linspace(-1, 1, 4)
    assert copy.forward(x) == pytest.approx(mlp.forward(x), abs=0)
    assert copy.weight_deltas[0] == pytest.approx(mlp.weight_deltas[0], abs=0)
    bad = mlp.state()
    bad["weights"][0] = np.zeros((3, 3))
    with pytest.raises(ValueError, match="weights"):
        MLP.from_state(bad)
    bad = mlp.state()
    bad["biases"][1] = np.array([np.nan, 0, 0])
    with pytest.raises(ValueError, match="non-finite"):
        MLP.from_state(bad)


# --------------------------------------------------------------------------------------
# Scaling
# --------------------------------------------------------------------------------------


def test_scaler_round_trip_and_ranges():
    scaler = Scaler([0.0, 0.0], [255.0, 239.0])
    x = np.array([[0.0, 0.0], [255.0, 239.0], [127.5, 119.5], [300.0, -20.0]])
    u = scaler.encode(x)
    assert u[0] == pytest.approx([-1, -1]) and u[1] == pytest.approx([1, 1]) and u[2] == pytest.approx([0, 0])
    assert u[3][0] > 1 and u[3][1] < -1  # inputs extrapolate, never clipped
    assert scaler.decode(u) == pytest.approx(x, abs=1e-12)
    out = Scaler.for_outputs([-25.0], [25.0])
    assert out.encode([-25.0]) == pytest.approx([0.25]) and out.encode([25.0]) == pytest.approx([0.75])
    assert out.decode(out.encode([3.7])) == pytest.approx([3.7])
    again = Scaler(**{k: v for k, v in scaler.state().items() if k != "type"})
    assert again.encode(x) == pytest.approx(u)
    with pytest.raises(ValueError):
        Scaler([1.0], [1.0])
    with pytest.raises(ValueError, match="outside"):
        out.check(np.array([26.0]))


def test_scaler_fit_adds_a_margin():
    samples = np.array([[10.0, 5.0], [20.0, 5.0], [15.0, 5.0]])
    scaler = Scaler.fit(samples, margin=0.1)
    assert scaler.lo == pytest.approx([9.0, 4.4]) and scaler.hi == pytest.approx([21.0, 5.6])
    assert np.all(np.abs(scaler.encode(samples)) < 1)


# --------------------------------------------------------------------------------------
# Gaussian output code
# --------------------------------------------------------------------------------------


def test_gaussian_code_round_trip():
    code = GaussianCode(-20.0, 20.0)
    rotations = np.linspace(-20.0, 20.0, 801)[:, None]
    activations = code.encode(rotations)
    assert activations.shape == (801, 15)
    assert activations.min() >= OUTPUT_LOW and activations.max() <= OUTPUT_HIGH
    # a rotation on a unit's grid point: that unit fully on, neighbours exp(-1/10), exp(-4/10)
    on_grid = code.encode(np.array([code.rotations[7]]))
    x = (on_grid - 0.25) / 0.5
    assert (x[7] == pytest.approx(1.0) and x[6] == pytest.approx(math.exp(-0.1))
            and x[9] == pytest.approx(math.exp(-0.4)))
    decoded = code.decode(activations)
    per_unit = code.rotations[1] - code.rotations[0]
    assert np.max(np.abs(decoded - rotations)) < 0.01 * per_unit
    assert code.decode(activations[100]) == pytest.approx(rotations[100], abs=0.01 * per_unit)


def test_gaussian_decode_tolerates_noise_and_a_flat_layer():
    code = GaussianCode(-30.0, 30.0)
    rng = np.random.default_rng(3)
    per_unit = code.rotations[1] - code.rotations[0]
    for r in rng.uniform(-30, 30, 50):
        noisy = code.encode(np.array([r])) + rng.normal(0, 0.01, 15)
        assert code.decode(noisy)[0] == pytest.approx(r, abs=0.15 * per_unit)
    assert np.isfinite(code.decode(np.full(15, 0.25))[0])


def test_gaussian_turning_net_learns_rotations():
    net = centering_gaussian_net()
    rng = np.random.default_rng(4)
    # made-up centering: rotation from the two center errors, mildly non-linear
    dx = rng.uniform(-120, 120, (60, 2))
    rotation = np.clip(-0.06 * dx.sum(axis=1) - 0.00003 * dx[:, 0] ** 2 * np.sign(dx[:, 0]), -20, 20)
    for x, r in zip(dx, rotation):
        net.add(x, [r], "test")
    before = net.error()
    net.train(30000, np.random.default_rng(5))
    assert net.error() < 1.5 < before  # degrees, over a +-20 deg range


def test_preprocessed_turning_net_learns_rotations():
    net = centering_net()
    rng = np.random.default_rng(6)
    dx = rng.uniform(-120, 120, (40, 2))
    rotation = np.clip(-0.06 * dx.sum(axis=1), -20, 20)
    for x, r in zip(dx, rotation):
        net.add(x, [r])
    net.train(20000, np.random.default_rng(7))
    assert net.error() < 1.0


# --------------------------------------------------------------------------------------
# The paper's networks
# --------------------------------------------------------------------------------------


def test_factories_have_the_papers_shapes_and_rule():
    nets = paper_networks()
    shapes = {name: net.sizes for name, net in nets.items()}
    assert shapes == {
        "approaching": [2, 3, 1], "centering": [2, 4, 1], "paralleling": [2, 4, 1],
        "centering_gaussian": [2, 8, 15], "paralleling_gaussian": [2, 8, 15],
        "reaching": [4, 16, 3], "adjusting": [8, 16, 3],
    }
    for net in nets.values():
        assert net.options.is_paper and len(net.members) == 1
        assert net.members[0].learning_rate == 0.3 and net.members[0].momentum == 0.9
    assert nets["reaching"].inputs == ["T_LX", "T_LY", "T_RX", "T_RY"]
    assert nets["reaching"].outputs == ["rotor_deg", "shoulder_deg", "elbow_deg"]
    assert paralleling_net().inputs == ["dS_L", "dS_R"] and paralleling_gaussian_net().outputs == ["rotation_deg"]
    assert adjusting_net().inputs[4:] == ["dG_LX", "dG_LY", "dG_RX", "dG_RY"]


def test_build_networks_takes_the_image_size_and_the_hidden_sizes():
    """The controller's networks: the paper's shapes for a 256 x 240 image by default; the
    configured image size sets their pixel ranges and the [networks] section their hidden units."""
    import dataclasses

    from noviced.master import build_networks
    from noviced.nets import DEFAULT_IMAGE_SIZE, PAPER_SIZES, NetworksConfig
    from noviced.robot import Robot
    from noviced.vision import Vision

    robot = Robot(base=None, arm=None, cameras=None, vision=Vision())  # type: ignore[arg-type]
    paper = build_networks(robot)
    assert DEFAULT_IMAGE_SIZE == (256, 240) and PAPER_SIZES == NetworksConfig()
    assert {net.name: net.sizes for net in paper.all()} == {
        name: net.sizes for name, net in paper_networks().items()}
    assert paper.reaching.in_scaler.hi.tolist() == [255.0, 239.0] * 2
    sizes = dataclasses.replace(PAPER_SIZES, approaching_hidden=5, reaching_hidden=24, centering_gaussian_hidden=6)
    other = build_networks(robot, image_size=(320, 200), sizes=sizes)
    assert {net.name: net.hidden[0] for net in other.all()} == {
        "approaching": 5, "centering": 4, "paralleling": 4, "reaching": 24, "adjusting": 16,
        "centering_gaussian": 6, "paralleling_gaussian": 8}
    assert other.reaching.in_scaler.hi.tolist() == [319.0, 199.0] * 2
    assert other.adjusting.in_scaler.hi.tolist()[:4] == [319.0, 199.0] * 2
    assert other.approaching.in_scaler.hi.tolist() == [199.0, 199.0]
    assert other.centering.in_scaler.hi.tolist() == [160.0, 160.0]


def test_reaching_net_learns_a_stereo_arm_from_63_samples():
    rig = StereoArm()
    pixels, joints = rig.sweep(63, np.random.default_rng(63))
    net = reaching_net(joint_ranges_deg=JOINT_RANGES)
    for p, j in zip(pixels, joints):
        net.add(p, j, "sweep")
    assert len(net.training_set) == 63
    net.train(50000, np.random.default_rng(1))
    test_pixels, test_joints = rig.sweep(300, np.random.default_rng(999))
    predicted = net.predict(test_pixels)
    joint_rms = float(np.sqrt(np.mean((predicted - test_joints) ** 2)))
    reach_px = float(np.mean(rig.reaching_error_px(predicted, test_pixels)))
    assert joint_rms < 2.5
    assert reach_px < 8.0


def test_reachable_is_every_joint_within_its_bounds():
    net = reaching_net(joint_ranges_deg=JOINT_RANGES)
    bounds = net.output_bounds()
    assert bounds == [(-25.0, 25.0), (20.0, 80.0), (-110.0, -40.0)]
    assert reachable([0.0, 50.0, -60.0], bounds)
    assert reachable([-25.0, 20.0, -40.0], bounds)
    assert not reachable([26.0, 50.0, -60.0], bounds)
    assert not reachable([0.0, 50.0, -39.0], bounds)
    assert not reachable([0.0, float("nan"), -60.0], bounds)
    # a prediction far outside the trained range decodes beyond the bounds (not clipped)
    net.members[0].biases[-1][:] = 50.0
    net._published = tuple(m.snapshot() for m in net.members)
    assert not reachable(net.predict([128.0, 120.0, 128.0, 120.0]), bounds)


def test_approaching_net_learns_legal_and_illegal_views():
    net = approaching_net()
    rng = np.random.default_rng(8)
    # made-up: too close once the edge sits low in both images (large E_Y)
    edges = rng.uniform(0, 239, (80, 2))
    for e in edges:
        net.add(e, [1.0 if e.mean() < 150 else 0.0], "drive")
    net.train(20000, np.random.default_rng(9))
    assert may_approach(net, 60.0, 70.0)
    assert not may_approach(net, 220.0, 210.0)
    correct = [may_approach(net, *e) == (e.mean() < 150) for e in edges if abs(e.mean() - 150) > 15]
    assert np.mean(correct) > 0.95


def test_add_rejects_outputs_outside_the_range_and_bad_shapes():
    net = reaching_net(joint_ranges_deg=JOINT_RANGES)
    with pytest.raises(ValueError, match="outside"):
        net.add([1, 2, 3, 4], [30.0, 50.0, -60.0])
    with pytest.raises(ValueError):
        net.add([1, 2, 3], [0.0, 50.0, -60.0])
    with pytest.raises(ValueError, match="finite"):
        net.add([1, 2, 3, float("nan")], [0.0, 50.0, -60.0])
    with pytest.raises(ValueError, match="name"):
        Network("../evil", ["a"], ["b"], 2, Scaler([0], [1]), Scaler.for_outputs([0], [1]), 0)
    assert net.train(100, np.random.default_rng(0)) == 0  # empty set: nothing to do


def test_network_state_round_trip_keeps_predictions_and_set():
    net = adjusting_net()
    rng = np.random.default_rng(10)
    for _ in range(30):
        net.add(rng.uniform(0, 200, 8) - [0, 0, 0, 0, 100, 100, 100, 100], rng.uniform(-5, 5, 3), "perturb")
    net.train(500, rng)
    again = Network.from_state(net.state())
    x = rng.uniform(0, 200, (4, 8))
    assert again.predict(x) == pytest.approx(net.predict(x), abs=0)
    assert again.version == net.version and again.steps_trained == net.steps_trained
    assert np.array_equal(again.training_set.x, net.training_set.x)
    assert list(again.training_set.sources) == ["perturb"] * len(net.training_set)


def test_training_publishes_new_weights_and_never_mutates_a_published_snapshot():
    net = reaching_net(joint_ranges_deg=JOINT_RANGES)
    pixels, joints = StereoArm().sweep(20, np.random.default_rng(2))
    for p, j in zip(pixels, joints):
        net.add(p, j)
    snapshot = net._published
    frozen_copy = [w.copy() for w, _ in snapshot[0]]
    before = net.predict(pixels[0])
    version = net.version
    net.train(200, np.random.default_rng(3))
    assert net.version == version + 1
    assert all(np.array_equal(w, c) for (w, _), c in zip(snapshot[0], frozen_copy))
    assert all(not w.flags.writeable for w, _ in net._published[0])
    assert not np.allclose(net.predict(pixels[0]), before)


@pytest.mark.parametrize("options", [NetOptions(ensemble=3), NetOptions(method="adam")])
def test_options_beyond_the_paper_learn_too(options):
    rig = StereoArm()
    pixels, joints = rig.sweep(63, np.random.default_rng(63))
    net = reaching_net(joint_ranges_deg=JOINT_RANGES, options=options)
    assert not net.options.is_paper
    for p, j in zip(pixels, joints):
        net.add(p, j)
    net.train(20000, np.random.default_rng(1))
    assert net.error() < 4.0
    assert Network.from_state(net.state()).predict(pixels[:3]) == pytest.approx(net.predict(pixels[:3]), abs=0)


def test_unknown_option_is_refused():
    with pytest.raises(ValueError, match="method"):
        NetOptions(method="sgd")


# --------------------------------------------------------------------------------------
# Training sets
# --------------------------------------------------------------------------------------


def test_full_set_with_one_neighbour_replaces_the_nearest_sample():
    ts = TrainingSet(2, 1, max_size=3, eviction_neighbours=1)
    assert ts.add([0, 0], [0], "a") == "added"
    ts.add([1, 0], [1], "b")
    ts.add([0, 1], [2], "c")
    assert ts.add([0.9, 0.1], [3], "d") == "evicted"
    assert len(ts) == 3
    assert sorted(ts.sources.tolist()) == ["a", "c", "d"]
    assert ts.evicted == 1
    x, y = ts.sample(np.random.default_rng(0))
    assert x.shape == (2,) and y.shape == (1,)


def test_full_set_replaces_the_oldest_of_the_three_nearest():
    ts = TrainingSet(1, 1, max_size=5)
    for position, name in ((0.0, "far"), (0.57, "old"), (0.6, "mid"), (0.7, "new"), (3.0, "far2")):
        ts.add([position], [0], name)
    # at 0.64 the neighbours are mid (0.04), new (0.06) and old (0.07, within twice 0.04): old goes
    assert ts.add([0.64], [1], "newest") == "evicted"
    assert sorted(ts.sources.tolist()) == ["far", "far2", "mid", "new", "newest"]
    # at 2.9 only far2 is close (the next neighbours are 20 times farther): far2 goes, 0.6..0.7 stay covered
    assert ts.add([2.9], [1], "x") == "evicted"
    assert sorted(ts.sources.tolist()) == ["far", "mid", "new", "newest", "x"]


def test_a_new_observation_of_the_same_place_supersedes_the_old_one():
    ts = TrainingSet(2, 1, max_size=100, input_scale=[100.0, 100.0], supersede_radius=0.02)
    ts.add([50.0, 50.0], [1.0], "old")
    ts.add([80.0, 20.0], [1.0], "old")
    assert ts.add([50.5, 51.0], [2.0], "new") == "superseded"  # 1.1 px away: same place
    assert ts.add([55.0, 50.0], [3.0], "new") == "added"  # 5 px away: a new place
    assert len(ts) == 3 and ts.superseded == 1
    assert sorted(ts.y[:, 0].tolist()) == [1.0, 2.0, 3.0]


def test_two_samples_of_a_training_procedure_both_stay_however_near_their_inputs():
    """Superseding is for a place seen again; a training sweep's postures are each a command of
    its own, so the paper's sample counts are what the set holds (a 63-sample reaching sweep
    once left 62)."""
    ts = TrainingSet(2, 1, max_size=100, input_scale=[100.0, 100.0], supersede_radius=0.02)
    assert ts.add([50.0, 50.0], [1.0], "training") == "added"
    assert ts.add([50.5, 51.0], [2.0], "training") == "added"
    assert ts.add([50.2, 50.2], [3.0], "online") == "superseded"  # a reach there later: the same place
    assert len(ts) == 2 and ts.superseded == 1


def test_training_set_round_trips_through_arrays():
    ts = TrainingSet(3, 2, max_size=10, supersede_radius=0.1)
    for i in range(15):
        ts.add([i, i * 2, 0], [i, -i], f"s{i}")
    again = TrainingSet.from_arrays(3, 2, ts.arrays())
    assert np.array_equal(again.x, ts.x) and np.array_equal(again.stamps, ts.stamps)
    assert again.version == ts.version and again.evicted == ts.evicted
    bad = ts.arrays()
    bad["y"] = bad["y"][:, :1]
    with pytest.raises(ValueError):
        TrainingSet.from_arrays(3, 2, bad)


def test_after_a_shift_of_the_mapping_new_samples_displace_the_old_ones():
    """Online adaptation: a camera moved, so the same inputs now need other outputs."""
    rng = np.random.default_rng(11)

    def old_mapping(x):
        return 10 * x[:, :1] + 5 * x[:, 1:]

    def new_mapping(x):  # the perturbed robot
        return 10 * x[:, :1] + 5 * x[:, 1:] + 3.0

    net = Network("shift", ["a", "b"], ["out"], 4, Scaler([0, 0], [1, 1]), Scaler.for_outputs([-1.0], [20.0]),
                  seed=1, max_samples=100, supersede_radius=0.02)
    xs = rng.uniform(0, 1, (100, 2))
    for x, y in zip(xs, old_mapping(xs)):
        net.add(x, y, "before")
    trainer_rng = np.random.default_rng(12)
    net.train(20000, trainer_rng)
    probe = rng.uniform(0, 1, (200, 2))
    assert net.error(probe, old_mapping(probe)) < 0.5
    assert net.error(probe, new_mapping(probe)) > 2.0
    fresh = rng.uniform(0, 1, (300, 2))
    for x, y in zip(fresh, new_mapping(fresh)):
        net.add(x, y, "after")
        net.train(100, trainer_rng)  # the background trainer keeps going meanwhile
    sources = net.training_set.sources
    assert len(sources) == 100
    assert np.mean(sources == "before") < 0.1
    # coverage kept: every point of the square has a stored sample within 0.2
    grid = np.stack(np.meshgrid(np.linspace(0, 1, 11), np.linspace(0, 1, 11)), -1).reshape(-1, 2)
    nearest = np.min(np.linalg.norm(grid[:, None, :] - net.training_set.x[None], axis=2), axis=1)
    assert nearest.max() < 0.2
    net.train(20000, trainer_rng)
    assert net.error(probe, new_mapping(probe)) < 0.6


def test_an_observation_the_net_misses_replaces_the_samples_around_it():
    """Stale-sample replacement: only where the prediction misses by more than the threshold,
    only within the radius, and the newest sample itself is kept."""
    net = Network("stale", ["a", "b"], ["out"], 4, Scaler([0, 0], [1, 1]), Scaler.for_outputs([-1.0], [20.0]),
                  seed=2, max_samples=200, supersede_radius=0.0)
    rng = np.random.default_rng(3)
    xs = rng.uniform(0, 1, (150, 2))
    for x in xs:
        net.add(x, [10 * x[0] + 5 * x[1]], "before")
    net.train(20000, np.random.default_rng(4))
    x = np.array([0.5, 0.5])
    near = np.linalg.norm(xs - x, axis=1) <= 0.1
    # Agreeing with the net: nothing is dropped.
    net.add(x, [7.5], "agrees", stale_error=1.0, stale_radius=0.1)
    assert len(net.training_set) == 151
    # Contradicting it by 3: the old samples within 0.1 go, the rest and the new one stay.
    net.add(x, [10.5], "contradicts", stale_error=1.0, stale_radius=0.1)
    sources = list(net.training_set.sources)
    assert len(sources) == 151 - int(near.sum()) - 1 + 1
    assert sources.count("contradicts") == 1 and sources.count("agrees") == 0
    remaining = net.training_set.x[net.training_set.sources == "before"]
    assert np.all(np.linalg.norm(remaining - x, axis=1) > 0.1)
    assert net.training_set.discarded == int(near.sum()) + 1


def test_retiring_samples_older_than_a_stamp():
    ts = TrainingSet(2, 1, max_size=10)
    for k in range(5):
        ts.add([float(k), 0.0], [float(k)], "old")
    cut = ts.next_stamp
    for k in range(3):
        ts.add([float(k), 1.0], [float(k)], "new")
    assert ts.discard_older_than(cut) == 5
    assert list(ts.sources) == ["new"] * 3 and list(ts.stamps) == [6, 7, 8]
    ts.add([9.0, 9.0], [1.0], "after")  # the set keeps working after compaction
    assert len(ts) == 4 and ts.stamps[-1] == 9


# --------------------------------------------------------------------------------------
# Background trainer
# --------------------------------------------------------------------------------------


def _reaching_with_samples(n: int = 63) -> Network:
    pixels, joints = StereoArm().sweep(n, np.random.default_rng(n))
    net = reaching_net(joint_ranges_deg=JOINT_RANGES)
    for p, j in zip(pixels, joints):
        net.add(p, j, "sweep")
    return net


def _wait_until(condition, what: str, limit_s: float = 30.0) -> None:
    deadline = time.monotonic() + limit_s
    while not condition():
        if time.monotonic() > deadline:
            pytest.fail(f"gave up waiting for {what}")
        time.sleep(0.01)


def test_background_trainer_improves_every_network_and_closes():
    reaching = _reaching_with_samples()
    turning = centering_net()
    for d in np.linspace(-120, 120, 25):
        turning.add([d, d * 0.9], [np.clip(-0.1 * d, -20, 20)])
    empty = approaching_net()
    before = reaching.error(), turning.error()
    trainer = BackgroundTrainer([reaching, turning, empty], steps_per_round=200, seed=3)
    try:
        assert any(t.name == THREAD_NAME for t in threading.enumerate())
        _wait_until(lambda: trainer.stats()["networks"]["reaching"]["steps"] >= 30000, "30000 reaching steps")
        stats = trainer.stats(errors=True)
    finally:
        trainer.close()
    assert not trainer.running
    assert stats["networks"]["approaching"]["steps"] == 0  # empty set: skipped
    assert stats["networks"]["centering"]["steps"] > 0
    assert stats["steps_per_s"] > 0 and stats["rounds"] > 0
    assert reaching.error() < before[0] / 3 and turning.error() < before[1] / 3
    assert stats["networks"]["reaching"]["error"] == pytest.approx(reaching.error(), rel=0.5)
    trainer.close()  # idempotent
    assert not any(t.name == THREAD_NAME for t in threading.enumerate())


def test_pause_stops_training_and_resume_restarts_it():
    net = _reaching_with_samples(22)
    with BackgroundTrainer([net], seed=4) as trainer:
        _wait_until(lambda: net.version > 0, "first training")
        trainer.pause()
        assert trainer.paused and trainer.stats()["paused"]
        frozen = net.version, net.steps_trained
        time.sleep(0.1)
        assert (net.version, net.steps_trained) == frozen
        assert trainer.train_now(net, 500) == 500  # synchronous training works while paused
        assert net.steps_trained == frozen[1] + 500
        assert trainer.stats()["networks"]["reaching"]["steps_now"] == 500
        trainer.resume()
        _wait_until(lambda: net.steps_trained > frozen[1] + 500, "training after resume")


def test_train_now_runs_beside_the_background_thread():
    net = _reaching_with_samples(22)
    with BackgroundTrainer([net], seed=5) as trainer:
        done = trainer.train_now(net, 2000, np.random.default_rng(0))
        assert done == 2000
        predictions = [net.predict([100.0, 100.0, 120.0, 110.0]) for _ in range(200)]
    assert all(np.all(np.isfinite(p)) for p in predictions)


def test_a_failing_network_does_not_stop_the_others(monkeypatch):
    good = _reaching_with_samples(22)
    bad = centering_net()
    bad.add([10.0, 10.0], [1.0])

    def broken(n_steps, rng):
        raise RuntimeError("simulated training failure")

    monkeypatch.setattr(bad, "train", broken)
    with BackgroundTrainer([bad, good], seed=6) as trainer:
        _wait_until(lambda: good.steps_trained >= 2000 and trainer.stats()["networks"]["centering"]["failures"] > 1,
                    "the good network to train despite the bad one")
        assert trainer.running


def test_unregister_and_register_while_running():
    a = _reaching_with_samples(22)
    b = centering_net()
    b.add([5.0, 5.0], [-1.0])
    with BackgroundTrainer([a], seed=7) as trainer:
        trainer.register(b)
        _wait_until(lambda: b.steps_trained > 0, "the newly registered network to train")
        trainer.unregister("reaching")
        steps = a.steps_trained
        time.sleep(0.05)
        assert a.steps_trained == steps
        assert set(trainer.networks) == {"centering"}


def test_duty_below_one_still_trains():
    net = _reaching_with_samples(22)
    with BackgroundTrainer([net], duty=0.3, seed=8):
        _wait_until(lambda: net.steps_trained >= 1000, "training at 30% duty")
    with pytest.raises(ValueError):
        BackgroundTrainer(duty=0.0, start=False)


def test_settle_steps_stop_training_an_unchanged_set_until_it_changes():
    net = _reaching_with_samples(22)
    with BackgroundTrainer([net], settle_steps=1000, seed=9) as trainer:
        _wait_until(lambda: trainer.stats()["networks"]["reaching"]["settled"], "the set to settle")
        settled = net.steps_trained
        assert 1000 <= settled < 1000 + trainer.steps_per_round + 1
        time.sleep(0.2)
        assert net.steps_trained == settled  # nothing new: no CPU spent
        net.add([101.0, 99.0, 121.0, 108.0], [1.0, 80.0, -60.0])
        _wait_until(lambda: net.steps_trained >= settled + 1000, "training after the set changed")
    with pytest.raises(ValueError):
        BackgroundTrainer(settle_steps=0, start=False)
