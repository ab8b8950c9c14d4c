"""Recordings as Foxglove reads them: every channel's schema by the viewer's rules, every message by its schema.

The oracles, each independent of `plant_bridge.recording_schemas`:
- the viewer's JSON-schema rules, written here from Foxglove's parser (`parseJsonSchema` in the last
  open-source Foxglove Studio and in Lichtblick): an object root with `properties`, every property
  exactly one `type` string, nested objects likewise, array items of one non-array type, no `$ref`,
  `anyOf`, `oneOf`, `allOf`;
- `jsonschema` (Draft 2020-12) validating every JSON message against its channel's schema, where the
  documented `"nullable": true` lets that one field be null;
- protobuf: the message classes built from the channel's own FileDescriptorSet in a fresh descriptor
  pool, and Foxglove's official classes (`foxglove_schemas_protobuf`) by the schema's name.
"""

from __future__ import annotations

import json
import threading
import time
from collections import Counter, defaultdict
from pathlib import Path
from typing import Any

import jsonschema
import pytest
from foxglove_schemas_protobuf.Log_pb2 import Log
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from google.protobuf.wrappers_pb2 import DoubleValue
from mcap.reader import make_reader

from plant_bridge.messages import Command, Event, IoSignal, Order, OrderStatus, schema_of
from plant_bridge.recording_schemas import FlatSchemaError, conforms, flat_schema, flatten, infer_schema
from plant_bridge.replay import Recording
from tests.conftest import PREFIX, raw_session, start_service, stop_service, wait_ready
from tests.test_service import order

pytestmark = pytest.mark.slow

SHAPE_KEY = f"{PREFIX}/io/plc/test.shape"  # a signal that is a number, then a string, then null
ALARM_TEXT = "felt roller jammed (test rig)"
WARNING_TEXT = "cream level low (test rig)"


# ---------------------------------------------------------------------- the viewer's rules
_SCALARS = ("boolean", "string", "number", "integer")
_UNIONS = ("$ref", "anyOf", "oneOf", "allOf")


def viewer_violations(schema: dict[str, Any]) -> list[str]:
    """Why Foxglove's JSON-schema parser would refuse `schema` (empty: it loads)."""
    out: list[str] = []

    def obj(node: dict[str, Any], path: str) -> None:
        for k in _UNIONS:
            if k in node:
                out.append(f"{path or '<root>'}: {k}")
        if node.get("type") != "object":
            out.append(f"{path or '<root>'}: expected \"type\": \"object\", got {node.get('type')!r}")
            return
        props = node.get("properties")
        if not isinstance(props, dict):
            out.append(f"{path or '<root>'}: an object without `properties`")
            return
        for name, f in props.items():
            field(f, f"{path}.{name}" if path else name)

    def field(f: Any, path: str) -> None:
        if not isinstance(f, dict):
            out.append(f"{path}: not a schema")
            return
        for k in _UNIONS:
            if k in f:
                out.append(f"{path}: {k}")
        t = f.get("type")
        if not isinstance(t, str):
            out.append(f"{path}: needs exactly one type, got {t!r}")
        elif t == "string":
            if f.get("contentEncoding") not in (None, "base64"):
                out.append(f"{path}: contentEncoding {f['contentEncoding']!r}")
        elif t == "object":
            obj(f, path)
        elif t == "array":
            items = f.get("items")
            if not isinstance(items, dict):
                out.append(f"{path}: an array without one `items` schema")
                return
            for k in _UNIONS:
                if k in items:
                    out.append(f"{path}[]: {k}")
            it = items.get("type")
            if it == "object":
                obj(items, f"{path}[]")
            elif it == "string" and items.get("contentEncoding") is not None:
                out.append(f"{path}[]: contentEncoding in an array item")
            elif it not in _SCALARS:
                out.append(f"{path}[]: unsupported item type {it!r}")
        elif t not in _SCALARS:
            out.append(f"{path}: unsupported type {t!r}")

    obj(schema, "")
    return out


def _with_nulls(node: Any) -> Any:
    """The schema for a validator: a field marked `"nullable": true` is its type or null."""
    if isinstance(node, list):
        return [_with_nulls(x) for x in node]
    if not isinstance(node, dict):
        return node
    out = {k: _with_nulls(v) if k in ("properties", "items") or isinstance(v, dict) else v for k, v in node.items()}
    if "properties" in node:
        out["properties"] = {k: _with_nulls(v) for k, v in node["properties"].items()}
    if node.get("nullable") is True:
        out["type"] = [node["type"], "null"]
        if "enum" in out:
            out["enum"] = [*out["enum"], None]
    return out


def _classes_from(fds_bytes: bytes) -> dict[str, Any]:
    """The message classes a FileDescriptorSet defines, built in a pool of their own."""
    fds = descriptor_pb2.FileDescriptorSet.FromString(fds_bytes)
    pool = descriptor_pool.DescriptorPool()
    for f in fds.file:
        pool.Add(f)
    out = {}
    for f in fds.file:
        fd = pool.FindFileByName(f.name)
        for name, d in fd.message_types_by_name.items():
            out[f"{f.package}.{name}" if f.package else name] = message_factory.GetMessageClass(d)
    return out


def _official(name: str) -> Any:
    if name == "google.protobuf.DoubleValue":
        return DoubleValue
    assert name.startswith("foxglove."), name
    import importlib

    short = name.split(".", 1)[1]
    return getattr(importlib.import_module(f"foxglove_schemas_protobuf.{short}_pb2"), short)


# ---------------------------------------------------------------------- the recording
@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> Path:
    tmp = tmp_path_factory.mktemp("rec")
    path = tmp / "run.mcap"
    svc = start_service(tmp, "--record", str(path), "--opcua-port", "0", time_scale=200)
    mes = raw_session(connect=[svc.endpoint])
    done = threading.Event()

    def on_status(sample) -> None:  # noqa: ANN001
        if json.loads(sample.payload.to_bytes())["state"] in ("done", "failed"):
            done.set()

    sub = mes.declare_subscriber(f"{PREFIX}/orders/SCH-1/status", on_status)
    try:
        wait_ready(svc, mes)
        time.sleep(0.3)
        mes.put(f"{PREFIX}/mes/orders/SCH-1", json.dumps(order("SCH-1", pair=False)))
        for value in (1.5, "two", None):
            mes.put(SHAPE_KEY, json.dumps({"value": value, "ts": time.time()}))
            time.sleep(0.05)
        for severity, text in (("alarm", ALARM_TEXT), ("warning", WARNING_TEXT)):
            mes.put(f"{PREFIX}/events", json.dumps({"severity": severity, "source": "test-rig", "message": text,
                                                    "ts": time.time(), "code": "test"}))
        assert done.wait(90), svc.log()
        time.sleep(1.5)
    finally:
        sub.undeclare()
        mes.close()
        assert stop_service(svc) == 0, svc.log()
    return path


@pytest.fixture(scope="module")
def contents(recording: Path) -> dict[str, Any]:
    """Summary and every message of the recording, read by the mcap library."""
    with recording.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        messages = list(reader.iter_messages())
    assert summary is not None and summary.statistics is not None and summary.chunk_indexes
    assert summary.statistics.message_count == len(messages)
    return {"summary": summary, "messages": messages}


def test_every_json_schema_loads_in_the_viewer(contents: dict[str, Any]) -> None:
    summary = contents["summary"]
    json_channels = [c for c in summary.channels.values() if c.message_encoding == "json"]
    assert len(json_channels) > 100
    for ch in json_channels:
        assert ch.schema_id != 0, f"{ch.topic}: no schema"
        schema = summary.schemas[ch.schema_id]
        assert schema.encoding == "jsonschema", ch.topic
        assert viewer_violations(json.loads(schema.data)) == [], (ch.topic, schema.name)
    for ch in summary.channels.values():
        if ch.message_encoding != "json":
            assert ch.message_encoding == "protobuf" and summary.schemas[ch.schema_id].encoding == "protobuf"


def test_the_rules_refuse_what_the_viewer_refused() -> None:
    """The checker bites on msgspec's own schemas (what the recordings held before), passes their flat form."""
    for kind in (Order, OrderStatus, Event, Command, IoSignal):
        assert viewer_violations(schema_of(kind)), kind.__name__
    for kind in (Order, OrderStatus, Event, Command):
        assert viewer_violations(flat_schema(kind)) == [], kind.__name__
    assert viewer_violations({"type": "object", "properties": {"x": {"type": ["number", "null"]}}})
    assert viewer_violations({"type": "object", "properties": {"x": {"type": "array", "items": {"type": "array"}}}})
    assert viewer_violations({"type": "object", "properties": {"o": {"type": "object"}}})


def test_every_message_decodes_with_its_channel_schema(contents: dict[str, Any]) -> None:
    validators: dict[int, jsonschema.Draft202012Validator] = {}
    classes: dict[int, tuple[Any, Any]] = {}
    counts: Counter[str] = Counter()
    for schema, ch, m in contents["messages"]:
        if ch.message_encoding == "json":
            v = validators.get(schema.id)
            if v is None:
                s = _with_nulls(json.loads(schema.data))
                jsonschema.Draft202012Validator.check_schema(s)
                v = validators[schema.id] = jsonschema.Draft202012Validator(s)
            errors = [e.message for e in v.iter_errors(json.loads(m.data))]
            assert not errors, (ch.topic, schema.name, errors[:3], m.data[:200])
            counts["json"] += 1
        else:
            pair = classes.get(schema.id)
            if pair is None:
                own = _classes_from(schema.data)[schema.name]
                official = _official(schema.name)
                # the schema is the official one: the same file, field for field
                fds = descriptor_pb2.FileDescriptorSet.FromString(schema.data)
                mine = next(f for f in fds.file if f.name == official.DESCRIPTOR.file.name)
                theirs = descriptor_pb2.FileDescriptorProto()
                official.DESCRIPTOR.file.CopyToProto(theirs)
                assert mine == theirs, schema.name
                pair = classes[schema.id] = (own, official)
            own, official = pair
            a, b = own.FromString(m.data), official.FromString(m.data)
            assert a.SerializeToString(deterministic=True) == m.data == b.SerializeToString(deterministic=True)
            counts[schema.name] += 1
    assert counts["json"] > 1000
    assert counts["foxglove.FrameTransforms"] > 5 and counts["foxglove.SceneUpdate"] >= 1
    assert counts["foxglove.Log"] >= 3 and counts["google.protobuf.DoubleValue"] > 100


def test_events_are_foxglove_logs(contents: dict[str, Any]) -> None:
    events: dict[int, list[dict]] = defaultdict(list)
    logs: dict[int, list[Log]] = defaultdict(list)
    for _s, ch, m in contents["messages"]:
        if ch.topic == f"{PREFIX}/events":
            events[m.log_time].append(json.loads(m.data))
        elif ch.topic == "/cell/log":
            logs[m.log_time].append(Log.FromString(m.data))
    levels = {"info": Log.Level.INFO, "warning": Log.Level.WARNING, "alarm": Log.Level.ERROR}
    assert sum(map(len, events.values())) == sum(map(len, logs.values())) >= 5
    for t, evs in events.items():
        assert len(logs[t]) == len(evs)
        for ev, lg in zip(evs, logs[t], strict=True):
            assert lg.message == ev["message"] and lg.name == ev["source"]
            assert lg.level == levels[ev["severity"]]
            assert abs(lg.timestamp.seconds + lg.timestamp.nanos / 1e9 - ev["ts"]) < 1e-6
            assert lg.file == (ev.get("code") or "")
    by_text = {lg.message: lg for ls in logs.values() for lg in ls}
    assert by_text[ALARM_TEXT].level == Log.Level.ERROR and by_text[WARNING_TEXT].level == Log.Level.WARNING
    assert any(lg.level == Log.Level.INFO and lg.name == "service" for ls in logs.values() for lg in ls)


def test_numeric_signals_plot_one_channel_each(contents: dict[str, Any]) -> None:
    expected: Counter[tuple[str, int, float]] = Counter()
    got: Counter[tuple[str, int, float]] = Counter()
    head = f"{PREFIX}/io/"
    for _s, ch, m in contents["messages"]:
        if ch.topic.startswith(head):
            device, _, signal = ch.topic[len(head):].partition("/")
            value = json.loads(m.data).get("value")
            topic = f"/cell/signals/{device}/{signal.replace('.', '/')}"
            if isinstance(value, bool) or isinstance(value, (int, float)):
                expected[(topic, m.log_time, float(value))] += 1
            elif isinstance(value, list) and 0 < len(value) <= 16 and all(
                    isinstance(x, (int, float)) and not isinstance(x, bool) for x in value):
                for i, x in enumerate(value):  # a short list of numbers: one channel an element
                    expected[(f"{topic}/{i}", m.log_time, float(x))] += 1
        elif ch.topic.startswith("/cell/signals/"):
            got[(ch.topic, m.log_time, DoubleValue.FromString(m.data).value)] += 1
    assert got == expected
    topics = {t for t, _, _ in got}
    assert {"/cell/signals/plc/hard-brush/speed_rpm", "/cell/signals/robot/joints/5",
            "/cell/signals/plc/storage/1/occupied"} <= topics


def test_a_signal_that_changes_type_gets_a_channel_per_shape(contents: dict[str, Any]) -> None:
    summary = contents["summary"]
    chans = [c for c in summary.channels.values() if c.topic == SHAPE_KEY]
    value_types = sorted(json.loads(summary.schemas[c.schema_id].data)["properties"]["value"]["type"] for c in chans)
    assert value_types == ["number", "string"]  # the null went with the string, whose schema allows it
    values = [json.loads(m.data)["value"] for _s, ch, m in contents["messages"] if ch.topic == SHAPE_KEY]
    assert values == [1.5, "two", None]


def test_replay_reads_only_the_cell_channels(recording: Path, contents: dict[str, Any]) -> None:
    rec = Recording(recording)
    assert rec.topics and all(t.startswith(PREFIX + "/") for t in rec.topics)
    assert not any(t.startswith("/cell/") for t in rec.topics)
    n = sum(1 for _ in rec.messages())
    raw = sum(1 for _s, ch, _m in contents["messages"] if ch.topic.startswith(PREFIX + "/")
              and "/mes/orders/" not in ch.topic and "/cmd/" not in ch.topic)
    assert n == raw


# ---------------------------------------------------------------------- the converter on its own
def test_flatten_inlines_refs_and_marks_optional_fields() -> None:
    flat = flat_schema(OrderStatus)
    assert flat["properties"]["shoes"]["items"]["properties"]["storage"] == {"type": "integer", "nullable": True}
    assert flat["properties"]["reason"] == {"type": "string", "nullable": True}
    assert flat_schema(Event)["properties"]["severity"]["type"] == "string"
    with pytest.raises(FlatSchemaError, match="value"):
        flat_schema(IoSignal)
    with pytest.raises(FlatSchemaError, match="x"):
        flatten({"type": "object", "properties": {"x": {"anyOf": [{"type": "string"}, {"type": "integer"}]}}})


def test_inferred_schemas_fit_their_value() -> None:
    for value in (1, 2.5, True, "s", None, [1, 2], ["a"], [], {"a": 1, "b": {"c": "d"}}, [{"x": 1.0}]):
        s = {"type": "object", "properties": {"value": infer_schema(value)}}
        assert viewer_violations(s) == [], value
        assert conforms(s["properties"]["value"], value)
        jsonschema.validate({"value": value}, _with_nulls(s))
    assert not conforms(infer_schema(1.0), "one") and not conforms(infer_schema("a"), 1)
    with pytest.raises(FlatSchemaError):
        infer_schema([[1, 2]])
