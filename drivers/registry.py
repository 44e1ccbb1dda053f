"""The backend registry: which driver opens a device, chosen by its section's ``interface``.

This module owns the table of backends per device kind — a platform is ``labmate`` (the
default) or ``virtual``, an arm ``crsplus`` (the default) or ``virtual``, the cameras
``videocapture`` (OpenCV: a V4L2 device or a stream URL; the default) or ``virtual`` —
and the one function per kind that opens a device from its configuration section and
hands it back as the interface type: :func:`open_base` (a
:class:`~drivers.interfaces.MobileBase`), :func:`open_arm` (an
:class:`~drivers.interfaces.Arm`), :func:`open_cameras` (a
:class:`~drivers.interfaces.StereoPair`). A section is either already parsed (the
daemon's configuration holds them) or a plain table (a TOML table, a dict): that is parsed
here by the chosen backend's own section class, which validates its keys and raises
:class:`drivers.SectionError` naming each bad key. ``base_field`` and friends declare the
three sections inside a larger schema (``noviced.config``'s ``[devices]``).
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from typing import Any

from drivers import SectionError, sections, spec
from drivers.camera.section import VideoCaptureSection
from drivers.crsplus.section import CrsPlusSection
from drivers.interfaces import Arm, MobileBase, StereoPair
from drivers.labmate.section import LabmateSection
from drivers.virtual.sections import (
    VirtualArmSection,
    VirtualBaseSection,
    VirtualCameraSection,
)

log = logging.getLogger(__name__)

BASES: dict[str, type] = {"labmate": LabmateSection, "virtual": VirtualBaseSection}
ARMS: dict[str, type] = {"crsplus": CrsPlusSection, "virtual": VirtualArmSection}
CAMERAS: dict[str, type] = {"videocapture": VideoCaptureSection, "virtual": VirtualCameraSection}
DEFAULT_BASE, DEFAULT_ARM, DEFAULT_CAMERAS = "labmate", "crsplus", "videocapture"

BaseTable = sections.BaseSection | Mapping[str, Any]
ArmTable = sections.ArmSection | Mapping[str, Any]
CameraTable = sections.CameraSection | Mapping[str, Any]


# -- declaring the sections in a schema -----------------------------------------------------
def base_field(doc: str = "the platform") -> Any:
    """A dataclass field holding a platform section (``interface`` picks its class)."""
    return spec.interfaced(BASES, DEFAULT_BASE, doc)


def arm_field(doc: str = "the arm") -> Any:
    return spec.interfaced(ARMS, DEFAULT_ARM, doc)


def cameras_field(doc: str = "the cameras") -> Any:
    return spec.interfaced(CAMERAS, DEFAULT_CAMERAS, doc)


# -- parsing one section alone ----------------------------------------------------------------
def parse_base(table: Mapping[str, Any], key: str = "devices.base") -> sections.BaseSection:
    """A platform section from a plain table; :class:`drivers.SectionError` names each bad key
    (``key`` is the table's dotted name in those messages)."""
    return spec.parse_choice(BASES, DEFAULT_BASE, table, key)


def parse_arm(table: Mapping[str, Any], key: str = "devices.arm") -> sections.ArmSection:
    return spec.parse_choice(ARMS, DEFAULT_ARM, table, key)


def parse_cameras(table: Mapping[str, Any], key: str = "devices.cameras") -> sections.CameraSection:
    return spec.parse_choice(CAMERAS, DEFAULT_CAMERAS, table, key)


# -- opening ----------------------------------------------------------------------------------
def open_base(section: BaseTable, key: str = "devices.base") -> MobileBase:
    """Open the platform its section names (a parsed section, or a table parsed here first)."""
    parsed = parse_base(section, key) if isinstance(section, Mapping) else section
    _check_kind(parsed, BASES, key)
    log.debug("%s: opening interface %s", key, parsed.interface)
    return parsed.open()


def open_arm(section: ArmTable, key: str = "devices.arm") -> Arm:
    """Open the arm its section names. No speed is sent: ``set_speed(section.speed_pct)`` is
    the caller's, once it has halted whatever an earlier run left moving."""
    parsed = parse_arm(section, key) if isinstance(section, Mapping) else section
    _check_kind(parsed, ARMS, key)
    log.debug("%s: opening interface %s", key, parsed.interface)
    return parsed.open()


def open_cameras(section: CameraTable, key: str = "devices.cameras") -> StereoPair:
    """Open the stereo pair its section names."""
    parsed = parse_cameras(section, key) if isinstance(section, Mapping) else section
    _check_kind(parsed, CAMERAS, key)
    log.debug("%s: opening interface %s", key, parsed.interface)
    return parsed.open()


def _check_kind(section: object, table: Mapping[str, type], key: str) -> None:
    """A parsed section of another device kind (an arm's given to ``open_base``) is a caller's mistake."""
    if type(section) not in table.values():
        problem = (f"config key {key}: a {type(section).__name__} is not a section of this device "
                   f"(interfaces here: {', '.join(table)})")
        raise SectionError([problem])


__all__ = [
    "ARMS",
    "BASES",
    "CAMERAS",
    "DEFAULT_ARM",
    "DEFAULT_BASE",
    "DEFAULT_CAMERAS",
    "arm_field",
    "base_field",
    "cameras_field",
    "open_arm",
    "open_base",
    "open_cameras",
    "parse_arm",
    "parse_base",
    "parse_cameras",
]
