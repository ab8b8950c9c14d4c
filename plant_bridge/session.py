"""Opening Zenoh sessions from the cell's settings, and the small bus every part talks through."""

from __future__ import annotations

import asyncio
import json
import logging
import threading
from collections.abc import Callable, Iterable
from typing import Any

import zenoh

from plant_bridge import security
from plant_bridge.clock import SimClock
from plant_bridge.keys import Keys
from plant_bridge.messages import Event, IoSignal, encode
from twin.cell import ZenohSettings

__all__ = ["zenoh_config", "open_session", "undeclare", "Bus", "JSON"]

log = logging.getLogger(__name__)
JSON = zenoh.Encoding.APPLICATION_JSON
_log_init = threading.Lock()
_log_done = False


def zenoh_config(
    settings: ZenohSettings,
    *,
    listen: Iterable[str] | None = None,
    connect: Iterable[str] | None = None,
    mode: str | None = None,
    key_prefix: str | None = None,
) -> zenoh.Config:
    """A Zenoh config: the cell's settings, with `listen`/`connect`/`mode` overriding them.

    `[zenoh.security]` (plant_bridge.security) adds TLS, authentication and access control, and
    turns `tcp/` endpoints into `tls/` ones when TLS is on; `key_prefix` overrides the key space
    its access-control rules cover (a router serving several cells passes `<prefix>/*`).
    """
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode or settings.mode))
    conf.insert_json5("scouting/multicast/enabled", json.dumps(bool(settings.multicast_scouting)))
    lst = security.endpoints(settings, settings.listen if listen is None else listen)
    con = security.endpoints(settings, settings.connect if connect is None else connect)
    conf.insert_json5("listen/endpoints", json.dumps(lst))
    conf.insert_json5("connect/endpoints", json.dumps(con))
    for key, value in settings.extra.items():
        if key != "security":
            conf.insert_json5(key.replace(".", "/"), json.dumps(value))
    for key, value in security.security_keys(settings, key_prefix).items():
        conf.insert_json5(key, json.dumps(value))
    return conf


def open_session(conf: zenoh.Config) -> zenoh.Session:
    global _log_done
    with _log_init:
        if not _log_done:
            zenoh.init_log_from_env_or("error")
            _log_done = True
    return zenoh.open(conf)


def undeclare(*entities: object) -> None:
    """Undeclare Zenoh entities (subscribers, queryables, publishers) at shutdown; None and ones
    whose session already closed are passed over."""
    for ent in entities:
        if ent is None:
            continue
        try:
            ent.undeclare()  # type: ignore[attr-defined]
        except Exception:  # noqa: BLE001 - the session may be closing
            pass


class Bus:
    """Puts typed messages as JSON, publishes events, and hands samples to an asyncio loop."""

    def __init__(self, session: zenoh.Session, keys: Keys, clock: SimClock, source: str) -> None:
        self.session = session
        self.keys = keys
        self.clock = clock
        self.source = source
        self._publishers: dict[str, zenoh.Publisher] = {}
        self._lock = threading.Lock()

    def publisher(self, key: str) -> zenoh.Publisher:
        pub = self._publishers.get(key)
        if pub is None:
            with self._lock:
                pub = self._publishers.get(key)
                if pub is None:
                    pub = self.session.declare_publisher(key, encoding=JSON)
                    self._publishers[key] = pub
        return pub

    def put(self, key: str, msg: Any) -> None:
        """Put `msg` (a struct, dict or pre-encoded bytes) as JSON on `key`."""
        payload = msg if isinstance(msg, (bytes, bytearray)) else encode(msg)
        self.publisher(key).put(bytes(payload))

    def put_io(self, device: str, signal: str, value: Any, ts: float | None = None) -> None:
        self.put(self.keys.io(device, signal), IoSignal(value=value, ts=self.clock.now() if ts is None else ts))

    def event(self, severity: str, message: str, *, code: str | None = None, order_id: str | None = None,
              source: str | None = None) -> Event:
        ev = Event(severity=severity, source=source or self.source, message=message, ts=self.clock.now(),
                   code=code, order_id=order_id)  # type: ignore[arg-type]
        (log.warning if severity != "info" else log.info)("%s: %s", ev.source, message)
        self.put(self.keys.events, ev)
        return ev

    def subscribe_async(
        self, key: str, loop: asyncio.AbstractEventLoop, handler: Callable[[str, str, bytes], None]
    ) -> zenoh.Subscriber:
        """Subscribe; `handler(key, kind, payload)` runs on `loop` ("put" or "delete")."""

        def cb(sample: zenoh.Sample) -> None:
            kind = "delete" if sample.kind == zenoh.SampleKind.DELETE else "put"
            try:
                loop.call_soon_threadsafe(handler, str(sample.key_expr), kind, sample.payload.to_bytes())
            except RuntimeError:  # loop closed during shutdown
                pass

        return self.session.declare_subscriber(key, cb)

    def close(self) -> None:
        undeclare(*self._publishers.values())
        self._publishers.clear()
