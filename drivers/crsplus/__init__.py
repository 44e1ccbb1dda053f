"""CRS Plus arm controller: the RAPL-II codec (``rapl``, no I/O) and the serial driver
(``driver.CrsPlusArm``). The dialect both follow is ``docs/protocols/crsplus.md``."""

from drivers.crsplus.driver import CrsPlusArm

__all__ = ["CrsPlusArm"]
