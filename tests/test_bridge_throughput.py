"""Every value a fast device writes reaches the twin through the bridge (OPC UA -> Zenoh -> mirror), none lost.

The device server runs in a process of its own (as in bench/bridge.py) and counts what it really
wrote: that count is the oracle. Each written value is unique (its write time), so the mirror's
distinct values are counted, not repeats. No rate is asserted (machines here are noisy): only that
nothing is lost at several thousand changes a second, and with each signal changing several times
between two of the subscription's publishes (its monitored items must queue them).
"""

from __future__ import annotations

import asyncio

import pytest

from bench.bridge import Device, bridged


@pytest.mark.slow
def test_no_value_lost_at_thousands_a_second() -> None:
    signals, period_ms = 80, 10.0  # 8,000 changes a second offered
    publishing_ms = 50.0  # five changes of every signal between two publishes
    dev = Device(signals, period_ms / 1000.0)
    dev.start()
    try:
        win, written, first, last = asyncio.run(bridged(dev, 2.0, publishing_ms))
    finally:
        dev.close()
    assert written >= signals * 50, f"the device wrote only {written} values in 2 s"
    received = win.received(first, last)
    assert received == written, f"{written - received} of {written} values lost between the device and the twin"
