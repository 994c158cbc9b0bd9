"""The F/T sensors of a real cell: UFACTORY's own, read from the xArm controller's real-time
report, and an ATI Net F/T over its UDP RDT protocol (through pynetft).

A source hands the cell its newest sample in the sensor frame (N, N·mm), stamped on the cell's
clock (seconds of `time.monotonic()` since the cell opened) with the time it arrived, and says
whether it is new since the last read. Staleness (no new sample for `[motion] ft_stale_s`) is
judged by the motion controller, as on the simulator; a sample arriving out of order is dropped
here (pynetft drops it by its RDT sequence and counts it) and counted.
"""

from __future__ import annotations

import time
from abc import ABC, abstractmethod
from typing import TYPE_CHECKING, Any

import numpy as np

from metrology.cell.base import Wrench
from metrology.errors import CellError, ConnectionLost, SensorFault

if TYPE_CHECKING:
    from metrology.config import NetFTSection

FIRST_SAMPLE_TIMEOUT_S = 2.0
# ATI's units (as pynetft names them) in N and N·mm
FORCE_UNIT_N = {"N": 1.0, "kN": 1000.0, "lbf": 4.4482216152605, "klbf": 4448.2216152605}
FORCE_UNIT_N["kgf"] = 9.80665
TORQUE_UNIT_NMM = {
    "N-mm": 1.0,
    "N-m": 1000.0,
    "kN-m": 1e6,
    "lbf-in": 112.98482933604,
    "lbf-ft": 1355.8179483314,
    "kgf-cm": 98.0665,
}


class FTSource(ABC):
    """A real F/T sensor's stream."""

    out_of_order = 0  # samples dropped for arriving after a newer one
    _wrench = Wrench(np.zeros(3), np.zeros(3), 0.0, fresh=False)

    @abstractmethod
    def read(self) -> Wrench:
        """The newest sample; `fresh` when it is new since the last read."""

    @property
    def last_t_s(self) -> float:
        """The arrival time of the newest sample read (cell clock, s)."""
        return self._wrench.t_s

    @abstractmethod
    def close(self) -> None:
        """Stop the stream."""


class XArmFT(FTSource):
    """UFACTORY's F/T sensor on the xArm's flange, through the SDK: enabled at open, its raw
    values (N, N·m; the controller's own zero and load compensation are not used, since the F/T
    calibration record removes bias and tool gravity in every orientation) taken from each frame
    of the real-time report, stamped with the frame's arrival."""

    def __init__(self, api: Any, frame_time_s, host: str):
        self.api, self._frame_time_s, self.host = api, frame_time_s, host
        code = api.set_ft_sensor_enable(1)
        if code != 0:
            raise CellError(
                f"the xArm controller at {host} would not enable its F/T sensor (SDK code {code}); "
                "is the sensor fitted and set up in UFACTORY Studio?"
            )
        self._last: Any = None
        deadline = time.monotonic() + FIRST_SAMPLE_TIMEOUT_S
        while api.ft_raw_force is None or not any(api.ft_raw_force):
            if time.monotonic() > deadline:
                raise CellError(
                    f"no F/T data in the xArm's real-time report from {host} within "
                    f"{FIRST_SAMPLE_TIMEOUT_S:g} s of enabling the sensor"
                )
            time.sleep(0.01)

    def read(self) -> Wrench:
        values = self.api.ft_raw_force  # a new list with each report frame
        if values is self._last:
            return self._wrench._replace(fresh=False)
        self._last = values
        w = np.asarray(values[:6], dtype=np.float64)
        if not np.isfinite(w).all():
            raise SensorFault(f"the xArm's F/T sensor sent a non-finite sample {w.tolist()}")
        self._wrench = Wrench(w[:3].copy(), w[3:] * 1000.0, self._frame_time_s())
        return self._wrench

    def close(self) -> None:
        try:
            self.api.set_ft_sensor_enable(0)
        except Exception:  # noqa: BLE001 - closing a connection already lost
            pass


class NetFT(FTSource):
    """An ATI Net F/T through pynetft: the counts per unit read from the sensor's own
    configuration (its web page, netftapi2.xml), RDT streaming at the sensor's rate, samples
    stamped with their arrival. pynetft drops and counts samples that come out of order."""

    def __init__(self, cfg: NetFTSection, opened_at: float):
        from pynetft import Client, Config

        self.host = f"{cfg.host}:{cfg.rdt_port}"
        self._opened_at = opened_at
        self._client = Client(
            Config(
                sensor_host=cfg.host or "",
                rdt_port=cfg.rdt_port,
                http_port=cfg.http_port,
            )  # pynetft reconnects after a gap; a gap longer than ft_stale_s stops the arm
        )
        self._client.start()
        if not self._client.wait_for_first_sample(FIRST_SAMPLE_TIMEOUT_S):
            health = self._client.health()
            self._client.stop()
            why = f": {health.last_error}" if health.last_error else ""
            raise CellError(
                f"no sample from the Net F/T at {self.host} within {FIRST_SAMPLE_TIMEOUT_S:g} s"
                f"{why} (its address, [cell.netft], and its RDT and web ports)"
            )
        self._last_sequence: int | None = None
        self._scale: tuple[float, float] | None = None

    def read(self) -> Wrench:
        sample = self._client.latest_sample()
        if sample is None or sample.rdt_sequence == self._last_sequence:
            if self._client.health().state.value == "faulted":
                raise ConnectionLost(
                    f"the Net F/T at {self.host} stopped: {self._client.health().last_error}"
                )
            return self._wrench._replace(fresh=False)
        self._last_sequence = sample.rdt_sequence
        if self._scale is None:
            try:
                self._scale = (
                    FORCE_UNIT_N[sample.force_unit.value],
                    TORQUE_UNIT_NMM[sample.torque_unit.value],
                )
            except KeyError as exc:
                raise SensorFault(
                    f"the Net F/T at {self.host} reports in units {sample.force_unit.value}, "
                    f"{sample.torque_unit.value}, which metrology does not convert"
                ) from exc
        f, t = self._scale
        self._wrench = Wrench(
            np.asarray(sample.force, dtype=np.float64) * f,
            np.asarray(sample.torque, dtype=np.float64) * t,
            sample.received_at_ns * 1e-9 - self._opened_at,
        )
        return self._wrench

    @property
    def out_of_order(self) -> int:  # type: ignore[override]
        return int(self._client.health().out_of_order_count)

    def close(self) -> None:
        self._client.stop()
