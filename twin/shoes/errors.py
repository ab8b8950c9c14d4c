"""The root of every shoe-surface error: a surface the cell cannot use, with a reason a person can act on."""

from __future__ import annotations

from twin.errors import TwinError

__all__ = ["ShoeError"]


class ShoeError(TwinError):
    """A shoe surface the cell cannot use, with a reason a person can act on."""
