"""The simulation clock: unix seconds that run `time_scale` times faster than the wall.

With `time_scale = 600`, ten minutes of drying take one second of wall time. Every part
of one process shares one clock, and the simulated plant's process runs the same clock
(`SimClock.at(*clock.reference())`: CLOCK_MONOTONIC is one for the machine); `ts` fields
carry its time.
"""

from __future__ import annotations

import asyncio
import time

__all__ = ["SimClock"]


class SimClock:
    def __init__(self, time_scale: float = 1.0, start_unix: float | None = None) -> None:
        if not time_scale > 0:
            raise ValueError(f"time scale must be positive, got {time_scale}")
        self.time_scale = float(time_scale)
        self._t0 = time.time() if start_unix is None else float(start_unix)
        self._m0 = time.monotonic()

    @classmethod
    def at(cls, time_scale: float, t_sim: float, t_mono: float) -> SimClock:
        """The clock that read `t_sim` at CLOCK_MONOTONIC `t_mono` (shared across processes of one machine)."""
        clock = cls(time_scale, start_unix=t_sim)
        clock._m0 = float(t_mono)
        return clock

    def reference(self) -> tuple[float, float, float]:
        """(time scale, simulation time, monotonic time) of one instant: `SimClock.at(*ref)` is this clock."""
        return (self.time_scale, self._t0, self._m0)

    def now(self) -> float:
        """Simulation time [s, unix]."""
        return self._t0 + (time.monotonic() - self._m0) * self.time_scale

    def elapsed(self) -> float:
        """Simulation seconds since the clock started."""
        return (time.monotonic() - self._m0) * self.time_scale

    def wall(self, sim_s: float) -> float:
        """Wall seconds that `sim_s` simulation seconds take."""
        return max(0.0, sim_s) / self.time_scale

    async def sleep(self, sim_s: float) -> None:
        await asyncio.sleep(self.wall(sim_s))

    async def sleep_until(self, t_sim: float) -> None:
        await asyncio.sleep(self.wall(t_sim - self.now()))
