"""Emulators of a real cell's devices on the loopback interface, with the simulator's physics behind
them: the xArm controller (UFACTORY's protocol, for the unmodified SDK) and an ATI Net F/T."""

from metrology.emulate.netft import NetFTEmulator
from metrology.emulate.xarm import XArmEmulator

__all__ = ["NetFTEmulator", "XArmEmulator"]
