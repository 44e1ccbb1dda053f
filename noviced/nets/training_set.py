"""``TrainingSet``: one network's bounded store of (input, output) samples in physical units,
with its supersede and eviction rules (``noviced.nets``'s docstring says why)."""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np

from noviced.nets.mlp import (
    _NEIGHBOUR_REACH,
    MAX_TRAINING_SET,
)

log = logging.getLogger(__name__)
# ---------------------------------------------------------------------------------------
# Training sets
# ---------------------------------------------------------------------------------------


# The source the training procedures (``noviced.training``) give their samples.
TRAINING_SOURCE = "training"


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
            slot, action = self._slot_for(x, source)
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

    def _slot_for(self, x: np.ndarray, source: str) -> tuple[int, str]:
        n = self._count
        if n:
            d2 = np.sum(((self._x[:n] - x) / self.input_scale) ** 2, axis=1)
            nearest = int(np.argmin(d2))
            # Two samples of one training procedure are two motor commands the procedure chose,
            # not one place seen again: both stay (a reaching sweep's 63 had become 62 when
            # two of its postures showed the gripper 0.01 of the image apart).
            repeat = not (source == TRAINING_SOURCE and self._source[nearest] == TRAINING_SOURCE)
            if d2[nearest] <= self.supersede_radius**2 and self.supersede_radius > 0 and repeat:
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
