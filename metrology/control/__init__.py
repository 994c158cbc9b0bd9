"""Control: hybrid force-position motion with the safety layer, the planner, the explorer."""

from metrology.control.explore import (
    Explorer,
    ExplorerState,
    IterationRecord,
    TipSensing,
    sense_contacts,
)
from metrology.control.motion import (
    TARE_CYCLES,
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
    "open_motion",
    "sense_contacts",
]
