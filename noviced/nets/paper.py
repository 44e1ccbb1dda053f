"""The five networks with the paper's shapes (approaching 2-3-1, centering and paralleling
2-4-1 and their Gaussian variants, reaching 4-16-3, adjusting 8-16-3) and their factories.

The hidden-layer sizes are the configuration file's ``[networks]`` section
(:class:`NetworksConfig`, declared with the ``drivers.spec`` toolkit); its defaults are the
sizes above and the factories' own. ``DEFAULT_IMAGE_SIZE`` is the image size a factory
assumes when given none (the daemon passes the cameras' size, ``noviced.config.image_size``).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from drivers.spec import Choice, integer, key
from noviced.nets.coding import (
    GaussianCode,
    Scaler,
)
from noviced.nets.mlp import (
    APPROACH_THRESHOLD,
)
from noviced.nets.network import (
    NetOptions,
    Network,
)

log = logging.getLogger(__name__)
# ---------------------------------------------------------------------------------------
# The paper's networks
# ---------------------------------------------------------------------------------------

DEFAULT_IMAGE_SIZE = (256, 240)  # (columns, rows): the paper's 256 columns; the rig's rows


def _hidden(default: int, net: str, shape: str) -> Any:
    return key(default, integer(1, 256), f"hidden units H of the {net} network ({shape})", "units")


@dataclass(frozen=True)
class NetworksConfig:
    """Hidden-layer sizes of the networks (``[networks]``), and how the reaching network fits;
    the paper gives approaching's 3 and reaching's 16, the others are choices
    (``noviced.nets``). A store trained with other sizes is refused on load (they are part
    of the daemon's store fingerprint); a stored network keeps the fit it was trained with."""

    approaching_hidden: int = _hidden(3, "approaching", "2-H-1: edge heights -> may approach; the paper's 3")
    centering_hidden: int = _hidden(4, "centering", "2-H-1: centre errors -> rotation")
    paralleling_hidden: int = _hidden(4, "paralleling", "2-H-1: slope errors -> rotation")
    reaching_hidden: int = _hidden(16, "reaching", "4-H-3: target in both images -> joints; the paper's 16")
    adjusting_hidden: int = _hidden(16, "adjusting", "8-H-3: gripper and its desired change -> joint increments; "
                                                     "as wide as reaching")
    centering_gaussian_hidden: int = _hidden(8, "Gaussian-output centering comparison", "2-H-15")
    paralleling_gaussian_hidden: int = _hidden(8, "Gaussian-output paralleling comparison", "2-H-15")
    # The paper's online delta rule leaves the reaching net 1.3-2.2 deg RMS off its own 63
    # samples after 60000 presentations (shoulder, elbow; 0.36-0.55 deg with Adam at the same
    # wall time), and that underfit, not the sample count, was most of the first reach's error.
    reaching_fit: str = key("adam", Choice(("adam", "paper")),
                            "how the reaching network fits its samples: adam (mini-batch Adam on the paper's "
                            "loss and units) or paper (the paper's online delta rule with momentum)")

    def hidden(self) -> dict[str, int]:
        """Hidden units by network name (``approaching``, ..., ``paralleling_gaussian``)."""
        return {f.name.removesuffix("_hidden"): getattr(self, f.name) for f in fields(self)
                if f.name.endswith("_hidden")}

    def reaching_options(self) -> NetOptions:
        return NetOptions(method=self.reaching_fit)


PAPER_SIZES = NetworksConfig()

# Placeholder sweep ranges (rig convention: shoulder elevation from the horizontal, elbow
# relative to the upper arm, negative = elbow up). The reaching procedure passes its own.
DEFAULT_JOINT_RANGES_DEG = ((-25.0, 25.0), (20.0, 80.0), (-110.0, -40.0))
JOINT_OUTPUTS = ("rotor_deg", "shoulder_deg", "elbow_deg")


def _pixel_ranges(image_size: tuple[int, int]) -> tuple[list[float], list[float]]:
    width, height = image_size
    return [0.0, 0.0], [float(width - 1), float(height - 1)]


def _input_scaler(lo: Sequence[float], hi: Sequence[float], options: NetOptions) -> Scaler:
    return Scaler(lo, hi, *options.input_range)


def approaching_net(*, image_height: int = DEFAULT_IMAGE_SIZE[1], hidden: int = PAPER_SIZES.approaching_hidden,
                    seed: int = 11, max_samples: int = 300, options: NetOptions = NetOptions(),
                    name: str = "approaching") -> Network:
    """2-3-1: table-edge heights (E_LY, E_RY, pixels) -> may approach (physical 1 legal, 0 illegal).

    The output is encoded 0 -> 0.25, 1 -> 0.75; the decision threshold is 0.5 (``may_approach``).
    """
    return Network(name, ["E_LY", "E_RY"], ["may_approach"], hidden,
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
                  hidden: int = PAPER_SIZES.centering_hidden, seed: int = 12, max_samples: int = 200,
                  options: NetOptions = NetOptions(), name: str = "centering") -> Network:
    """2-4-1 pre-processed: center errors (dT_LX, dT_RX, pixels, +-width/2) -> platform rotation (deg)."""
    half = image_width / 2.0
    return _turning_net(name, ["dT_LX", "dT_RX"], (-half, half), rotation_range_deg, hidden, False, seed,
                        max_samples, options)


def paralleling_net(*, slope_error_range: tuple[float, float] = (-0.3, 0.3),
                    rotation_range_deg: tuple[float, float] = (-30.0, 30.0),
                    hidden: int = PAPER_SIZES.paralleling_hidden, seed: int = 13,
                    max_samples: int = 200, options: NetOptions = NetOptions(), name: str = "paralleling") -> Network:
    """2-4-1 pre-processed: slope errors (dS_L, dS_R, in the vision's slope unit) -> platform rotation (deg).

    A turn changes a table edge's image slope by about 0.005 per degree (rig cameras), so
    +-0.3 spans +-60 degrees; a wider span would make the training set's near-duplicate
    radius swallow turns a few degrees apart.
    """
    return _turning_net(name, ["dS_L", "dS_R"], slope_error_range, rotation_range_deg, hidden, False, seed,
                        max_samples, options)


def centering_gaussian_net(*, image_width: int = DEFAULT_IMAGE_SIZE[0],
                           rotation_range_deg: tuple[float, float] = (-20.0, 20.0),
                           hidden: int = PAPER_SIZES.centering_gaussian_hidden, seed: int = 14,
                           max_samples: int = 200, options: NetOptions = NetOptions(),
                           name: str = "centering_gaussian") -> Network:
    """2-8-15: the centering net with the paper's 15-unit Gaussian output layer (``GaussianCode``)."""
    half = image_width / 2.0
    return _turning_net(name, ["dT_LX", "dT_RX"], (-half, half), rotation_range_deg, hidden, True, seed,
                        max_samples, options)


def paralleling_gaussian_net(*, slope_error_range: tuple[float, float] = (-0.3, 0.3),
                             rotation_range_deg: tuple[float, float] = (-30.0, 30.0),
                             hidden: int = PAPER_SIZES.paralleling_gaussian_hidden, seed: int = 15,
                             max_samples: int = 200, options: NetOptions = NetOptions(),
                             name: str = "paralleling_gaussian") -> Network:
    """2-8-15: the paralleling net with the paper's 15-unit Gaussian output layer."""
    return _turning_net(name, ["dS_L", "dS_R"], slope_error_range, rotation_range_deg, hidden, True, seed,
                        max_samples, options)


def reaching_net(*, image_size: tuple[int, int] = DEFAULT_IMAGE_SIZE,
                 joint_ranges_deg: Sequence[tuple[float, float]] = DEFAULT_JOINT_RANGES_DEG,
                 hidden: int = PAPER_SIZES.reaching_hidden,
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
                  max_increment_deg: Sequence[float] = (5.0, 5.0, 5.0),
                  hidden: int = PAPER_SIZES.adjusting_hidden, seed: int = 17,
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
