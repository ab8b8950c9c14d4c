"""Calibration in the running service: the calibrated cell, brush wear, probes, history on Zenoh.

- At start the cell is the configured one with every calibration of the history applied
  (`twin.calibration.apply`); a calibration recorded while the service runs (the
  `calibrate` commands write the same history) is picked up within a second, and every
  part that plans uses the new cell at once.
- Brush wear (paper section 9): the PLC's contact-work counter of each felt roller is the
  usage; a wear model fitted to the photocell measurements predicts the radius, and when
  the predicted change would move the contact by more than the force tolerance (1 N, i.e.
  0.5 mm at 2.1 N/mm) a probe is due. The controller runs it when the gripper is free.
- `P/calibration/history` answers `get` with every record (`?machine=NAME` or `?brush=NAME`).
- A roller near its minimum radius raises an alarm on `P/events`.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from pathlib import Path
from typing import Any

import zenoh

from plant_bridge.messages import encode
from plant_bridge.session import JSON, Bus, undeclare
from twin.calibration import (
    CalibrationError,
    CalibrationHistory,
    WearModel,
    apply,
    calibrate_brush,
    radius_from_sweep,
    tolerance_mm,
    wear_samples,
)
from twin.calibration.photocell import probe_sweep_from_dict
from twin.cell import Cell

__all__ = ["CellCalibration"]

log = logging.getLogger(__name__)


class CellCalibration:
    def __init__(self, base: Cell, state_dir: Path, bus: Bus, force_tolerance_n: float = 1.0) -> None:
        self.base = base
        self.bus = bus
        self.history = CalibrationHistory(state_dir)
        self.force_tolerance_n = force_tolerance_n
        self.cell = apply(base, self.history)
        self.listeners: list[Callable[[Cell], None]] = []
        self._mtime = self._stamp()
        self._wear_models: dict[str, tuple[tuple, WearModel | None]] = {}
        self._queryable: zenoh.Queryable | None = None
        self._alarmed: set[str] = set()

    @property
    def rollers(self) -> list[str]:
        return [n for n, t in self.cell.tools.items() if t.kind == "roller"]

    def start(self) -> None:
        self._queryable = self.bus.session.declare_queryable(self.bus.keys.calibration_history, self._on_query)

    def stop(self) -> None:
        undeclare(self._queryable)

    # ------------------------------------------------------------------ the calibrated cell
    def _stamp(self) -> tuple[int, int] | None:
        p = self.history.path
        try:
            st = p.stat()
        except FileNotFoundError:
            return None
        return (st.st_mtime_ns, st.st_size)

    def poll(self) -> bool:
        """Reload the history if another process recorded a calibration; True if the cell changed."""
        stamp = self._stamp()
        if stamp == self._mtime:
            return False
        self._mtime = stamp
        try:
            cell = apply(self.base, self.history)
        except CalibrationError as e:
            self.bus.event("alarm", f"calibration history unreadable: {e}", code="calibration", source="calibration")
            return False
        self._set_cell(cell, "history changed")
        return True

    def _set_cell(self, cell: Cell, why: str) -> None:
        self.cell = cell
        for fn in self.listeners:
            fn(cell)
        log.info("calibrated cell updated (%s)", why)

    # ------------------------------------------------------------------ brush wear
    def wear_model(self, tool: str) -> WearModel | None:
        """The tool's wear fit to its measurements; made again only when the history or the tool changed
        (the controller asks before every visit: a fit each time held the event loop for milliseconds)."""
        key = (self._mtime, self.cell.tool(tool))
        cached = self._wear_models.get(tool)
        if cached is not None and cached[0] == key:
            return cached[1]
        samples = wear_samples(self.history, tool)
        model = WearModel.fit(self.cell.tool(tool), samples) if samples else None
        self._wear_models[tool] = (key, model)
        return model

    def probe_due(self, tool: str, work_kj: float) -> bool:
        """A photocell measurement is due: none yet, or the predicted wear reaches the force tolerance."""
        model = self.wear_model(tool)
        if model is None:
            return True
        tol = tolerance_mm(self.cell.tool(tool), self.force_tolerance_n)
        if model.rate_mm_per_unit is None:  # one measurement: measure again after some work to learn the rate
            return work_kj - model.last_usage > 1.0
        return model.measurement_due(work_kj, tol)

    def record_probe(self, tool: str, sweep: dict[str, Any], work_kj: float) -> float:
        """Fit the radius to the robot's sweep, record it, move the TCP; returns the radius [mm]."""
        radius = radius_from_sweep(probe_sweep_from_dict(sweep))
        previous = self.cell.tool(tool).radius_mm
        result = calibrate_brush(self.cell, tool, radius)
        self.history.record_brush(tool, radius, previous_radius_mm=previous, contact_work_kj=work_kj,
                                  contact_position=tuple(result.contact_position), source="photocell",
                                  ts=self.bus.clock.now())
        self._mtime = self._stamp()
        self._set_cell(self.cell.with_tool_radius(tool, radius), f"{tool} measured {radius:.2f} mm")
        self.bus.event("info", f"{tool}: photocell radius {radius:.2f} mm (was {previous:.2f} mm), TCP moved "
                       f"{previous - radius:+.2f} mm", code="brush-measured", source="calibration")
        if result.near_minimum and tool not in self._alarmed:
            self._alarmed.add(tool)
            self.bus.event("alarm", f"{tool} is near its minimum radius ({radius:.1f} mm): replace the felt roller",
                           code="roller-worn", source="calibration")
        return radius

    # ------------------------------------------------------------------ history on Zenoh
    def _on_query(self, query: zenoh.Query) -> None:
        try:
            params = dict(query.parameters) if query.parameters is not None else {}
        except Exception:  # noqa: BLE001
            params = {}
        name = params.get("machine") or params.get("brush")
        kind = "frame" if "machine" in params else "brush" if "brush" in params else None
        try:
            entries = [e.to_dict() for e in self.history.entries(kind=kind, name=name)]
            query.reply(self.bus.keys.calibration_history, encode(entries), encoding=JSON)
        except Exception as e:  # noqa: BLE001
            log.warning("calibration history query failed: %s", e)
