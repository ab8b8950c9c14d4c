"""Recording every message under `P/**` to MCAP: one channel a key, JSON with flat JSON Schemas.

Each raw channel carries what arrived on its key, unchanged (`finishing-cell replay` puts it back),
with a schema Foxglove's JSON-schema parser loads (`plant_bridge.recording_schemas`: object root,
one type a property). An optional `derive` hook (`plant_bridge.ui.foxglove_channels.FoxgloveChannels`)
adds channels computed from the cell's messages in Foxglove's own protobuf schemas (3D transforms and
scene, the log, the plotted signals), written beside their source with the same log time.

Samples are queued on the transport's thread and written by one writer thread, so a
burst never blocks Zenoh; `close()` drains the queue and finishes the file (summary and
index), so the recording opens in Foxglove and in the `mcap` library.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from collections.abc import Callable
from pathlib import Path
from typing import BinaryIO

import zenoh
from mcap.writer import CompressionType, Writer

from plant_bridge.keys import Keys
from plant_bridge.recording_schemas import ChannelSchema, RawChannels
from plant_bridge.session import undeclare

__all__ = ["Recorder", "Derive"]

# (key, payload, log time [ns]) -> [(topic, channel schema, encoded message)]
Derive = Callable[[str, bytes, int], "list[tuple[str, ChannelSchema, bytes]]"]

log = logging.getLogger(__name__)


class Recorder:
    def __init__(self, session: zenoh.Session, keys: Keys, path: str | Path, key_expr: str | None = None,
                 derive: Derive | None = None) -> None:
        self.session = session
        self.derive = derive
        self.keys = keys
        self.path = Path(path)
        self.key_expr = key_expr or keys.all
        self._queue: deque[tuple[str, bytes, int]] = deque()
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="mcap-recorder", daemon=True)
        self._sub: zenoh.Subscriber | None = None
        self._stream: BinaryIO | None = None
        self._writer: Writer | None = None
        self._schemas: dict[ChannelSchema, int] = {}
        self._raw: RawChannels[int] = RawChannels(keys, self._register)
        self._derived: dict[tuple[str, ChannelSchema], int] = {}
        self._seq = 0
        self.written = 0

    def start(self) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._stream = self.path.open("wb")
        self._writer = Writer(self._stream, compression=CompressionType.ZSTD)
        self._writer.start(profile="", library="finishing-cell")
        self._thread.start()
        self._sub = self.session.declare_subscriber(self.key_expr, self._on_sample)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        if sample.kind == zenoh.SampleKind.DELETE:
            payload = b'{"deleted": true}'
        else:
            payload = sample.payload.to_bytes()
        self._queue.append((str(sample.key_expr), payload, time.time_ns()))
        self._wake.set()

    def _register(self, topic: str, schema: ChannelSchema | None) -> int:
        """A new channel; a schema written once however many channels use it (None: schemaless JSON)."""
        assert self._writer is not None
        if schema is None:
            return self._writer.register_channel(topic=topic, message_encoding="json", schema_id=0)
        sid = self._schemas.get(schema)
        if sid is None:
            sid = self._writer.register_schema(name=schema.name, encoding=schema.encoding, data=schema.data)
            self._schemas[schema] = sid
        return self._writer.register_channel(topic=topic, message_encoding=schema.message_encoding, schema_id=sid)

    def _drain(self) -> None:
        assert self._writer is not None
        q = self._queue
        while q:
            key, payload, t_ns = q.popleft()
            self._seq += 1
            self._writer.add_message(channel_id=self._raw.channel(key, payload), log_time=t_ns, data=payload,
                                     publish_time=t_ns, sequence=self._seq)
            self.written += 1
            if self.derive is not None:
                self._write_derived(key, payload, t_ns)

    def _write_derived(self, key: str, payload: bytes, t_ns: int) -> None:
        assert self._writer is not None and self.derive is not None
        try:
            derived = self.derive(key, payload, t_ns)
        except Exception as e:  # noqa: BLE001 - the cell's own channels are recorded whatever happens here
            log.warning("recorder: derived channels of %s: %s", key, e)
            return
        for topic, schema, data in derived:
            ch = self._derived.get((topic, schema))
            if ch is None:
                ch = self._derived[(topic, schema)] = self._register(topic, schema)
            self._seq += 1
            self._writer.add_message(channel_id=ch, log_time=t_ns, data=data, publish_time=t_ns, sequence=self._seq)
            self.written += 1

    def _loop(self) -> None:
        while not self._stop.is_set():
            self._wake.wait(timeout=0.5)
            self._wake.clear()
            try:
                self._drain()
            except Exception as e:  # noqa: BLE001 - keep recording what can be recorded
                log.warning("recorder: %s", e)

    def close(self) -> None:
        undeclare(self._sub)
        self._sub = None
        self._stop.set()
        self._wake.set()
        if self._thread.is_alive():
            self._thread.join(timeout=10.0)
        if self._writer is not None:
            self._drain()
            self._writer.finish()
            self._writer = None
        if self._stream is not None:
            self._stream.close()
            self._stream = None
        log.info("recording %s: %d messages", self.path, self.written)
