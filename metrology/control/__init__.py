"""Control: hybrid force-position motion with the safety layer, the planner, the explorer.

The names below load on first use (PEP 562), so that the servo process
(`metrology.control.servo_process`), which needs the motion and the cell but no GP, starts
without importing torch."""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from metrology.control.explore import (
        Explorer,
        ExplorerState,
        IterationRecord,
        TipSensing,
        sense_contacts,
    )
    from metrology.control.motion import (
        TARE_CYCLES,
        ForceAbove,
        MotionChunk,
        MotionController,
        Smoother,
        WrenchCompensator,
        hybrid_step_mm,
        open_motion,
    )
    from metrology.control.planner import (
        APPROACH,
        GLOBAL,
        POLICY_CODES,
        POLICY_COLOURS,
        RECONTACT,
        SLIDE,
        Planner,
        local_direction,
    )
    from metrology.control.servo import WallClock
    from metrology.control.servo_process import open_controlled_cell, open_servo_process

_MODULE_OF = {
    **dict.fromkeys(
        ("Explorer", "ExplorerState", "IterationRecord", "TipSensing", "sense_contacts"), "explore"
    ),
    **dict.fromkeys(
        (
            "TARE_CYCLES",
            "ForceAbove",
            "MotionChunk",
            "MotionController",
            "Smoother",
            "WrenchCompensator",
            "hybrid_step_mm",
            "open_motion",
        ),
        "motion",
    ),
    **dict.fromkeys(
        (
            "APPROACH",
            "GLOBAL",
            "POLICY_CODES",
            "POLICY_COLOURS",
            "RECONTACT",
            "SLIDE",
            "Planner",
            "local_direction",
        ),
        "planner",
    ),
    "WallClock": "servo",
    "open_controlled_cell": "servo_process",
    "open_servo_process": "servo_process",
}

__all__ = [
    "APPROACH",
    "GLOBAL",
    "POLICY_CODES",
    "POLICY_COLOURS",
    "RECONTACT",
    "SLIDE",
    "TARE_CYCLES",
    "Explorer",
    "ExplorerState",
    "ForceAbove",
    "IterationRecord",
    "MotionChunk",
    "MotionController",
    "Planner",
    "Smoother",
    "TipSensing",
    "WallClock",
    "WrenchCompensator",
    "hybrid_step_mm",
    "local_direction",
    "open_controlled_cell",
    "open_motion",
    "open_servo_process",
    "sense_contacts",
]


def __getattr__(name: str):
    module = _MODULE_OF.get(name)
    if module is None:
        raise AttributeError(f"module 'metrology.control' has no attribute {name!r}")
    value = getattr(importlib.import_module(f"metrology.control.{module}"), name)
    globals()[name] = value  # the next lookup is a plain one
    return value
