"""``Network``: an MLP (or an ensemble) with its scalers and its training set; ``predict`` in
physical units, ``train`` from its own set, copy-on-write weights for a background trainer."""

from __future__ import annotations

import logging
import threading
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from noviced.nets.coding import (
    GaussianCode,
    Scaler,
    code_from_state,
)
from noviced.nets.mlp import (
    INPUT_HIGH,
    INPUT_LOW,
    MLP,
    OUTPUT_HIGH,
    OUTPUT_LOW,
    PAPER_INIT_RANGE,
    PAPER_LEARNING_RATE,
    PAPER_MOMENTUM,
    Params,
    _forward,
)
from noviced.nets.training_set import (
    TrainingSet,
)

log = logging.getLogger(__name__)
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
