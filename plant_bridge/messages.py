"""The typed messages of CONTRACT.md, their JSON encoding and their JSON schemas.

Every message on the wire is JSON (UTF-8) with Zenoh encoding `application/json`.
Decode at the edge with `decode_order`; inside the service, pass these structs, never loose dicts.
"""

from __future__ import annotations

import math
from typing import Any, Literal

import msgspec

__all__ = [
    "ShoeSpec",
    "Order",
    "ShoeStatus",
    "OrderStatus",
    "Event",
    "IoSignal",
    "Command",
    "OrderError",
    "decode_order",
    "encode",
    "decode_json",
    "schema_of",
    "ORDER_STATES",
    "TERMINAL_STATES",
    "UPPERS",
]

ORDER_STATES = ("accepted", "rejected", "planned", "in_progress", "done", "failed", "cancelled")
TERMINAL_STATES = frozenset({"rejected", "done", "failed", "cancelled"})
UPPERS = ("leather", "suede", "fabric")
Severity = Literal["info", "warning", "alarm"]

_encoder = msgspec.json.Encoder()


class ShoeSpec(msgspec.Struct, frozen=True, forbid_unknown_fields=False):
    model: str
    size_eu: float
    upper: str
    colour: str | None = None


class Order(msgspec.Struct, frozen=True, forbid_unknown_fields=False):
    """An MES order (CONTRACT.md section 2)."""

    order_id: str
    shoe: ShoeSpec
    pair: bool = True
    plan: str | None = None
    plan_text: str | None = None
    mesh: str | None = None
    priority: int = 0
    due: float | None = None  # when the order is promised [unix s] (README "Due dates"); None: no promise

    def shoe_ids(self) -> list[str]:
        return [f"{self.order_id}-R", f"{self.order_id}-L"] if self.pair else [f"{self.order_id}-R"]


class ShoeStatus(msgspec.Struct, frozen=True):
    shoe_id: str
    step: str | None = None  # the plan step the shoe is at, or "waiting", "finished"
    storage: int | None = None
    side: str = "right"
    location: str | None = None  # "line", "gripper", "storage:<n>", "tool:<name>", "transfer"


class OrderStatus(msgspec.Struct, frozen=True):
    """The order's latest status on `P/orders/<id>/status` (CONTRACT.md section 2)."""

    order_id: str
    state: str
    reason: str | None = None
    shoes: list[ShoeStatus] = []
    ts: float = 0.0
    plan: str | None = None
    plan_hash: str | None = None
    priority: int = 0
    due: float | None = None  # the order's promise [unix s], as given
    predicted_finish: float | None = None  # when the cell's schedule has it done [unix s] (null: not planned yet)


class Event(msgspec.Struct, frozen=True):
    severity: Severity
    source: str
    message: str
    ts: float
    code: str | None = None
    order_id: str | None = None


class IoSignal(msgspec.Struct, frozen=True):
    """The live value of one I/O signal on `P/io/<device>/<signal>`."""

    value: Any
    ts: float


class Command(msgspec.Struct, frozen=True, forbid_unknown_fields=False):
    """A command to a device on `P/cmd/<device>/<command>`: an id and the command's arguments."""

    cmd_id: str
    args: dict[str, Any] = {}
    ts: float = 0.0


class OrderError(ValueError):
    """An order payload that breaks CONTRACT.md section 2, with the reason a person can act on."""


def encode(msg: Any) -> bytes:
    return _encoder.encode(msg)


def decode_json(payload: bytes) -> Any:
    return msgspec.json.decode(payload)


def decode_order(payload: bytes) -> Order:
    """Decode and check an order's shape and ranges (not yet against the cell's models or plans)."""
    try:
        order = msgspec.json.decode(payload, type=Order)
    except msgspec.ValidationError as e:
        raise OrderError(f"invalid order: {e}") from None
    except msgspec.DecodeError as e:
        raise OrderError(f"order is not valid JSON: {e}") from None
    size = order.shoe.size_eu
    if not math.isfinite(size) or not 35 <= size <= 48 or abs(size * 2 - round(size * 2)) > 1e-9:
        raise OrderError(f"shoe.size_eu must be 35 to 48 in half sizes, got {size}")
    if order.shoe.upper not in UPPERS:
        raise OrderError(f"shoe.upper must be one of {', '.join(UPPERS)}, got {order.shoe.upper!r}")
    if (order.plan is None) == (order.plan_text is None):
        raise OrderError("exactly one of `plan` (a library plan name) or `plan_text` must be given")
    if order.plan is not None and not order.plan.strip():
        raise OrderError("`plan` must name a plan of the cell's library")
    if order.due is not None and (isinstance(order.due, bool) or not math.isfinite(order.due) or order.due <= 0):
        raise OrderError(f"`due` must be the promised finish in unix seconds, got {order.due!r}")
    return order


def schema_of(kind: type) -> dict[str, Any]:
    """The JSON schema of a message type (for recordings and documentation)."""
    return msgspec.json.schema(kind)
