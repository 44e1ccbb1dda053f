"""NOVICE's neural networks and their training sets (paper section 5).

This package owns (one module each, all re-exported here):

* ``MLP`` (``mlp``) — a fully connected feed-forward net of sigmoid units trained exactly as the
  paper says: weights and biases initialised uniformly in 0..0.2, back-propagation with
  the generalised delta rule, one example at a time, learning rate 0.3, momentum 0.9,
  targets only in 0.25..0.75.
* ``Scaler`` and ``GaussianCode`` (``coding``) — how physical values (pixels, degrees) become unit
  activations and back.
* ``TrainingSet`` (``training_set``) — each network's bounded store of (input, output) samples in physical
  units, with its eviction policy.
* ``Network`` (``network``) — an MLP (or an ensemble of them) with its scalers and its training set:
  ``predict`` in physical units, ``train`` from random samples of its own set, ``error``.
* Factories with the paper's shapes (``paper``): approaching 2-3-1, centering and paralleling 2-4-1
  (and their 15-unit Gaussian-output variants), reaching 4-16-3, adjusting 8-16-3.

Shapes (paper sections 5.1-5.4; hidden sizes the paper leaves open are choices)
-------------------------------------------------------------------------------
approaching 2-3-1 (E_LY, E_RY -> 1 legal / 0 illegal, threshold 0.5); centering and
paralleling 2-4-1 (the paper's Figure 4 draws a small hidden layer; 4 units fit these
near-linear maps to a fraction of a degree, bench section 5); their Gaussian variants
2-8-15 (more hidden units, because 15 output units share them); reaching 4-16-3;
adjusting 8-16-3 (as wide as reaching: the inverse differential kinematics is about as
hard as the reaching map, over a small region). Each size is a key of the configuration
file's ``[networks]`` section (``NetworksConfig``), these by default.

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

from noviced.nets.coding import (
    GaussianCode,
    OutputCode,
    Scaler,
    code_from_state,
)
from noviced.nets.mlp import (
    APPROACH_THRESHOLD,
    GAUSSIAN_SPREAD,
    GAUSSIAN_UNITS,
    INPUT_HIGH,
    INPUT_LOW,
    MAX_TRAINING_SET,
    MLP,
    OUTPUT_HIGH,
    OUTPUT_LOW,
    PAPER_INIT_RANGE,
    PAPER_LEARNING_RATE,
    PAPER_MOMENTUM,
    Params,
)
from noviced.nets.network import (
    NetOptions,
    Network,
)
from noviced.nets.paper import (
    DEFAULT_IMAGE_SIZE,
    DEFAULT_JOINT_RANGES_DEG,
    JOINT_OUTPUTS,
    PAPER_SIZES,
    NetworksConfig,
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
from noviced.nets.training_set import (
    TrainingSet,
)

__all__ = [
    "APPROACH_THRESHOLD",
    "DEFAULT_IMAGE_SIZE",
    "DEFAULT_JOINT_RANGES_DEG",
    "GAUSSIAN_SPREAD",
    "GAUSSIAN_UNITS",
    "INPUT_HIGH",
    "INPUT_LOW",
    "JOINT_OUTPUTS",
    "MAX_TRAINING_SET",
    "MLP",
    "OUTPUT_HIGH",
    "OUTPUT_LOW",
    "PAPER_INIT_RANGE",
    "PAPER_LEARNING_RATE",
    "PAPER_MOMENTUM",
    "PAPER_SIZES",
    "GaussianCode",
    "NetOptions",
    "Network",
    "NetworksConfig",
    "OutputCode",
    "Params",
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
