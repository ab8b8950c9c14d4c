"""The schemas of the `P/**` channels in recordings and on the live Foxglove server: flat JSON Schemas.

Foxglove's JSON-schema parser (Foxglove, the last open-source Foxglove Studio, Lichtblick) reads a
schema as a message definition: the root is `"type": "object"` with `properties`, every property
has exactly one `type` (`boolean`, `string`, `number`, `integer`, `object` with its own
`properties`, `array` whose `items` has one of those types, not `array`), and it does not follow
`$ref`, `anyOf` or type lists. msgspec's schemas (`plant_bridge.messages.schema_of`) are rooted in
`$ref`, write an optional field as `anyOf: [T, null]` and an `Any` field as `{}`; `flatten` turns
them into the flat form:

- `$ref` is inlined; `$defs`, `required` and `default` are dropped (a recording keeps whatever
  arrived, valid or not: its schema says each field's type when it is there);
- `T | None` becomes `T` with `"nullable": true` (the OpenAPI keyword; JSON Schema validators and
  the viewer ignore it): the value is `T` or null, and the viewer shows null as it is;
- a `Literal` (an `enum` without a type) gets the type of its values;
- `dict[str, X]` becomes an object with no declared properties (its keys are data, not fields);
- an `Any` field must be given by the caller (`overrides`), else `FlatSchemaError`.

`IoSignal.value` is `Any` on the wire (a device publishes what it has): each `P/io/...` channel's
schema takes the type of the first value recorded on it (`infer_schema`; a null or an empty list
gives a `string` as a placeholder; the value may always be null), named `IoSignal.<type>.<hash>`.
A later value that does not fit (`conforms`) opens a second channel on the same topic with its own
schema, so that every message matches the schema of its channel. A key of no known message type
gets the schema of its first message the same way (`Json.<hash>`). What no flat schema describes
(a list of lists, a message that is not a JSON object) goes to a channel without a schema
(schemaless JSON, which the viewer also loads).
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, Generic, TypeVar

import msgspec

from plant_bridge.keys import Keys
from plant_bridge.messages import Command, Event, Order, OrderStatus, schema_of

__all__ = [
    "ChannelSchema",
    "FlatSchemaError",
    "TWIN_STATE_SCHEMA",
    "flatten",
    "flat_schema",
    "infer_schema",
    "conforms",
    "RawSchemas",
    "RawChannels",
]

_SCALARS = ("boolean", "string", "number", "integer")
_KEEP = ("title", "description", "enum", "minimum", "maximum", "exclusiveMinimum", "exclusiveMaximum",
         "minLength", "maxLength", "pattern", "format", "contentEncoding", "minItems", "maxItems")


class FlatSchemaError(ValueError):
    """A schema (or value) with no flat form: the path of the field and why."""

    def __init__(self, path: str, reason: str) -> None:
        super().__init__(f"{path or '<root>'}: {reason}")
        self.path, self.reason = path, reason


@dataclass(frozen=True)
class ChannelSchema:
    """What a channel declares: schema name, schema encoding and bytes, and its message encoding."""

    name: str
    encoding: str  # "jsonschema" | "protobuf"
    data: bytes
    message_encoding: str  # "json" | "protobuf"

    @classmethod
    def json(cls, name: str, schema: Mapping[str, Any]) -> ChannelSchema:
        return cls(name, "jsonschema", json.dumps(schema, sort_keys=True).encode(), "json")

    @classmethod
    def protobuf(cls, message_class: Any) -> ChannelSchema:
        from mcap_protobuf.schema import build_file_descriptor_set

        return cls(message_class.DESCRIPTOR.full_name, "protobuf",
                   build_file_descriptor_set(message_class).SerializeToString(), "protobuf")


# ---------------------------------------------------------------------- msgspec -> flat
def flatten(schema: Mapping[str, Any], overrides: Mapping[str, Mapping[str, Any]] | None = None) -> dict[str, Any]:
    """The flat form of a JSON Schema (msgspec's); `overrides` gives a field by its dotted path."""
    defs = schema.get("$defs", {})
    over = dict(overrides or {})

    def resolve(node: Mapping[str, Any], path: str) -> Mapping[str, Any]:
        seen = set()
        while "$ref" in node:
            ref = str(node["$ref"])
            if not ref.startswith("#/$defs/") or ref in seen:
                raise FlatSchemaError(path, f"unsupported reference {ref}")
            seen.add(ref)
            node = {**defs[ref[len("#/$defs/"):]], **{k: v for k, v in node.items() if k != "$ref"}}
        return node

    def walk(node: Mapping[str, Any], path: str) -> dict[str, Any]:
        if path in over:
            return dict(over[path])
        node = resolve(node, path)
        nullable = False
        for union in ("anyOf", "oneOf"):
            if union in node:
                alts = [resolve(a, path) for a in node[union]]
                rest = [a for a in alts if a.get("type") != "null"]
                if len(rest) != 1:
                    raise FlatSchemaError(path, f"a union of {len(rest)} types has no flat form")
                nullable = len(rest) < len(alts)
                node = {**{k: v for k, v in node.items() if k != union}, **rest[0]}
        kind = node.get("type")
        if isinstance(kind, list):
            rest = [t for t in kind if t != "null"]
            if len(rest) != 1:
                raise FlatSchemaError(path, f"types {kind} have no flat form")
            nullable = nullable or len(rest) < len(kind)
            kind = rest[0]
        if kind is None and "enum" in node:
            kinds = {_json_type(v) for v in node["enum"] if v is not None}
            if len(kinds) != 1:
                raise FlatSchemaError(path, f"an enum of {sorted(kinds)} has no flat form")
            nullable = nullable or None in node["enum"]
            kind = kinds.pop()
        if kind is None:
            raise FlatSchemaError(path, "an untyped field (Any): give its schema in `overrides`")
        out: dict[str, Any] = {k: node[k] for k in _KEEP if k in node}
        if "enum" in out:
            out["enum"] = [v for v in out["enum"] if v is not None]
        out["type"] = kind
        if kind == "object":
            props = node.get("properties") or {}
            out["properties"] = {k: walk(v, f"{path}.{k}" if path else k) for k, v in props.items()}
        elif kind == "array":
            items = walk(node.get("items") or {}, f"{path}[]")
            if items["type"] == "array":
                raise FlatSchemaError(path, "an array of arrays has no flat form")
            items.pop("nullable", None)
            out["items"] = items
        elif kind not in _SCALARS:
            raise FlatSchemaError(path, f"unsupported type {kind!r}")
        if nullable:
            out["nullable"] = True
        return out

    flat = walk(schema, "")
    if flat["type"] != "object":
        raise FlatSchemaError("", f"the root must be an object, not {flat['type']}")
    flat.pop("nullable", None)
    return flat


def flat_schema(kind: type, overrides: Mapping[str, Mapping[str, Any]] | None = None) -> dict[str, Any]:
    """The flat JSON Schema of a message type of `plant_bridge.messages`."""
    return flatten(schema_of(kind), overrides)


def _json_type(v: Any) -> str:
    if isinstance(v, bool):
        return "boolean"
    if isinstance(v, (int, float)):
        return "number"
    if isinstance(v, str):
        return "string"
    if isinstance(v, dict):
        return "object"
    if isinstance(v, list):
        return "array"
    return "null"


# ---------------------------------------------------------------------- from values
_PLACEHOLDER: dict[str, Any] = {"type": "string", "nullable": True}


def infer_schema(value: Any, path: str = "value") -> dict[str, Any]:
    """The flat schema of one JSON value (numbers as `number`; null: a nullable string)."""
    kind = _json_type(value)
    if kind == "null":
        return dict(_PLACEHOLDER)
    if kind == "object":
        return {"type": "object", "properties": {str(k): infer_schema(v, f"{path}.{k}") for k, v in value.items()}}
    if kind == "array":
        first = next((v for v in value if v is not None), None)
        items = infer_schema(first, f"{path}[]") if first is not None else {"type": "string"}
        if items["type"] == "array":
            raise FlatSchemaError(path, "an array of arrays has no flat form")
        items.pop("nullable", None)
        return {"type": "array", "items": items}
    return {"type": kind}


def conforms(schema: Mapping[str, Any], value: Any) -> bool:
    """Whether `value` fits a flat schema (types, nested properties and items; `nullable`)."""
    if value is None:
        return bool(schema.get("nullable"))
    kind = schema.get("type")
    got = _json_type(value)
    if kind == "integer":
        return got == "number" and float(value).is_integer()
    if kind != got:
        return False
    if kind == "object":
        props = schema.get("properties") or {}
        return all(conforms(props[k], v) for k, v in value.items() if k in props)
    if kind == "array":
        items = schema.get("items") or {}
        return all(v is not None and conforms(items, v) for v in value)
    return True


# ---------------------------------------------------------------------- the twin and the keys
def _nullable(kind: str) -> dict[str, Any]:
    return {"type": kind, "nullable": True}


TWIN_STATE_SCHEMA: dict[str, Any] = {
    "title": "TwinState",
    "description": "P/twin/state (CONTRACT.md section 3); `io`, `orders` and `shoes` are maps keyed by name",
    "type": "object",
    "properties": {
        "ts": {"type": "number"},
        "mode": {"type": "string", "enum": ["sim", "live"]},
        "packml_state": {"type": "string"},
        "robot": {"type": "object", "properties": {
            "joints": {"type": "array", "items": {"type": "number"}},
            "tcp": _nullable("string"), "busy": {"type": "boolean"}, "command": _nullable("string")}},
        "io": {"type": "object", "properties": {d: {"type": "object", "properties": {}}
                                                for d in ("scada", "plc", "robot")}},
        "storages": {"type": "array", "items": {"type": "object", "properties": {
            "index": {"type": "integer"}, "shoe_id": _nullable("string"), "ready_at": _nullable("number"),
            "in_service": {"type": "boolean"}}}},
        "orders": {"type": "object", "properties": {}},
        "shoes": {"type": "object", "properties": {}},
        "version": {"type": "integer"},
    },
}


def _io_schema(value_schema: Mapping[str, Any]) -> dict[str, Any]:
    """A signal's value may always be null (a device with nothing to say: no command, no shoe)."""
    return {"title": "IoSignal", "description": "P/io/<device>/<signal>: the live value of one I/O signal",
            "type": "object", "properties": {"value": {**value_schema, "nullable": True}, "ts": {"type": "number"}}}


def _digest(schema: Mapping[str, Any]) -> str:
    return hashlib.sha1(json.dumps(schema, sort_keys=True).encode()).hexdigest()[:8]


class RawSchemas:
    """The schema of each raw `P/**` message: one per message type, the `io` ones per value shape."""

    def __init__(self, keys: Keys) -> None:
        self.keys = keys
        self._static = {
            "Order": ChannelSchema.json("Order", flat_schema(Order)),
            "OrderStatus": ChannelSchema.json("OrderStatus", flat_schema(OrderStatus)),
            "Event": ChannelSchema.json("Event", flat_schema(Event)),
            "Command": ChannelSchema.json("Command", flat_schema(Command)),
            "TwinState": ChannelSchema.json("TwinState", TWIN_STATE_SCHEMA),
        }

    def kind(self, key: str) -> str | None:
        """The message type of a key under the prefix (None: a key this module has no type for)."""
        rel = self.keys.relative(key)
        if rel.startswith("mes/orders/"):
            return "Order"
        if rel.startswith("orders/") and rel.endswith("/status"):
            return "OrderStatus"
        if rel.startswith("io/"):
            return "IoSignal"
        if rel.startswith("cmd/"):
            return "Command"
        if rel == "events":
            return "Event"
        if rel == "twin/state":
            return "TwinState"
        return None

    def inferred(self, key: str) -> bool:
        """Whether the schema of `key` comes from its messages (`io` values, keys of no known type)."""
        kind = self.kind(key)
        return kind is None or kind == "IoSignal"

    def for_message(self, key: str, message: Any) -> tuple[ChannelSchema | None, dict[str, Any] | None]:
        """(channel schema, its flat JSON Schema) for a decoded message on `key`; (None, None): schemaless."""
        kind = self.kind(key)
        if kind is not None and kind != "IoSignal":
            static = self._static[kind]
            return static, json.loads(static.data)
        if not isinstance(message, dict):
            return None, None
        try:
            if kind == "IoSignal":
                schema = _io_schema(infer_schema(message.get("value")))
                name = f"IoSignal.{schema['properties']['value']['type']}.{_digest(schema)}"
            else:
                schema = {"title": "Json", "description": f"messages on {self.keys.relative(key)}",
                          **infer_schema(message, "")}
                name = f"Json.{_digest(schema)}"
        except FlatSchemaError:
            return None, None
        return ChannelSchema.json(name, schema), schema

H = TypeVar("H")


class RawChannels(Generic[H]):
    """Which channel each raw `P/**` message goes to; `open_channel(topic, schema or None)` makes one.

    One channel a key; an `io` key whose value changes its shape gets one more channel (same topic)
    for each new shape. Used by the recorder (MCAP channel ids) and the live server (SDK channels).
    """

    def __init__(self, keys: Keys, open_channel: Callable[[str, ChannelSchema | None], H]) -> None:
        self.schemas = RawSchemas(keys)
        self.open_channel = open_channel
        self._by_topic: dict[str, list[tuple[dict[str, Any] | None, H]]] = {}
        self._inferred: dict[str, bool] = {}

    def channel(self, key: str, payload: bytes) -> H:
        """The channel of this message (opened on the first message that needs it)."""
        chans = self._by_topic.get(key)
        if chans is None:
            chans = self._by_topic[key] = []
            self._inferred[key] = self.schemas.inferred(key)
        elif not self._inferred[key]:
            return chans[0][1]  # a key of a known message type: one channel, whatever arrives
        try:
            message: Any = msgspec.json.decode(payload)
        except msgspec.DecodeError:
            message = None  # not JSON: recorded as it came
            if chans:
                return chans[0][1]
        is_object = isinstance(message, dict)
        for flat, handle in chans:
            if (flat is not None and is_object and conforms(flat, message)) or (flat is None and not is_object):
                return handle
        schema, flat = self.schemas.for_message(key, message)
        if flat is None:
            for f, handle in chans:
                if f is None:
                    return handle
        handle = self.open_channel(key, schema)
        chans.append((flat, handle))
        return handle
