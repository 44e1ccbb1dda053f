"""Fit the vision's colour thresholds to a real camera from a few frames.

``python -m noviced.vision_tune FRAME...`` reads image files (JPEG/PNG, one camera's view with
the gripper open, the target and the table's highlighted edge in sight, in the room's usual
light; a few frames from both cameras are best), finds the three cues with deliberately loose
colour ranges plus the vision's shape rules (a compact target, a pair of pads, a long straight
band), measures the HSV colours of the pixels that make each cue up, and prints a ``[vision]``
snippet for the configuration file: each range covers the cue's pixels (2nd..98th percentile of its core pixels)
with a margin. It then checks the fitted thresholds on the same frames and says, on stderr,
which cues each frame shows. A cue found in no frame keeps its default range.

Look at the result before using it: a loose range can take in something of a cue's colour
that the shape rules let through, and the fitted ranges must not cover anything else in the
room (docs/configuration.md, README "Tuning vision on real cameras").
"""

from __future__ import annotations

import argparse
import logging
import sys
from collections.abc import Sequence

import cv2
import numpy as np

from noviced import NovicedError
from noviced.vision import HsvRange, ImageFeatures, Vision, VisionConfig

log = logging.getLogger(__name__)

# Loose search ranges: wide in hue around each cue's nominal colour, low saturation and value.
LOOSE = VisionConfig().with_colours(
    target=HsvRange((168, 110, 30), (9, 255, 255)),
    gripper=HsvRange((38, 80, 25), (80, 255, 255)),
    edge=HsvRange((18, 110, 40), (40, 255, 255)),
)
HUE_MARGIN = 3
SV_MARGIN = 40
_CORE = np.ones((3, 3), np.uint8)  # a cue's rim mixes with its surroundings: measured without it


class TuneError(NovicedError):
    """A frame cannot be read or nothing could be fitted."""


def _component_pixels(mask: np.ndarray, points: Sequence[tuple[float, float]]) -> np.ndarray:
    """The mask's connected components nearest to each point (their union), as a boolean mask."""
    count, labels, _, centroids = cv2.connectedComponentsWithStats(mask, connectivity=8)
    chosen = np.zeros(mask.shape, dtype=bool)
    if count <= 1:
        return chosen
    for u, v in points:
        distances = np.hypot(centroids[1:, 0] - u, centroids[1:, 1] - v)
        chosen |= labels == 1 + int(np.argmin(distances))
    return chosen


def cue_pixels(image: np.ndarray, features: ImageFeatures, config: VisionConfig = LOOSE) -> dict[str, np.ndarray]:
    """HSV pixels (N x 3) of each cue found in ``image`` by a Vision with ``config``: the cue's
    core, without its rim (JPEG's subsampled chroma and the lens blur mix it with what is around)."""
    hsv = cv2.cvtColor(image, cv2.COLOR_BGR2HSV)
    out: dict[str, np.ndarray] = {}

    def core(mask: np.ndarray) -> np.ndarray:
        return cv2.erode(mask.astype(np.uint8), _CORE) > 0

    if features.target is not None:
        out["target"] = hsv[core(_component_pixels(config.target_hsv.mask(hsv), [features.target]))]
    if features.gripper is not None:
        mask = config.gripper_hsv.mask(hsv)
        count, labels, stats, centroids = cv2.connectedComponentsWithStats(mask, connectivity=8)
        # The two biggest components within reach of G: the pads (G is their midpoint).
        u, v = features.gripper
        near = [k for k in range(1, count) if np.hypot(centroids[k, 0] - u, centroids[k, 1] - v) < 60.0]
        near.sort(key=lambda k: -stats[k, cv2.CC_STAT_AREA])
        if near:
            out["gripper"] = hsv[core(np.isin(labels, near[:2]))]
    if features.edge_y is not None and features.edge_slope is not None:
        mask = config.edge_hsv.mask(hsv) > 0
        rows, cols = np.indices(mask.shape)
        line = features.edge_y + features.edge_slope * (cols - features.centre_x)
        band = mask & (rows >= line + 1) & (rows <= line + 5)  # the band's rows below its top boundary
        out["edge"] = hsv[band]
    return out


def fit_range(pixels: np.ndarray, wraps: bool) -> HsvRange:
    """An HSV range covering the pixels' 2nd..98th percentiles with a margin; a red hue
    (``wraps``) is measured around 0/180."""
    hue = pixels[:, 0].astype(float)
    if wraps:
        hue = np.where(hue > 90, hue - 180, hue)
    h0, h1 = np.percentile(hue, [2, 98])
    s0, v0 = np.percentile(pixels[:, 1], 2), np.percentile(pixels[:, 2], 2)
    lo_h, hi_h = int(np.floor(h0)) - HUE_MARGIN, int(np.ceil(h1)) + HUE_MARGIN
    if wraps:
        lo_h, hi_h = lo_h % 180, hi_h % 180
    else:
        lo_h, hi_h = max(0, lo_h), min(179, hi_h)
    lower = (lo_h, int(max(0, s0 - SV_MARGIN)), int(max(0, v0 - SV_MARGIN)))
    return HsvRange(lower, (hi_h, 255, 255))


def fit(images: Sequence[np.ndarray]) -> tuple[VisionConfig, dict[str, int]]:
    """Thresholds fitted to the frames, and in how many frames each cue was found."""
    loose = Vision(LOOSE)
    gathered: dict[str, list[np.ndarray]] = {"target": [], "gripper": [], "edge": []}
    for image in images:
        for cue, pixels in cue_pixels(image, loose.features(image)).items():
            if len(pixels):
                gathered[cue].append(pixels)
    found = {cue: len(chunks) for cue, chunks in gathered.items()}
    if not any(found.values()):
        raise TuneError("no cue found in any frame: is the gripper, the target or the edge in view?")
    changes: dict[str, HsvRange] = {}
    for cue, wraps in (("target", True), ("gripper", False), ("edge", False)):
        if gathered[cue]:
            changes[cue] = fit_range(np.concatenate(gathered[cue]), wraps)
    return VisionConfig().with_colours(**changes), found


def snippet(config: VisionConfig) -> str:
    """The ``[vision]`` keys of the three colour ranges, as TOML."""
    lines = ["[vision]"]
    for cue, colour in (("target", config.target_hsv), ("gripper", config.gripper_hsv), ("edge", config.edge_hsv)):
        lines.append(f"{cue}_hsv_low = [{', '.join(map(str, colour.lower))}]")
        lines.append(f"{cue}_hsv_high = [{', '.join(map(str, colour.upper))}]")
    return "\n".join(lines) + "\n"


def _read(path: str) -> np.ndarray:
    image = cv2.imread(path, cv2.IMREAD_COLOR)
    if image is None:
        raise TuneError(f"cannot read image {path!r} (a JPEG or PNG file is needed)")
    return image


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m noviced.vision_tune", description=__doc__.split("\n\n")[0])
    parser.add_argument("frames", nargs="+", help="image files (JPEG/PNG) with the gripper, target and edge in view")
    args = parser.parse_args(argv)
    try:
        images = [_read(path) for path in args.frames]
        config, found = fit(images)
    except TuneError as exc:
        sys.stderr.write(f"vision_tune: {exc}\n")
        return 2
    sys.stdout.write(snippet(config))
    fitted = Vision(config)
    sys.stderr.write("cues found with the loose ranges, in frames: "
                     + ", ".join(f"{cue} {count}/{len(images)}" for cue, count in found.items()) + "\n")
    for path, image in zip(args.frames, images):
        features = fitted.features(image)
        shown = {"G": features.gripper, "T": features.target, "E_Y": features.edge_y}
        sys.stderr.write(f"{path}: " + ", ".join(
            f"{name} {'seen' if value is not None else 'absent'}" for name, value in shown.items())
            + (f" ({features.absent})" if features.absent else "") + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
