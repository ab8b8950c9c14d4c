"""Reading numbers out of the TOML tables of `config/`: one place for the checks and their messages."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from twin.errors import ConfigError

__all__ = ["float_list"]


def float_list(d: Mapping[str, Any], key: str, where: str, n: int = 3) -> tuple[float, ...]:
    """`d[key]` as `n` floats, else a ConfigError naming the table (`where`), the key and what is wrong."""
    try:
        v = tuple(float(x) for x in d[key])
    except KeyError:
        raise ConfigError(where, f"missing {key!r}") from None
    except (TypeError, ValueError):
        raise ConfigError(where, f"{key!r} must be a list of {n} numbers") from None
    if len(v) != n:
        raise ConfigError(where, f"{key!r} must have {n} numbers, has {len(v)}")
    return v
