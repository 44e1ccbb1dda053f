"""The simulation launcher, behind ``noviced --sim``: starts the PyBullet rig as a child
process (``novice-rig``), writes a configuration for it (the given one, or the defaults,
with every device pointed at the rig's PTYs and camera streams), then runs the ordinary
daemon on that file, in this process; the rig stops when the daemon does.

``--write-config FILE`` keeps the written configuration there (otherwise it goes into the
rig's own temporary directory, which the rig removes when it stops: after this process,
however this process ends): it is what ``noviced --config FILE`` on the same
running rig would read, which is how a lab tries its own set-up of the rig by hand.
"""

from __future__ import annotations

import argparse
import logging
import sys
from collections.abc import Sequence
from pathlib import Path

from harness.rig import RigProcess
from harness.toml import to_toml
from noviced import config as configuration
from noviced.daemon import configured, run

log = logging.getLogger(__name__)


def rig_arguments(cfg: configuration.Config, scene: Path | None = None, seed: int | None = None,
                  time_scale: float | None = None) -> list[str]:
    """``novice-rig``'s arguments: the command line's choices, else the ``[sim]`` section's."""
    out = ["--time-scale", str(time_scale or cfg.sim.time_scale)]
    if scene or cfg.sim.scene:
        out += ["--scene", str(scene or cfg.sim.scene)]
    elif seed is not None or cfg.sim.seed is not None:
        out += ["--seed", str(seed if seed is not None else cfg.sim.seed)]
    return out


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="noviced --sim", description=__doc__.split("\n\n")[0])
    parser.add_argument("--config", type=Path, help="configuration file (TOML; the devices are replaced by the rig's)")
    parser.add_argument("--scene", type=Path, help="scene file")
    parser.add_argument("--seed", type=int, help="scene from this seed")
    parser.add_argument("--time-scale", type=float, help="robot seconds per wall second")
    parser.add_argument("--data-dir", type=Path, help="override data_dir")
    parser.add_argument("--write-config", type=Path, help="keep the configuration written for the rig here")
    args = parser.parse_args(argv)
    # Absolute: the file written below may be read from anywhere.
    cfg = configured(args.config, args.data_dir.resolve() if args.data_dir else None)
    if cfg is None:
        return 2
    with RigProcess(rig_arguments(cfg, args.scene, args.seed, args.time_scale)) as rig:
        written = args.write_config or Path(rig.info["workdir"]) / "noviced.toml"
        written.write_text(to_toml(configuration.to_dict(configuration.for_rig(cfg, rig.info))))
        log.info("the rig is up (pid %s); the daemon's configuration for it: %s", rig.info.get("pid"), written)
        try:
            on_rig = configuration.load(written)
        except configuration.ConfigError as exc:
            sys.stderr.write(f"noviced: the configuration written for the rig: {exc}\n")
            return 2
        return run(on_rig, rig_info=rig.info)


if __name__ == "__main__":
    sys.exit(main())
