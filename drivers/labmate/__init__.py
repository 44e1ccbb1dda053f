"""TRC Labmate mobile platform: ``codec`` holds every byte of the wire protocol
(specified in ``docs/protocols/labmate.md``; the one module a user with TRC's
manual replaces) and ``driver`` holds ``LabmateBase``, the
:class:`drivers.interfaces.MobileBase` over a serial line (transactions,
retransmission, duplicate-safe motion, reconnection, link statistics)."""

from drivers.labmate.driver import LabmateBase

__all__ = ["LabmateBase"]
