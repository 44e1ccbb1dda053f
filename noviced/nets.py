"""NOVICE's neural networks and their training sets (paper section 5).

This module owns:

* ``MLP`` — a fully connected feed-forward net of sigmoid units trained exactly as the
  paper says: weights and biases initialised uniformly in 0..0.2, back-propagation with
  the generalised delta rule, one example at a time, learning rate 0.3, momentum 0.9,
  targets only in 0.25..0.75.
* ``Scaler`` and ``GaussianCode`` — how physical values (pixels, degrees) become unit
  activations and back.
* ``TrainingSet`` — each network's bounded store of (input, output) samples in physical
  units, with its eviction policy.
* ``Network`` — an MLP (or an ensemble of them) with its scalers and its training set:
  ``predict`` in physical units, ``train`` from random samples of its own set, ``error``.
* Factories with the paper's shapes: approaching 2-3-1, centering and paralleling 2-4-1
  (and their 15-unit Gaussian-output variants), reaching 4-16-3, adjusting 8-16-3.

Shapes (paper sections 5.1-5.4; hidden sizes the paper leaves open are choices)
-------------------------------------------------------------------------------
approaching 2-3-1 (E_LY, E_RY -> 1 legal / 0 illegal, threshold 0.5); centering and
paralleling 2-4-1 (the paper's Figure 4 draws a small hidden layer; 4 units fit these
near-linear maps to a fraction of a degree, bench section 5); their Gaussian variants
2-8-15 (more hidden units, because 15 output units share them); reaching 4-16-3;
adjusting 8-16-3 (as wide as reaching: the inverse differential kinematics is about as
hard as the reaching map, over a small region).

Scaling (documented choice)
---------------------------
Inputs are mapped linearly from a fixed physical range to -1..1 (centred inputs: with the
paper's all-positive initial weights, 0..1 inputs start every hidden unit on the same side
of its sigmoid; the bench compares both). Values outside the range are not clipped; they
extrapolate linearly, which the net tolerates. Outputs are mapped linearly from a fixed
physical range to the paper's 0.25..0.75, so targets never ask the sigmoid for more than
its middle half. The ranges are fixed at construction from what the training procedure
knows (pixel ranges from the image size, joint ranges from the sweep the reaching
procedure performs, rotation ranges from the turns the turning procedures make) and are
stored with the network; ``Scaler.fit`` offers the alternative of fitting them to the
first samples with a margin. A decoded prediction is *not* clipped to the output range:
a reaching prediction beyond a joint's sweep range is how the network says "unreachable"
(paper 4.4, ``reachable``).

Training-set eviction (documented choice)
-----------------------------------------
Samples are kept in physical units. Distances are measured in the input space normalised
by the input scaler's span (each input dimension counts 0..1 over its range).

1. *Supersede*: a new sample closer than ``supersede_radius`` to a stored sample replaces
   the nearest such sample, full or not: a newer observation of the same place is an
   observation of the current mapping (what online adaptation after a camera perturbation
   needs: stale and fresh samples of one region never coexist and fight).
2. *Full*: otherwise, when the set holds ``max_size`` samples, the new sample replaces the
   oldest of its ``eviction_neighbours`` (default 3) nearest stored samples, counting only
   those no farther than twice the nearest one. Only a close neighbour is ever displaced,
   so the coverage of the input space is kept (a sample in a sparse region is only
   displaced by one landing next to it), and new data overwrites stale data in the same
   region. Taking the oldest of the close neighbours rather than the single nearest makes
   stale data leave several times faster at the same coverage (simulated with uniform
   inputs, after 3 x max_size new samples: 2-D 2.4% of the old samples remain instead of
   11%, 4-D 0.8% instead of 9%; the largest coverage gap is unchanged).
   ``eviction_neighbours=1`` is the plain nearest-neighbour rule.
3. Otherwise the sample is appended.

Thread safety: the control path calls ``predict`` while the background trainer calls
``train``. Training works on the network's own working copy of the weights under a
per-network lock and publishes an immutable snapshot after each batch of steps (copy on
write); ``predict`` reads only the latest snapshot, so it never sees half-updated weights
and never waits for the trainer's lock.
"""

from __future__ import annotations

import itertools
import logging
import math
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass
from typing import Any, Protocol

import numpy as np

log = logging.getLogger(__name__)

PAPER_LEARNING_RATE = 0.3
PAPER_MOMENTUM = 0.9
PAPER_INIT_RANGE = (0.0, 0.2)
OUTPUT_LOW = 0.25  # the paper uses only the middle half of the sigmoid
OUTPUT_HIGH = 0.75
INPUT_LOW = -1.0
INPUT_HIGH = 1.0
APPROACH_THRESHOLD = 0.5  # approaching net output (physical 0 = illegal, 1 = legal)
GAUSSIAN_UNITS = 15
GAUSSIAN_SPREAD = 10.0  # x_i = exp(-d_i^2 / 10), paper equation (6)

MAX_TRAINING_SET = 1_000_000  # far beyond any use; bounds what a damaged stored state can allocate
_TARGET_SLACK = 1e-9
_NEIGHBOUR_REACH = 2.0  # eviction considers neighbours up to this multiple of the nearest distance

Params = tuple[tuple[np.ndarray, np.ndarray], ...]  # ((W, b) per layer), read-only


def _sigmoid(z: np.ndarray) -> np.ndarray:
    # The tanh form is the same function as 1 / (1 + e^-z) and cannot overflow.
    return 0.5 + 0.5 * np.tanh(0.5 * z)


def _forward(params: Params, x: np.ndarray) -> np.ndarray:
    """Output activations for one example (n_in,) or a batch (m, n_in)."""
    a = x
    for w, b in params:
        a = _sigmoid(a @ w.T + b)
    return a


def _frozen(arrays: Sequence[np.ndarray]) -> list[np.ndarray]:
    copies = []
    for array in arrays:
        copy = np.array(array, dtype=np.float64, copy=True)
        copy.setflags(write=False)
        copies.append(copy)
    return copies


# ---------------------------------------------------------------------------------------
# The multi-layer perceptron
# ---------------------------------------------------------------------------------------


class MLP:
    """Fully connected sigmoid layers trained with the paper's generalised delta rule.

    ``sizes`` lists the units per layer, inputs first (``[4, 16, 3]`` is the reaching net).
    A unit computes ``sigmoid(sum_i w_i input_i + bias)``; the bias is a weight from a
    constant input of 1 and is initialised and updated like any other weight.
    """

    def __init__(
        self,
        sizes: Sequence[int],
        rng_seed: int,
        learning_rate: float = PAPER_LEARNING_RATE,
        momentum: float = PAPER_MOMENTUM,
        init_range: tuple[float, float] = PAPER_INIT_RANGE,
    ) -> None:
        sizes = [int(n) for n in sizes]
        if len(sizes) < 2 or min(sizes) < 1:
            raise ValueError(f"an MLP needs at least an input and an output layer of >= 1 unit, got {sizes}")
        low, high = (float(v) for v in init_range)
        if not (math.isfinite(low) and math.isfinite(high) and low <= high):
            raise ValueError(f"init_range must be finite (low, high) with low <= high, got {init_range}")
        self.sizes = sizes
        self.learning_rate = float(learning_rate)
        self.momentum = float(momentum)
        self.init_range = (low, high)
        self.rng_seed = int(rng_seed)
        rng = np.random.default_rng(self.rng_seed)
        self.weights = [rng.uniform(low, high, size=(n_out, n_in)) for n_in, n_out in itertools.pairwise(sizes)]
        self.biases = [rng.uniform(low, high, size=n_out) for n_out in sizes[1:]]
        # Delta w(n) of equation (5): the previous update, which momentum carries over.
        self.weight_deltas = [np.zeros_like(w) for w in self.weights]
        self.bias_deltas = [np.zeros_like(b) for b in self.biases]
        self.steps = 0
        self._adam: dict[str, Any] | None = None

    @property
    def n_inputs(self) -> int:
        return self.sizes[0]

    @property
    def n_outputs(self) -> int:
        return self.sizes[-1]

    def params(self) -> Params:
        """The live weights as ((W, b), ...) — not a copy; see ``snapshot``."""
        return tuple(zip(self.weights, self.biases))

    def snapshot(self) -> Params:
        """A read-only copy of the weights that later training cannot change."""
        return tuple(zip(_frozen(self.weights), _frozen(self.biases)))

    def forward(self, x: np.ndarray | Sequence[float]) -> np.ndarray:
        """Output activations for one example (shape (n_in,)) or a batch (shape (m, n_in))."""
        x = np.asarray(x, dtype=np.float64)
        if x.shape[-1] != self.n_inputs or x.ndim not in (1, 2):
            raise ValueError(f"expected input shape ({self.n_inputs},) or (m, {self.n_inputs}), got {x.shape}")
        return _forward(self.params(), x)

    def activations(self, x: np.ndarray | Sequence[float]) -> list[np.ndarray]:
        """Every layer's activations for one example, inputs first (for inspection and tests)."""
        a = np.asarray(x, dtype=np.float64)
        layers = [a]
        for w, b in self.params():
            a = _sigmoid(w @ a + b)
            layers.append(a)
        return layers

    def train_step(self, x: np.ndarray | Sequence[float], t: np.ndarray | Sequence[float]) -> float:
        """One presentation of one example; returns the squared error 0.5 sum (t-o)^2 before it.

        Targets must lie in 0.25..0.75 (the paper's output range).
        """
        x = np.asarray(x, dtype=np.float64)
        t = np.asarray(t, dtype=np.float64)
        if x.shape != (self.n_inputs,) or t.shape != (self.n_outputs,):
            raise ValueError(f"expected x shape ({self.n_inputs},) and t shape ({self.n_outputs},), "
                             f"got {x.shape}, {t.shape}")
        if not (t.min() >= OUTPUT_LOW - _TARGET_SLACK and t.max() <= OUTPUT_HIGH + _TARGET_SLACK):
            raise ValueError(f"targets must lie in {OUTPUT_LOW}..{OUTPUT_HIGH}, got {t.tolist()}")
        if not np.all(np.isfinite(x)):
            raise ValueError(f"input is not finite: {x.tolist()}")
        return self._train_step(x, t)

    def _train_step(self, x: np.ndarray, t: np.ndarray) -> float:
        """The generalised delta rule, equations (3)-(5), without argument checks."""
        weights, biases = self.weights, self.biases
        layers = [x]
        a = x
        for w, b in zip(weights, biases):
            a = _sigmoid(w @ a + b)
            layers.append(a)
        out = layers[-1]
        error = t - out
        delta = error * out * (1.0 - out)  # (3): output units
        eta, alpha = self.learning_rate, self.momentum
        for layer in range(len(weights) - 1, -1, -1):
            below = layers[layer]
            w = weights[layer]
            # (4) uses the weights as they were before this presentation's update.
            next_delta = below * (1.0 - below) * (delta @ w) if layer else None
            dw = self.weight_deltas[layer]
            db = self.bias_deltas[layer]
            # (5): dw(n+1) = eta delta_j o_i + alpha dw(n); both updated in place.
            dw *= alpha
            dw += eta * np.outer(delta, below)
            db *= alpha
            db += eta * delta
            w += dw
            biases[layer] += db
            delta = next_delta
        self.steps += 1
        return 0.5 * float(error @ error)

    def train_batch_adam(
        self, x: np.ndarray, t: np.ndarray, learning_rate: float = 0.01,
        beta1: float = 0.9, beta2: float = 0.999, epsilon: float = 1e-8,
    ) -> float:
        """Option beyond the paper: one Adam update on a mini-batch (same loss, same units).

        Returns the mean squared error 0.5 sum (t-o)^2 over the batch before the update.
        The Adam moments live beside the paper's momentum terms and are not stored.
        """
        x = np.atleast_2d(np.asarray(x, dtype=np.float64))
        t = np.atleast_2d(np.asarray(t, dtype=np.float64))
        if self._adam is None:
            self._adam = {
                "m": [np.zeros_like(p) for p in (*self.weights, *self.biases)],
                "v": [np.zeros_like(p) for p in (*self.weights, *self.biases)],
                "t": 0,
            }
        layers = [x]
        a = x
        for w, b in zip(self.weights, self.biases):
            a = _sigmoid(a @ w.T + b)
            layers.append(a)
        out = layers[-1]
        error = t - out
        batch = x.shape[0]
        # Gradient of the loss 0.5 sum (t-o)^2 / batch: the delta rule's signal, negated.
        delta = -error * out * (1.0 - out)
        grads_w: list[np.ndarray] = [np.empty(0)] * len(self.weights)
        grads_b: list[np.ndarray] = [np.empty(0)] * len(self.weights)
        for layer in range(len(self.weights) - 1, -1, -1):
            below = layers[layer]
            grads_w[layer] = delta.T @ below / batch
            grads_b[layer] = delta.mean(axis=0)
            if layer:
                delta = below * (1.0 - below) * (delta @ self.weights[layer])
        state = self._adam
        state["t"] += 1
        step = state["t"]
        correction = math.sqrt(1.0 - beta2**step) / (1.0 - beta1**step)
        for param, grad, m, v in zip((*self.weights, *self.biases), (*grads_w, *grads_b), state["m"], state["v"]):
            m *= beta1
            m += (1.0 - beta1) * grad
            v *= beta2
            v += (1.0 - beta2) * grad * grad
            param -= learning_rate * correction * m / (np.sqrt(v) + epsilon)
        self.steps += batch
        return 0.5 * float(np.mean(np.sum(error * error, axis=1)))

    def state(self) -> dict[str, Any]:
        """Plain dict of arrays and hyper-parameters (what the store writes)."""
        return {
            "sizes": list(self.sizes),
            "rng_seed": self.rng_seed,
            "learning_rate": self.learning_rate,
            "momentum": self.momentum,
            "init_range": list(self.init_range),
            "steps": self.steps,
            "weights": [w.copy() for w in self.weights],
            "biases": [b.copy() for b in self.biases],
            "weight_deltas": [d.copy() for d in self.weight_deltas],
            "bias_deltas": [d.copy() for d in self.bias_deltas],
        }

    @classmethod
    def from_state(cls, state: Mapping[str, Any]) -> MLP:
        """Rebuild from ``state()``; raises ValueError naming what is malformed."""
        sizes = [int(n) for n in state["sizes"]]
        mlp = cls(sizes, int(state["rng_seed"]), float(state["learning_rate"]), float(state["momentum"]),
                  tuple(float(v) for v in state["init_range"]))  # type: ignore[arg-type]  # MLP checks the pair
        expected_w = [(n_out, n_in) for n_in, n_out in itertools.pairwise(sizes)]
        expected_b = [(n_out,) for n_out in sizes[1:]]
        for key, shapes in (("weights", expected_w), ("biases", expected_b),
                            ("weight_deltas", expected_w), ("bias_deltas", expected_b)):
            arrays = list(state[key])
            if len(arrays) != len(shapes):
                raise ValueError(f"MLP state: {key} has {len(arrays)} layers, sizes {sizes} need {len(shapes)}")
            checked = []
            for index, (array, shape) in enumerate(zip(arrays, shapes)):
                array = np.asarray(array)
                if array.shape != shape or array.dtype != np.float64:
                    raise ValueError(f"MLP state: {key}[{index}] is {array.dtype}{array.shape}, "
                                     f"expected float64{shape}")
                if not np.all(np.isfinite(array)):
                    raise ValueError(f"MLP state: {key}[{index}] holds non-finite values")
                checked.append(np.array(array, copy=True))
            setattr(mlp, key, checked)
        mlp.steps = int(state["steps"])
        return mlp

    def copy(self) -> MLP:
        return MLP.from_state(self.state())


# ---------------------------------------------------------------------------------------
# Scaling between physical units and unit activations
# ---------------------------------------------------------------------------------------


class OutputCode(Protocol):
    """How a network's output units encode its physical outputs."""

    n_values: int  # physical output values
    n_units: int  # network output units

    def encode(self, y: np.ndarray) -> np.ndarray: ...

    def decode(self, a: np.ndarray) -> np.ndarray: ...

    def check(self, y: np.ndarray) -> np.ndarray: ...

    def state(self) -> dict[str, Any]: ...


class Scaler:
    """Per-dimension linear map between a physical range [lo, hi] and a unit range [net_lo, net_hi].

    Used for inputs (default unit range -1..1) and, with ``Scaler.for_outputs``, for
    outputs (0.25..0.75). ``decode`` is the exact inverse of ``encode``; neither clips.
    """

    def __init__(self, lo: Sequence[float], hi: Sequence[float],
                 net_lo: float = INPUT_LOW, net_hi: float = INPUT_HIGH) -> None:
        lo_a = np.atleast_1d(np.asarray(lo, dtype=np.float64)).copy()
        hi_a = np.atleast_1d(np.asarray(hi, dtype=np.float64)).copy()
        if lo_a.shape != hi_a.shape or lo_a.ndim != 1:
            raise ValueError(f"lo and hi must be equal-length 1-D, got {lo_a.shape} and {hi_a.shape}")
        if not (np.all(np.isfinite(lo_a)) and np.all(np.isfinite(hi_a)) and np.all(hi_a > lo_a)):
            raise ValueError(f"every range needs finite lo < hi, got lo={lo_a.tolist()} hi={hi_a.tolist()}")
        if not (math.isfinite(net_lo) and math.isfinite(net_hi) and net_hi > net_lo):
            raise ValueError(f"unit range needs net_lo < net_hi, got {net_lo}, {net_hi}")
        lo_a.setflags(write=False)
        hi_a.setflags(write=False)
        self.lo, self.hi = lo_a, hi_a
        self.net_lo, self.net_hi = float(net_lo), float(net_hi)
        self._gain = (self.net_hi - self.net_lo) / (hi_a - lo_a)
        self.n_values = self.n_units = int(lo_a.size)

    @classmethod
    def for_outputs(cls, lo: Sequence[float], hi: Sequence[float]) -> Scaler:
        """Outputs: the physical range onto the paper's 0.25..0.75."""
        return cls(lo, hi, OUTPUT_LOW, OUTPUT_HIGH)

    @classmethod
    def fit(cls, samples: np.ndarray, margin: float = 0.1,
            net_lo: float = INPUT_LOW, net_hi: float = INPUT_HIGH) -> Scaler:
        """The alternative to fixed ranges: the samples' range widened by ``margin`` of its span
        on each side (a flat dimension gets a span of 1 unit around its value)."""
        samples = np.atleast_2d(np.asarray(samples, dtype=np.float64))
        if samples.shape[0] < 1 or not np.all(np.isfinite(samples)):
            raise ValueError("Scaler.fit needs at least one finite sample")
        lo, hi = samples.min(axis=0), samples.max(axis=0)
        span = np.where(hi > lo, hi - lo, 1.0)
        centre = (lo + hi) / 2.0
        half = span * (0.5 + margin)
        return cls(centre - half, centre + half, net_lo, net_hi)

    @property
    def span(self) -> np.ndarray:
        return self.hi - self.lo

    def encode(self, x: np.ndarray | Sequence[float]) -> np.ndarray:
        x = np.asarray(x, dtype=np.float64)
        return self.net_lo + (x - self.lo) * self._gain

    def decode(self, u: np.ndarray | Sequence[float]) -> np.ndarray:
        u = np.asarray(u, dtype=np.float64)
        return self.lo + (u - self.net_lo) / self._gain

    def check(self, y: np.ndarray) -> np.ndarray:
        """Validate training outputs: inside [lo, hi] (a hair of rounding is clipped), else ValueError."""
        y = np.asarray(y, dtype=np.float64)
        slack = 1e-9 * (self.hi - self.lo)
        if not np.all(np.isfinite(y)) or np.any(y < self.lo - slack) or np.any(y > self.hi + slack):
            raise ValueError(f"output {y.tolist()} outside the network's range "
                             f"lo={self.lo.tolist()} hi={self.hi.tolist()}")
        return np.clip(y, self.lo, self.hi)

    def state(self) -> dict[str, Any]:
        return {"type": "linear", "lo": self.lo.tolist(), "hi": self.hi.tolist(),
                "net_lo": self.net_lo, "net_hi": self.net_hi}

    def __repr__(self) -> str:
        return f"Scaler(lo={self.lo.tolist()}, hi={self.hi.tolist()}, net={self.net_lo}..{self.net_hi})"


class GaussianCode:
    """The paper's 15-unit Gaussian output layer for one physical value (a rotation).

    Unit i stands for rotation r_i on a fixed, evenly spaced grid. For a correct rotation r
    at (fractional) unit position u, the desired activation of unit i is
    x_i = exp(-d_i^2 / 10) with d_i = i - u (paper equation 6; a fractional u keeps the
    sub-unit information). Activations x in 0..1 are mapped to the net's 0.25..0.75 as
    0.25 + 0.5 x.

    The grid extends ``margin_units`` beyond the rotation range on each side: the range
    itself spans units margin..14-margin, so the Gaussian of a rotation at either end of
    the range is not cut off by the end of the layer (a cut Gaussian biases any weighted
    mean inwards by up to a unit).

    Decoding: the peak unit k, then the activation-weighted mean of unit positions over the
    contiguous run of units around k whose activation exceeds ``floor`` times the peak's,
    with weights x_i - floor * x_k (subtracting the floor keeps the weights symmetric about
    the true centre, so the mean is unbiased; measured round-trip error < 0.01 unit).
    """

    def __init__(self, lo: float, hi: float, units: int = GAUSSIAN_UNITS, spread: float = GAUSSIAN_SPREAD,
                 margin_units: int = 3, floor: float = 0.4) -> None:
        if not (math.isfinite(lo) and math.isfinite(hi) and hi > lo):
            raise ValueError(f"Gaussian code needs a finite range lo < hi, got {lo}, {hi}")
        if units < 3 or not 0 <= margin_units < (units - 1) / 2:
            raise ValueError(f"Gaussian code needs >= 3 units and margin < half of them, got {units}, {margin_units}")
        if spread <= 0 or not 0.0 <= floor < 1.0:
            raise ValueError(f"Gaussian code needs spread > 0 and 0 <= floor < 1, got {spread}, {floor}")
        self.lo, self.hi = float(lo), float(hi)
        self.units = int(units)
        self.spread = float(spread)
        self.margin_units = int(margin_units)
        self.floor = float(floor)
        self.n_values = 1
        self.n_units = self.units
        self._per_unit = (self.hi - self.lo) / (self.units - 1 - 2 * self.margin_units)
        self._positions = np.arange(self.units, dtype=np.float64)

    @property
    def rotations(self) -> np.ndarray:
        """r_i: the value each unit stands for."""
        return self.lo + (self._positions - self.margin_units) * self._per_unit

    def unit_position(self, y: np.ndarray) -> np.ndarray:
        return self.margin_units + (np.asarray(y, dtype=np.float64) - self.lo) / self._per_unit

    def encode(self, y: np.ndarray | Sequence[float]) -> np.ndarray:
        """Physical value(s), shape (1,) or (m, 1), to desired unit activations (15,) or (m, 15)."""
        y = np.asarray(y, dtype=np.float64)
        u = self.unit_position(y)  # (..., 1) broadcasts against the unit positions
        x = np.exp(-((self._positions - u) ** 2) / self.spread)
        return OUTPUT_LOW + (OUTPUT_HIGH - OUTPUT_LOW) * x

    def decode(self, a: np.ndarray | Sequence[float]) -> np.ndarray:
        """Unit activations (15,) or (m, 15) to physical value(s) (1,) or (m, 1)."""
        a = np.asarray(a, dtype=np.float64)
        rows = np.atleast_2d(a)
        x = np.clip((rows - OUTPUT_LOW) / (OUTPUT_HIGH - OUTPUT_LOW), 0.0, 1.0)
        out = np.empty((rows.shape[0], 1))
        for row, xs in enumerate(x):
            k = int(np.argmax(xs))
            peak = xs[k]
            if peak <= 0.0:  # nothing active: fall back to the peak unit (the middle if all equal)
                out[row, 0] = self.lo + (k - self.margin_units) * self._per_unit
                continue
            cut = self.floor * peak
            first = k
            while first > 0 and xs[first - 1] > cut:
                first -= 1
            last = k
            while last < self.units - 1 and xs[last + 1] > cut:
                last += 1
            weights = xs[first:last + 1] - cut
            total = weights.sum()
            u = float(weights @ self._positions[first:last + 1] / total) if total > 0 else float(k)
            out[row, 0] = self.lo + (u - self.margin_units) * self._per_unit
        return out[0] if a.ndim == 1 else out

    def check(self, y: np.ndarray) -> np.ndarray:
        y = np.asarray(y, dtype=np.float64)
        slack = 1e-9 * (self.hi - self.lo)
        if y.shape != (1,) or not np.all(np.isfinite(y)) or y[0] < self.lo - slack or y[0] > self.hi + slack:
            raise ValueError(f"output {y.tolist()} outside the Gaussian code's range {self.lo}..{self.hi}")
        return np.clip(y, self.lo, self.hi)

    def state(self) -> dict[str, Any]:
        return {"type": "gaussian", "lo": self.lo, "hi": self.hi, "units": self.units, "spread": self.spread,
                "margin_units": self.margin_units, "floor": self.floor}

    def __repr__(self) -> str:
        return f"GaussianCode({self.lo}..{self.hi}, units={self.units}, margin={self.margin_units})"


def code_from_state(state: Mapping[str, Any]) -> Scaler | GaussianCode:
    """Rebuild a Scaler or GaussianCode from its ``state()``."""
    kind = state["type"]
    if kind == "linear":
        return Scaler(state["lo"], state["hi"], float(state["net_lo"]), float(state["net_hi"]))
    if kind == "gaussian":
        return GaussianCode(float(state["lo"]), float(state["hi"]), int(state["units"]), float(state["spread"]),
                            int(state["margin_units"]), float(state["floor"]))
    raise ValueError(f"unknown output code type {kind!r}")


# ---------------------------------------------------------------------------------------
# Training sets
# ---------------------------------------------------------------------------------------


class TrainingSet:
    """A network's bounded set of samples in physical units; eviction policy in the module doc.

    ``input_scale`` is the per-input span used to normalise distances (the input scaler's
    hi - lo); ``supersede_radius`` is in that normalised space (0 disables superseding).
    Safe to ``add`` from one thread while another trains from the set.
    """

    def __init__(self, n_inputs: int, n_outputs: int, max_size: int = 500,
                 input_scale: Sequence[float] | np.ndarray | None = None, supersede_radius: float = 0.0,
                 eviction_neighbours: int = 3) -> None:
        if n_inputs < 1 or n_outputs < 1 or not 1 <= max_size <= MAX_TRAINING_SET:
            raise ValueError(f"TrainingSet needs n_inputs, n_outputs >= 1 and 1 <= max_size <= {MAX_TRAINING_SET}, "
                             f"got {n_inputs}, {n_outputs}, {max_size}")
        scale = np.ones(n_inputs) if input_scale is None else np.asarray(input_scale, dtype=np.float64)
        if scale.shape != (n_inputs,) or not np.all(scale > 0):
            raise ValueError(f"input_scale must be {n_inputs} positive spans, got {scale.tolist()}")
        if not (supersede_radius >= 0 and math.isfinite(supersede_radius)):
            raise ValueError(f"supersede_radius must be >= 0, got {supersede_radius}")
        self.n_inputs, self.n_outputs, self.max_size = int(n_inputs), int(n_outputs), int(max_size)
        self.input_scale = scale
        self.supersede_radius = float(supersede_radius)
        if eviction_neighbours < 1:
            raise ValueError(f"eviction_neighbours must be >= 1, got {eviction_neighbours}")
        self.eviction_neighbours = int(eviction_neighbours)
        self._x = np.zeros((self.max_size, self.n_inputs))
        self._y = np.zeros((self.max_size, self.n_outputs))
        self._source = np.zeros(self.max_size, dtype="<U32")
        self._stamp = np.zeros(self.max_size, dtype=np.int64)  # insertion order, 1-based
        self._time = np.zeros(self.max_size, dtype=np.float64)  # wall-clock time of insertion
        self._count = 0
        self._next_stamp = 1
        self.version = 0  # bumped by every add
        self.superseded = 0
        self.evicted = 0
        self.discarded = 0  # dropped by discard_near (contradicted by a newer observation)
        self._lock = threading.Lock()
        # Told of every change (with the lock held, so in order): the sample journal's hook.
        self.on_change: Callable[[dict[str, Any]], None] | None = None

    def __len__(self) -> int:
        return self._count

    def add(self, x: Sequence[float] | np.ndarray, y: Sequence[float] | np.ndarray, source: str = "",
            when: float | None = None) -> str:
        """Store one sample; returns what happened: "added", "superseded" or "evicted" (a neighbour).

        ``source`` says where the sample came from (e.g. "sweep", "online"); up to 32 characters
        are kept. ``when``: its time of collection (default now; a journal replay passes it).
        """
        x = np.asarray(x, dtype=np.float64).reshape(-1)
        y = np.asarray(y, dtype=np.float64).reshape(-1)
        if x.shape != (self.n_inputs,) or y.shape != (self.n_outputs,):
            raise ValueError(f"sample needs {self.n_inputs} inputs and {self.n_outputs} outputs, "
                             f"got {x.size} and {y.size}")
        if not (np.all(np.isfinite(x)) and np.all(np.isfinite(y))):
            raise ValueError(f"sample is not finite: x={x.tolist()} y={y.tolist()}")
        source = str(source)[:32]
        with self._lock:
            slot, action = self._slot_for(x)
            self._x[slot] = x
            self._y[slot] = y
            self._source[slot] = source
            self._stamp[slot] = self._next_stamp
            self._time[slot] = time.time() if when is None else when
            self._next_stamp += 1
            self.version += 1
            if self.on_change is not None:
                self.on_change({"v": self.version, "op": "add", "x": x, "y": y, "src": source,
                                "t": float(self._time[slot])})
        return action

    def _slot_for(self, x: np.ndarray) -> tuple[int, str]:
        n = self._count
        if n:
            d2 = np.sum(((self._x[:n] - x) / self.input_scale) ** 2, axis=1)
            nearest = int(np.argmin(d2))
            if d2[nearest] <= self.supersede_radius**2 and self.supersede_radius > 0:
                self.superseded += 1
                return nearest, "superseded"
            if n >= self.max_size:
                self.evicted += 1
                k = min(self.eviction_neighbours, n)
                if k == 1:
                    return nearest, "evicted"
                neighbours = np.argpartition(d2, k - 1)[:k]
                # Squared distances: "no farther than twice the nearest" is a factor 4.
                close = neighbours[d2[neighbours] <= _NEIGHBOUR_REACH**2 * d2[nearest]]
                return int(close[np.argmin(self._stamp[close])]), "evicted"
        self._count += 1
        return n, "added"

    def discard_near(self, x: Sequence[float] | np.ndarray, radius: float) -> int:
        """Drop every sample whose input lies within ``radius`` (in input spans) of ``x``;
        returns how many. For a mapping that has changed there: its old samples now lie."""
        x = np.asarray(x, dtype=np.float64).reshape(-1)
        if x.shape != (self.n_inputs,):
            raise ValueError(f"discard_near needs {self.n_inputs} inputs, got {x.size}")
        with self._lock:
            n = self._count
            if not n or radius <= 0:
                return 0
            d2 = np.sum(((self._x[:n] - x) / self.input_scale) ** 2, axis=1)
            dropped = self._keep_only(np.flatnonzero(d2 > radius**2))
            if dropped and self.on_change is not None:
                self.on_change({"v": self.version, "op": "discard_near", "x": x, "r": float(radius)})
            return dropped

    def discard_older_than(self, stamp: int) -> int:
        """Drop every sample stored before insertion stamp ``stamp``; returns how many."""
        with self._lock:
            dropped = self._keep_only(np.flatnonzero(self._stamp[: self._count] >= stamp))
            if dropped and self.on_change is not None:
                self.on_change({"v": self.version, "op": "discard_older_than", "stamp": int(stamp)})
            return dropped

    def _keep_only(self, keep: np.ndarray) -> int:
        """Compact the set to the samples at indices ``keep`` (ascending); the lock is held."""
        dropped = self._count - keep.size
        if dropped:
            for array in (self._x, self._y, self._source, self._stamp, self._time):
                array[: keep.size] = array[keep]
            self._count = keep.size
            self.version += 1
            self.discarded += dropped
        return int(dropped)

    @property
    def next_stamp(self) -> int:
        """The insertion stamp the next sample will get."""
        with self._lock:
            return self._next_stamp

    def sample(self, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """One sample drawn uniformly at random (copies)."""
        with self._lock:
            if not self._count:
                raise IndexError("sample from an empty training set")
            i = int(rng.integers(0, self._count))
            return self._x[i].copy(), self._y[i].copy()

    def view(self) -> tuple[int, np.ndarray, np.ndarray]:
        """(version, x, y) copies taken atomically."""
        with self._lock:
            return self.version, self._x[: self._count].copy(), self._y[: self._count].copy()

    @property
    def x(self) -> np.ndarray:
        with self._lock:
            return self._x[: self._count].copy()

    @property
    def y(self) -> np.ndarray:
        with self._lock:
            return self._y[: self._count].copy()

    @property
    def sources(self) -> np.ndarray:
        with self._lock:
            return self._source[: self._count].copy()

    @property
    def stamps(self) -> np.ndarray:
        with self._lock:
            return self._stamp[: self._count].copy()

    def arrays(self) -> dict[str, Any]:
        """Everything needed to rebuild the set (what the store writes)."""
        with self._lock:
            n = self._count
            return {
                "max_size": self.max_size,
                "input_scale": self.input_scale.copy(),
                "supersede_radius": self.supersede_radius,
                "eviction_neighbours": self.eviction_neighbours,
                "x": self._x[:n].copy(),
                "y": self._y[:n].copy(),
                "source": self._source[:n].copy(),
                "stamp": self._stamp[:n].copy(),
                "time": self._time[:n].copy(),
                "next_stamp": self._next_stamp,
                "version": self.version,
                "superseded": self.superseded,
                "evicted": self.evicted,
            }

    @classmethod
    def from_arrays(cls, n_inputs: int, n_outputs: int, arrays: Mapping[str, Any]) -> TrainingSet:
        """Rebuild from ``arrays()``; raises ValueError naming what is malformed."""
        ts = cls(n_inputs, n_outputs, int(arrays["max_size"]), np.asarray(arrays["input_scale"], dtype=np.float64),
                 float(arrays["supersede_radius"]), int(arrays["eviction_neighbours"]))
        x = np.asarray(arrays["x"])
        y = np.asarray(arrays["y"])
        source = np.asarray(arrays["source"])
        stamp = np.asarray(arrays["stamp"])
        when = np.asarray(arrays["time"])
        n = x.shape[0] if x.ndim == 2 else -1
        if x.shape != (n, n_inputs) or y.shape != (n, n_outputs) or x.dtype != np.float64 or y.dtype != np.float64:
            raise ValueError(f"training set arrays x{x.shape} y{y.shape} do not match "
                             f"{n_inputs} inputs, {n_outputs} outputs")
        if source.shape != (n,) or source.dtype.kind != "U" or stamp.shape != (n,) or stamp.dtype.kind != "i" \
                or when.shape != (n,) or when.dtype != np.float64:
            raise ValueError("training set source/stamp/time arrays do not match its samples")
        if n > ts.max_size:
            raise ValueError(f"training set holds {n} samples, more than its max_size {ts.max_size}")
        if not (np.all(np.isfinite(x)) and np.all(np.isfinite(y))):
            raise ValueError("training set holds non-finite samples")
        ts._x[:n], ts._y[:n], ts._source[:n], ts._stamp[:n], ts._time[:n] = x, y, source, stamp, when
        ts._count = n
        ts._next_stamp = int(arrays["next_stamp"])
        ts.version = int(arrays["version"])
        ts.superseded = int(arrays["superseded"])
        ts.evicted = int(arrays["evicted"])
        return ts


# ---------------------------------------------------------------------------------------
# Networks
# ---------------------------------------------------------------------------------------


@dataclass(frozen=True)
class NetOptions:
    """How a Network fits its weights. The defaults are the paper's rule; the rest are options.

    method: "paper" (online generalised delta rule with momentum, one example per step) or
        "adam" (mini-batch Adam on the same loss and units; one step = one example, so
        ``adam_batch`` steps make one update).
    ensemble: number of independently seeded nets whose outputs are averaged (1 = the paper).
    """

    method: str = "paper"
    ensemble: int = 1
    learning_rate: float = PAPER_LEARNING_RATE
    momentum: float = PAPER_MOMENTUM
    adam_learning_rate: float = 0.01
    adam_batch: int = 16
    input_range: tuple[float, float] = (INPUT_LOW, INPUT_HIGH)

    def __post_init__(self) -> None:
        if self.method not in ("paper", "adam"):
            raise ValueError(f"NetOptions.method must be 'paper' or 'adam', got {self.method!r}")
        if self.ensemble < 1 or self.adam_batch < 1:
            raise ValueError(f"NetOptions.ensemble and adam_batch must be >= 1, got {self.ensemble}, {self.adam_batch}")

    @property
    def is_paper(self) -> bool:
        return self.method == "paper" and self.ensemble == 1 and self.learning_rate == PAPER_LEARNING_RATE \
            and self.momentum == PAPER_MOMENTUM


_NAME_CHARS = set("abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789_-")


class Network:
    """One of NOVICE's networks: MLP(s), scalers, training set, version counter.

    ``predict`` and ``error`` work in physical units and read only the latest published
    weights; ``train`` refines the working weights from the network's own set and then
    publishes them, bumping ``version``.
    """

    def __init__(
        self,
        name: str,
        inputs: Sequence[str],
        outputs: Sequence[str],
        hidden: int | Sequence[int],
        in_scaler: Scaler,
        out_scaler: Scaler | GaussianCode,
        seed: int,
        *,
        max_samples: int = 500,
        supersede_radius: float = 0.01,
        eviction_neighbours: int = 3,
        options: NetOptions = NetOptions(),
        init_range: tuple[float, float] = PAPER_INIT_RANGE,
    ) -> None:
        if not name or not set(name) <= _NAME_CHARS or name[0] in "-_":
            raise ValueError(f"network name {name!r} must be letters, digits, '_' or '-' (it names a file)")
        self.name = name
        self.inputs = [str(s) for s in inputs]
        self.outputs = [str(s) for s in outputs]
        self.hidden = [int(hidden)] if isinstance(hidden, (int, np.integer)) else [int(h) for h in hidden]
        if in_scaler.n_values != len(self.inputs):
            raise ValueError(f"{name}: input scaler has {in_scaler.n_values} dimensions for {len(self.inputs)} inputs")
        if out_scaler.n_values != len(self.outputs):
            raise ValueError(f"{name}: output code has {out_scaler.n_values} values for {len(self.outputs)} outputs")
        if isinstance(out_scaler, Scaler) and (out_scaler.net_lo, out_scaler.net_hi) != (OUTPUT_LOW, OUTPUT_HIGH):
            raise ValueError(f"{name}: output scaler must map onto {OUTPUT_LOW}..{OUTPUT_HIGH} (Scaler.for_outputs)")
        self.in_scaler = in_scaler
        self.out_code = out_scaler
        self.seed = int(seed)
        self.options = options
        self.init_range = (float(init_range[0]), float(init_range[1]))
        self.sizes = [len(self.inputs), *self.hidden, out_scaler.n_units]
        self.members = [
            MLP(self.sizes, self.seed + 7919 * k, options.learning_rate, options.momentum, self.init_range)
            for k in range(options.ensemble)
        ]
        self.training_set = TrainingSet(len(self.inputs), len(self.outputs), max_samples,
                                        input_scale=in_scaler.span, supersede_radius=supersede_radius,
                                        eviction_neighbours=eviction_neighbours)
        self.version = 0
        self.steps_trained = 0
        self._train_lock = threading.RLock()
        self._published: tuple[Params, ...] = tuple(m.snapshot() for m in self.members)
        self._encoded: tuple[int, np.ndarray, np.ndarray] | None = None

    def __repr__(self) -> str:
        return (f"Network({self.name!r}, {'-'.join(map(str, self.sizes))}, samples={len(self.training_set)}, "
                f"version={self.version})")

    @property
    def lock(self) -> threading.RLock:
        """Held while the working weights change; ``predict`` never needs it."""
        return self._train_lock

    # --- samples ---

    def add(self, x: Sequence[float] | np.ndarray, y: Sequence[float] | np.ndarray, source: str = "",
            stale_error: float | None = None, stale_radius: float = 0.0) -> str:
        """Add a sample in physical units; ValueError if y lies outside the output range.

        With ``stale_error``: if the network's prediction at ``x`` misses ``y`` by more than
        that (largest output difference, physical units), the mapping has changed there
        (a camera knocked, an arm part replaced) and the stored samples within
        ``stale_radius`` input spans of ``x`` are dropped before this one joins, so that
        what the robot sees now outweighs what it saw before (paper 7: adaptation).
        """
        y_checked = self.out_code.check(np.asarray(y, dtype=np.float64).reshape(-1))
        if stale_error is not None and len(self.training_set):
            miss = self.miss(x, y_checked)
            if miss > stale_error:
                dropped = self.training_set.discard_near(x, stale_radius)
                if dropped:
                    log.info("%s: prediction missed an observation by %.2f; dropped %d stale samples near it",
                             self.name, miss, dropped)
        return self.training_set.add(x, y_checked, source)

    # --- using the net ---

    def predict(self, x_physical: Sequence[float] | np.ndarray) -> np.ndarray:
        """Physical outputs for one input vector (n_in,) -> (n_out,) or a batch (m, n_in) -> (m, n_out)."""
        x = np.asarray(x_physical, dtype=np.float64)
        if x.shape[-1] != len(self.inputs) or x.ndim not in (1, 2):
            raise ValueError(f"{self.name}: expected {len(self.inputs)} inputs {self.inputs}, got shape {x.shape}")
        published = self._published  # one reference read: a consistent set of weights
        u = self.in_scaler.encode(x)
        a = _forward(published[0], u)
        if len(published) > 1:
            for params in published[1:]:
                a = a + _forward(params, u)
            a = a / len(published)
        return self.out_code.decode(a)

    def output_bounds(self) -> list[tuple[float, float]]:
        """The physical output range the net was built for (for ``reachable``)."""
        code = self.out_code
        if isinstance(code, Scaler):
            return [(float(lo), float(hi)) for lo, hi in zip(code.lo, code.hi)]
        return [(code.lo, code.hi)]

    def miss(self, x: Sequence[float] | np.ndarray, y: Sequence[float] | np.ndarray) -> float:
        """How far the prediction at ``x`` is from ``y``: the largest output difference (physical units)."""
        return float(np.max(np.abs(self.predict(x) - np.asarray(y, dtype=np.float64).reshape(-1))))

    def error(self, x: np.ndarray | None = None, y: np.ndarray | None = None) -> float:
        """RMS prediction error in physical units over the own set (or over given x, y)."""
        if x is None or y is None:
            _, x, y = self.training_set.view()
        if len(x) == 0:
            return float("nan")
        diff = self.predict(np.asarray(x, dtype=np.float64)) - np.asarray(y, dtype=np.float64)
        return float(np.sqrt(np.mean(diff * diff)))

    # --- training ---

    def _encoded_set(self) -> tuple[np.ndarray, np.ndarray]:
        version = self.training_set.version
        cached = self._encoded
        if cached is None or cached[0] != version:
            version, x, y = self.training_set.view()
            t = np.clip(self.out_code.encode(y), OUTPUT_LOW, OUTPUT_HIGH) if len(y) else y
            cached = (version, self.in_scaler.encode(x), t)
            self._encoded = cached
        return cached[1], cached[2]

    def train(self, n_steps: int, rng: np.random.Generator) -> int:
        """``n_steps`` presentations of examples drawn at random from the own set (per member).

        Returns the number of steps done (0 if the set is empty), then publishes the new
        weights and bumps ``version``.
        """
        if n_steps <= 0:
            return 0
        with self._train_lock:
            x, t = self._encoded_set()
            n = len(x)
            if n == 0:
                return 0
            for member in self.members:
                picks = rng.integers(0, n, size=n_steps)
                if self.options.method == "paper":
                    step = member._train_step
                    for i in picks:
                        step(x[i], t[i])
                else:
                    batch = self.options.adam_batch
                    for start in range(0, n_steps, batch):
                        chosen = picks[start:start + batch]
                        member.train_batch_adam(x[chosen], t[chosen], self.options.adam_learning_rate)
            self._published = tuple(m.snapshot() for m in self.members)
            self.steps_trained += n_steps
            self.version += 1
            return n_steps

    # --- persistence ---

    def state(self) -> dict[str, Any]:
        """Everything the store writes, taken consistently under the training lock."""
        with self._train_lock:
            return {
                "kind": "novice-network",
                "format": 1,
                "name": self.name,
                "inputs": list(self.inputs),
                "outputs": list(self.outputs),
                "hidden": list(self.hidden),
                "in_scaler": self.in_scaler.state(),
                "out_code": self.out_code.state(),
                "seed": self.seed,
                "options": {**asdict(self.options), "input_range": list(self.options.input_range)},
                "init_range": list(self.init_range),
                "version": self.version,
                "steps_trained": self.steps_trained,
                "members": [m.state() for m in self.members],
                "training_set": self.training_set.arrays(),
            }

    @classmethod
    def from_state(cls, state: Mapping[str, Any]) -> Network:
        """Rebuild from ``state()``; raises ValueError/KeyError/TypeError on malformed state."""
        if state.get("kind") != "novice-network" or state.get("format") != 1:
            raise ValueError(f"not a NOVICE network state (kind={state.get('kind')!r}, format={state.get('format')!r})")
        options_state = dict(state["options"])
        options_state["input_range"] = tuple(float(v) for v in options_state["input_range"])
        options = NetOptions(**options_state)
        in_scaler = code_from_state(state["in_scaler"])
        if not isinstance(in_scaler, Scaler):
            raise ValueError("input scaler must be linear")  # noqa: TRY004 - a malformed state is a ValueError, as above
        set_state = state["training_set"]
        net = cls(str(state["name"]), state["inputs"], state["outputs"], state["hidden"], in_scaler,
                  code_from_state(state["out_code"]), int(state["seed"]), max_samples=int(set_state["max_size"]),
                  supersede_radius=float(set_state["supersede_radius"]),
                  eviction_neighbours=int(set_state["eviction_neighbours"]), options=options,
                  init_range=tuple(float(v) for v in state["init_range"]))  # type: ignore[arg-type]  # read as a pair
        members = [MLP.from_state(m) for m in state["members"]]
        if len(members) != options.ensemble or any(m.sizes != net.sizes for m in members):
            raise ValueError(f"{net.name}: stored members do not match sizes {net.sizes} x {options.ensemble}")
        net.members = members
        net.training_set = TrainingSet.from_arrays(len(net.inputs), len(net.outputs), set_state)
        net.version = int(state["version"])
        net.steps_trained = int(state["steps_trained"])
        net._published = tuple(m.snapshot() for m in members)
        return net


# ---------------------------------------------------------------------------------------
# The paper's networks
# ---------------------------------------------------------------------------------------

DEFAULT_IMAGE_SIZE = (256, 240)  # (columns, rows): the paper's 256 columns; the rig's rows
# Placeholder sweep ranges (rig convention: shoulder elevation from the horizontal, elbow
# relative to the upper arm, negative = elbow up). The reaching procedure passes its own.
DEFAULT_JOINT_RANGES_DEG = ((-25.0, 25.0), (20.0, 80.0), (-110.0, -40.0))
JOINT_OUTPUTS = ("rotor_deg", "shoulder_deg", "elbow_deg")


def _pixel_ranges(image_size: tuple[int, int]) -> tuple[list[float], list[float]]:
    width, height = image_size
    return [0.0, 0.0], [float(width - 1), float(height - 1)]


def _input_scaler(lo: Sequence[float], hi: Sequence[float], options: NetOptions) -> Scaler:
    return Scaler(lo, hi, *options.input_range)


def approaching_net(*, image_height: int = DEFAULT_IMAGE_SIZE[1], seed: int = 11, max_samples: int = 300,
                    options: NetOptions = NetOptions(), name: str = "approaching") -> Network:
    """2-3-1: table-edge heights (E_LY, E_RY, pixels) -> may approach (physical 1 legal, 0 illegal).

    The output is encoded 0 -> 0.25, 1 -> 0.75; the decision threshold is 0.5 (``may_approach``).
    """
    return Network(name, ["E_LY", "E_RY"], ["may_approach"], 3,
                   _input_scaler([0.0, 0.0], [image_height - 1.0] * 2, options), Scaler.for_outputs([0.0], [1.0]),
                   seed, max_samples=max_samples, options=options)


def may_approach(net: Network, edge_left_y: float, edge_right_y: float) -> bool:
    """The approaching network's decision: output above the 0.5 threshold."""
    return bool(net.predict([edge_left_y, edge_right_y])[0] > APPROACH_THRESHOLD)


def _turning_net(name: str, inputs: list[str], input_range: tuple[float, float],
                 rotation_range_deg: tuple[float, float], hidden: int, gaussian: bool, seed: int, max_samples: int,
                 options: NetOptions) -> Network:
    lo, hi = input_range
    code: Scaler | GaussianCode
    if gaussian:
        code = GaussianCode(*rotation_range_deg)
    else:
        code = Scaler.for_outputs([rotation_range_deg[0]], [rotation_range_deg[1]])
    return Network(name, inputs, ["rotation_deg"], hidden, _input_scaler([lo, lo], [hi, hi], options), code, seed,
                   max_samples=max_samples, options=options)


def centering_net(*, image_width: int = DEFAULT_IMAGE_SIZE[0], rotation_range_deg: tuple[float, float] = (-20.0, 20.0),
                  hidden: int = 4, seed: int = 12, max_samples: int = 200, options: NetOptions = NetOptions(),
                  name: str = "centering") -> Network:
    """2-4-1 pre-processed: center errors (dT_LX, dT_RX, pixels, +-width/2) -> platform rotation (deg)."""
    half = image_width / 2.0
    return _turning_net(name, ["dT_LX", "dT_RX"], (-half, half), rotation_range_deg, hidden, False, seed,
                        max_samples, options)


def paralleling_net(*, slope_error_range: tuple[float, float] = (-0.3, 0.3),
                    rotation_range_deg: tuple[float, float] = (-30.0, 30.0), hidden: int = 4, seed: int = 13,
                    max_samples: int = 200, options: NetOptions = NetOptions(), name: str = "paralleling") -> Network:
    """2-4-1 pre-processed: slope errors (dS_L, dS_R, in the vision's slope unit) -> platform rotation (deg).

    A turn changes a table edge's image slope by about 0.005 per degree (rig cameras), so
    +-0.3 spans +-60 degrees; a wider span would make the training set's near-duplicate
    radius swallow turns a few degrees apart.
    """
    return _turning_net(name, ["dS_L", "dS_R"], slope_error_range, rotation_range_deg, hidden, False, seed,
                        max_samples, options)


def centering_gaussian_net(*, image_width: int = DEFAULT_IMAGE_SIZE[0],
                           rotation_range_deg: tuple[float, float] = (-20.0, 20.0), hidden: int = 8, seed: int = 14,
                           max_samples: int = 200, options: NetOptions = NetOptions(),
                           name: str = "centering_gaussian") -> Network:
    """2-8-15: the centering net with the paper's 15-unit Gaussian output layer (``GaussianCode``)."""
    half = image_width / 2.0
    return _turning_net(name, ["dT_LX", "dT_RX"], (-half, half), rotation_range_deg, hidden, True, seed,
                        max_samples, options)


def paralleling_gaussian_net(*, slope_error_range: tuple[float, float] = (-0.3, 0.3),
                             rotation_range_deg: tuple[float, float] = (-30.0, 30.0), hidden: int = 8, seed: int = 15,
                             max_samples: int = 200, options: NetOptions = NetOptions(),
                             name: str = "paralleling_gaussian") -> Network:
    """2-8-15: the paralleling net with the paper's 15-unit Gaussian output layer."""
    return _turning_net(name, ["dS_L", "dS_R"], slope_error_range, rotation_range_deg, hidden, True, seed,
                        max_samples, options)


def reaching_net(*, image_size: tuple[int, int] = DEFAULT_IMAGE_SIZE,
                 joint_ranges_deg: Sequence[tuple[float, float]] = DEFAULT_JOINT_RANGES_DEG, hidden: int = 16,
                 seed: int = 16, max_samples: int = 500, options: NetOptions = NetOptions(),
                 name: str = "reaching") -> Network:
    """4-16-3: target in both images (T_LX, T_LY, T_RX, T_RY, pixels) -> rotor, shoulder, elbow (deg).

    ``joint_ranges_deg`` are the ranges the reaching procedure sweeps; they map onto
    0.25..0.75 and are the bounds ``reachable`` tests against.
    """
    lo, hi = _pixel_ranges(image_size)
    ranges = [(float(a), float(b)) for a, b in joint_ranges_deg]
    if len(ranges) != 3:
        raise ValueError(f"reaching needs 3 joint ranges (rotor, shoulder, elbow), got {len(ranges)}")
    return Network(name, ["T_LX", "T_LY", "T_RX", "T_RY"], list(JOINT_OUTPUTS), hidden,
                   _input_scaler(lo * 2, hi * 2, options),
                   Scaler.for_outputs([r[0] for r in ranges], [r[1] for r in ranges]), seed,
                   max_samples=max_samples, options=options)


def reachable(joints: Sequence[float] | np.ndarray, bounds: Sequence[tuple[float, float]]) -> bool:
    """Paper 4.4: a target is reachable if every predicted joint angle lies within its bounds."""
    joints = np.asarray(joints, dtype=np.float64).reshape(-1)
    if len(joints) != len(bounds):
        raise ValueError(f"{len(joints)} joints for {len(bounds)} bounds")
    return bool(all(math.isfinite(j) and lo <= j <= hi for j, (lo, hi) in zip(joints, bounds)))


def adjusting_net(*, image_size: tuple[int, int] = DEFAULT_IMAGE_SIZE, max_change_px: float = 40.0,
                  max_increment_deg: Sequence[float] = (5.0, 5.0, 5.0), hidden: int = 16, seed: int = 17,
                  max_samples: int = 1000, options: NetOptions = NetOptions(), name: str = "adjusting") -> Network:
    """8-16-3: gripper in both images and desired change (pixels) -> joint increments (deg).

    ``max_change_px`` and ``max_increment_deg`` are the ranges of the adjusting procedure's
    perturbations; the net only knows corrections that large (paper 5.4.3).
    """
    lo, hi = _pixel_ranges(image_size)
    change = float(max_change_px)
    increments = [float(v) for v in max_increment_deg]
    if len(increments) != 3 or min(increments) <= 0:
        raise ValueError(f"adjusting needs 3 positive joint increment ranges, got {increments}")
    return Network(
        name,
        ["G_LX", "G_LY", "G_RX", "G_RY", "dG_LX", "dG_LY", "dG_RX", "dG_RY"],
        ["d_rotor_deg", "d_shoulder_deg", "d_elbow_deg"],
        hidden,
        _input_scaler(lo * 2 + [-change] * 4, hi * 2 + [change] * 4, options),
        Scaler.for_outputs([-v for v in increments], increments),
        seed,
        max_samples=max_samples,
        options=options,
    )


def paper_networks(**factory_kwargs: Mapping[str, Any]) -> dict[str, Network]:
    """All seven networks (five operations, plus the two Gaussian turning variants) by name.

    ``factory_kwargs`` maps a factory's default name to its keyword arguments, e.g.
    ``paper_networks(reaching={"joint_ranges_deg": ...})``.
    """
    factories: dict[str, Callable[..., Network]] = {
        "approaching": approaching_net, "centering": centering_net, "paralleling": paralleling_net,
        "centering_gaussian": centering_gaussian_net, "paralleling_gaussian": paralleling_gaussian_net,
        "reaching": reaching_net, "adjusting": adjusting_net,
    }
    unknown = set(factory_kwargs) - set(factories)
    if unknown:
        raise ValueError(f"unknown networks {sorted(unknown)}; known: {sorted(factories)}")
    return {name: factory(**dict(factory_kwargs.get(name, {}))) for name, factory in factories.items()}


__all__ = [
    "APPROACH_THRESHOLD",
    "MLP",
    "OUTPUT_HIGH",
    "OUTPUT_LOW",
    "PAPER_INIT_RANGE",
    "PAPER_LEARNING_RATE",
    "PAPER_MOMENTUM",
    "GaussianCode",
    "NetOptions",
    "Network",
    "Scaler",
    "TrainingSet",
    "adjusting_net",
    "approaching_net",
    "centering_gaussian_net",
    "centering_net",
    "code_from_state",
    "may_approach",
    "paper_networks",
    "paralleling_gaussian_net",
    "paralleling_net",
    "reachable",
    "reaching_net",
]
