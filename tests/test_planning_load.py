"""The cell never stalls while it plans: 20 orders queued at once, the plant's links and PackML watched from outside.

The optimiser runs in worker processes and the simulated plant in its own process, so the
service's event loop keeps its links to the PLC, the SCADA and the robot alive however much
there is to plan. A raw Zenoh subscriber (as an operator's tool would be) records every
event on `P/events` and the PackML state of every `P/twin/state` while the orders plan.
"""

from __future__ import annotations

import json
import threading
import time
from pathlib import Path

import pytest

from tests.conftest import PREFIX, get_json, raw_session, start_service, stop_service, wait_ready
from tests.test_service import TOE_PLAN, order

pytestmark = pytest.mark.slow

N_ORDERS = 20
TIME_SCALE = 300
STALL_CODES = {"link-down", "link-retry", "cell-held", "cell-suspended"}


def _orders() -> list[dict]:
    """20 orders that cannot share a program: each size once, then other doses of cream."""
    out = []
    for i in range(N_ORDERS):
        size = 35 + i % 14
        plan = TOE_PLAN if i < 14 else TOE_PLAN.replace("amount=1.0ml", f"amount={1.1 + 0.1 * (i - 14):.1f}ml")
        out.append(order(f"LOAD-{i:02d}", shoe={"model": "oxford", "size_eu": size, "upper": "leather",
                                                "colour": "black"}, plan_text=plan))
    return out


class _Watcher:
    def __init__(self, endpoint: str) -> None:
        self.session = raw_session(connect=[endpoint])
        self.events: list[dict] = []
        self.packml: list[str] = []
        self.lock = threading.Lock()
        self.subs = [self.session.declare_subscriber(f"{PREFIX}/events", self._on_event),
                     self.session.declare_subscriber(f"{PREFIX}/twin/state", self._on_state)]

    def _on_event(self, sample) -> None:  # noqa: ANN001
        with self.lock:
            self.events.append(json.loads(sample.payload.to_bytes()))

    def _on_state(self, sample) -> None:  # noqa: ANN001
        st = json.loads(sample.payload.to_bytes()).get("packml_state")
        with self.lock:
            if not self.packml or self.packml[-1] != st:
                self.packml.append(st)

    def close(self) -> None:
        for s in self.subs:
            s.undeclare()
        self.session.close()


def test_twenty_orders_plan_without_a_link_lost_or_a_hold(tmp_path: Path) -> None:
    svc = start_service(tmp_path, time_scale=TIME_SCALE)
    watcher = None
    try:
        mes = raw_session(connect=[svc.endpoint])
        wait_ready(svc, mes)
        watcher = _Watcher(svc.endpoint)
        time.sleep(0.5)
        for o in _orders():
            mes.put(f"{PREFIX}/mes/orders/{o['order_id']}", json.dumps(o).encode())
        deadline = time.monotonic() + 600
        states: dict[str, str] = {}
        while time.monotonic() < deadline:
            assert svc.alive(), svc.log()[-3000:]
            states = {r["order_id"]: r["state"] for r in get_json(mes, f"{PREFIX}/orders/**", timeout=2.0)}
            if len(states) == N_ORDERS and all(s != "accepted" for s in states.values()):
                break
            time.sleep(0.5)
        else:
            raise AssertionError(f"20 orders not planned in 600 s: {states}")
        with watcher.lock:
            events, packml = list(watcher.events), list(watcher.packml)
        mes.close()
    finally:
        if watcher is not None:
            watcher.close()
        assert stop_service(svc) == 0, svc.log()[-3000:]
    assert all(s in ("planned", "in_progress", "done") for s in states.values()), states
    optimised = [e for e in events if e.get("code") == "optimised"]
    assert len(optimised) == 2 * N_ORDERS, f"{len(optimised)} programs optimised, expected one a shoe"
    stalls = [e for e in events if e.get("code") in STALL_CODES]
    assert not stalls, stalls
    holds = [e for e in events if e.get("code") == "packml" and ("Holding" in e["message"] or "Held" in e["message"])]
    assert not holds, holds
    assert "Holding" not in packml and "Held" not in packml, packml
    assert "Execute" in packml  # the watcher did see the machine's state
