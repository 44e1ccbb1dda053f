"""How physical values (pixels, degrees) become unit activations and back: the linear
``Scaler`` and the 15-unit ``GaussianCode`` (paper equation 6)."""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping, Sequence
from typing import Any, Protocol

import numpy as np

from noviced.nets.mlp import (
    GAUSSIAN_SPREAD,
    GAUSSIAN_UNITS,
    INPUT_HIGH,
    INPUT_LOW,
    OUTPUT_HIGH,
    OUTPUT_LOW,
)

log = logging.getLogger(__name__)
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
