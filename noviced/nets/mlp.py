"""The multi-layer perceptron trained as the paper says (sigmoid units, the generalised delta
rule one example at a time, learning rate 0.3, momentum 0.9, targets in 0.25..0.75), and the
constants of the paper's learning rule."""

from __future__ import annotations

import itertools
import logging
import math
from collections.abc import Mapping, Sequence
from typing import Any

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
