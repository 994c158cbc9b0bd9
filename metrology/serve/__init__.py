"""Serving the cell to other software: an I++ DME server for CMM programs."""

from metrology.serve.ippdme import DEFAULT_PORT, DME_VERSION, DmeServer, Session, SessionLog
from metrology.serve.machine import Machine, Touch
from metrology.serve.protocol import Command, DmeError, parse_line

__all__ = [
    "DEFAULT_PORT",
    "DME_VERSION",
    "Command",
    "DmeError",
    "DmeServer",
    "Machine",
    "Session",
    "SessionLog",
    "Touch",
    "parse_line",
]
