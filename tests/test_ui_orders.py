"""The page's order table follows every status the cell publishes, shoe steps and storages included.

A real `OrderBook` on a real Zenoh session publishes the statuses; the page's server
(`ServiceFeed` -> `ViewHub` -> `UiServer`) feeds a WebSocket client as the browser's would.
The oracle is a stock Zenoh client on its own session subscribed to `P/orders/*/status`:
whatever the bus last said of an order (what `order status` shows) is what the page's
latest orders section must show.
"""

from __future__ import annotations

import asyncio
import json
import threading
import time
from typing import Any

import aiohttp
import pytest
import zenoh

from plant_bridge.clock import SimClock
from plant_bridge.keys import Keys
from plant_bridge.messages import ShoeStatus
from plant_bridge.orders import OrderBook, OrderRecord
from plant_bridge.session import Bus
from plant_bridge.ui.alarms import AlarmLog
from plant_bridge.ui.feeds import ServiceFeed
from plant_bridge.ui.hub import HubOptions, ViewHub
from plant_bridge.ui.scene import CellScene
from plant_bridge.ui.server import UiServer
from tests.conftest import PREFIX, free_port, raw_session
from twin.cell import load_cell
from twin.robot import load_robot
from twin.state import TwinState


class _Service:
    """What `ServiceFeed` reads of the service: its twin state, clock and order book."""

    def __init__(self, book: OrderBook, clock: SimClock) -> None:
        self.book = book
        self.clock = clock
        self.state = TwinState()


class _BusStatuses:
    """The last status of every order as a stock Zenoh subscriber saw it."""

    def __init__(self, session: zenoh.Session) -> None:
        self.last: dict[str, dict[str, Any]] = {}
        self.count = 0
        self.changed = threading.Condition()
        self._sub = session.declare_subscriber(f"{PREFIX}/orders/*/status", self._on)

    def _on(self, sample: zenoh.Sample) -> None:
        st = json.loads(sample.payload.to_bytes())
        with self.changed:
            self.last[st["order_id"]] = st
            self.count += 1
            self.changed.notify_all()

    def ready(self, publisher: zenoh.Session, timeout: float = 20.0) -> None:
        """Until a status put on `publisher` reaches this subscriber (the sessions connected, the subscription
        known on the other side: a loaded machine takes seconds), then forget it."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            publisher.put(f"{PREFIX}/orders/READY-PROBE/status", json.dumps({"order_id": "READY-PROBE"}).encode())
            with self.changed:
                if self.changed.wait_for(lambda: "READY-PROBE" in self.last, 0.1):
                    break
        with self.changed:
            assert self.last.pop("READY-PROBE", None) is not None, "the MES session never heard the cell's session"
            self.count = 0

    def wait_for(self, count: int, timeout: float = 5.0) -> None:
        with self.changed:
            assert self.changed.wait_for(lambda: self.count >= count, timeout), f"{self.count} of {count} statuses"

    def close(self) -> None:
        self._sub.undeclare()


def _table(orders: list[dict[str, Any]]) -> dict[str, tuple[str, list[tuple[str, str | None, int | None]]]]:
    """What the page's order table prints of each order: its state, and each shoe's step@storage."""
    return {o["order_id"]: (o["state"], [(s["shoe_id"], s.get("step"), s.get("storage")) for s in o["shoes"]])
            for o in orders}


@pytest.fixture(scope="module")
def scene() -> CellScene:
    cell = load_cell()
    return CellScene(cell, load_robot(cell))


def test_the_order_table_follows_shoe_steps_and_storages_within_one_state(scene: CellScene) -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    cell_session = raw_session(listen=[endpoint])
    mes_session = raw_session(connect=[endpoint])
    bus = Bus(cell_session, Keys(PREFIX), SimClock(), "test")
    book = OrderBook(bus)
    heard = _BusStatuses(mes_session)
    heard.ready(cell_session)

    # the pair's life: accepted, first into dry at 3 and 2, then (still in progress) second dry at 12 and 11
    script: list[tuple[str, Any]] = [
        ("state", "in_progress"),
        ("shoe", ShoeStatus(shoe_id="MES-7-R", step="dry", storage=3, location="storage:3")),
        ("shoe", ShoeStatus(shoe_id="MES-7-L", step="dry", storage=2, side="left", location="storage:2")),
        ("shoe", ShoeStatus(shoe_id="MES-7-R", step="brush", storage=None, location="gripper")),
        ("shoe", ShoeStatus(shoe_id="MES-7-R", step="dry", storage=12, location="storage:12")),
        ("shoe", ShoeStatus(shoe_id="MES-7-L", step="dry", storage=11, side="left", location="storage:11")),
    ]

    async def main() -> None:
        hub = ViewHub(scene, ServiceFeed(_Service(book, bus.clock)), AlarmLog(), HubOptions(rate_hz=50.0))
        server = UiServer(hub, port=0)
        await server.start()
        stopping = asyncio.Event()
        runner = asyncio.create_task(hub.run(stopping))
        try:
            async with aiohttp.ClientSession() as http, http.ws_connect(server.url + "ws") as ws:
                latest: list[dict[str, Any]] = []

                async def page_shows(expected: dict[str, Any], timeout: float = 5.0) -> None:
                    nonlocal latest
                    try:
                        async with asyncio.timeout(timeout):
                            while _table(latest) != expected:
                                msg = json.loads((await ws.receive()).data)
                                if msg.get("type") == "frame" and "orders" in msg:
                                    latest = msg["orders"]
                    except TimeoutError:
                        raise AssertionError(f"the page shows {_table(latest)}; the bus said {expected}") from None

                sent = 1
                book.add("MES-7", OrderRecord(order=None, content=b"", state="accepted", shoes={
                    "MES-7-R": ShoeStatus(shoe_id="MES-7-R", step="waiting"),
                    "MES-7-L": ShoeStatus(shoe_id="MES-7-L", step="waiting", side="left"),
                }))
                for kind, what in script:
                    if kind == "state":
                        book.set_state("MES-7", what)
                    else:
                        book.set_shoe("MES-7", what)
                    sent += 1
                    await asyncio.to_thread(heard.wait_for, sent)
                    await page_shows(_table(list(heard.last.values())))
                assert _table(latest)["MES-7"] == ("in_progress", [("MES-7-R", "dry", 12), ("MES-7-L", "dry", 11)])
                assert _table(hub.view()["orders"]) == _table(list(heard.last.values()))  # GET /api/view too
        finally:
            stopping.set()
            await runner
            await server.stop()

    try:
        asyncio.run(main())
    finally:
        heard.close()
        bus.close()
        mes_session.close()
        cell_session.close()
