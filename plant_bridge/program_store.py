"""Optimised programs kept in the state folder, so planned work survives a restart.

One file a program, `<state>/programs/<key>.msgpack`, where `key` is
`twin.optimiser.program.program_cache_key` (everything the program depends on: shoe,
plan, mesh content, the calibration of the tools it works with, the code version). The
file holds the whole `ShoeProgram` (its paths with their joints and figures, its RAPID
modules, its report) and the `calibration_digest` of the cell it was checked in, so a
caller can tell whether the obstacles it did not work with have moved since.

Files are written atomically (a temporary file in the same folder, fsync, rename): a
crash leaves either the old file or the new one. A file that cannot be read (cut short,
another format) is no program: the caller optimises again and the file is replaced.
The format is msgpack (msgspec), arrays as raw bytes with their dtype and shape; nothing
in it is executed on loading.
"""

from __future__ import annotations

import dataclasses
import logging
import os
import re
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import msgspec
import numpy as np

from twin.optimiser import PathResult, ShoeProgram

__all__ = ["FORMAT", "StoredProgram", "ProgramStore", "encode_program", "decode_program", "modules_only"]

log = logging.getLogger(__name__)

FORMAT = 1  # bump when the layout of a file changes: older files are then no program
_KEY = re.compile(r"^[0-9a-f]{16,128}$")
_ARRAY = "__ndarray__"


@dataclass(frozen=True)
class StoredProgram:
    key: str
    program: ShoeProgram
    calibration: str  # `calibration_digest` of the cell the program was verified in
    made_unix: float


def modules_only(program: ShoeProgram) -> ShoeProgram:
    """The program without its paths and report (what the service keeps in memory: the modules, some 10 kB a path)."""
    return ShoeProgram(program.model, program.size_eu, program.side, program.method, program.shoe_key, {},
                       dict(program.modules), {}, dict(program.durations_s), dict(program.names))


class _Modules(msgspec.Struct):
    model: str
    size_eu: float
    side: str
    method: str
    shoe_key: str
    modules: dict[str, str]
    durations_s: dict[str, float] = {}
    names: list[tuple[int, str, str]] = []


class _ModulesFile(msgspec.Struct):
    format: int
    key: str
    calibration: str
    made_unix: float
    program: _Modules


def _plain(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        a = np.ascontiguousarray(value)
        return {_ARRAY: [a.dtype.str, list(a.shape), a.tobytes()]}
    if isinstance(value, np.generic):
        return value.item()
    return value


def _enc_hook(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    raise NotImplementedError(f"cannot store {type(value).__name__}")


def _array(value: Any) -> Any:
    if isinstance(value, dict) and _ARRAY in value:
        dtype, shape, data = value[_ARRAY]
        return np.frombuffer(data, dtype=np.dtype(dtype)).reshape(shape).copy()
    return value


_encoder = msgspec.msgpack.Encoder(enc_hook=_enc_hook)


def encode_program(program: ShoeProgram, key: str = "", calibration: str = "", made_unix: float = 0.0) -> bytes:
    paths = [{f.name: _plain(getattr(r, f.name)) for f in dataclasses.fields(PathResult)}
             for r in program.paths.values()]
    doc = {
        "format": FORMAT, "key": key, "calibration": calibration, "made_unix": made_unix,
        "program": {"model": program.model, "size_eu": float(program.size_eu), "side": program.side,
                    "method": program.method, "shoe_key": program.shoe_key, "paths": paths,
                    "modules": dict(program.modules), "report": program.report,
                    "durations_s": dict(program.durations_s),
                    "names": [[i, path, name] for (i, path), name in program.names.items()]},
    }
    return _encoder.encode(doc)


def decode_program(data: bytes, modules: bool = False) -> StoredProgram:
    """The stored program of `encode_program`'s bytes; ValueError when they are not one.

    `modules`: only the modules (`modules_only`); the paths' arrays and the report are skipped unread.
    """
    try:
        if modules:
            head = msgspec.msgpack.decode(data, type=_ModulesFile)
            if head.format != FORMAT:
                raise ValueError(f"not a program file of format {FORMAT}")
            m = head.program
            program = ShoeProgram(m.model, float(m.size_eu), m.side, m.method, m.shoe_key, {}, m.modules, {},
                                  m.durations_s, {(int(i), str(path)): str(name) for i, path, name in m.names})
            return StoredProgram(head.key, program, head.calibration, head.made_unix)
        doc = msgspec.msgpack.decode(data)
        if not isinstance(doc, dict) or doc.get("format") != FORMAT:
            raise ValueError(f"not a program file of format {FORMAT}")
        p = doc["program"]
        paths: dict[tuple[int, str], PathResult] = {}
        for entry in p["paths"]:
            r = PathResult(**{k: _array(v) for k, v in entry.items()})
            paths[(r.step_index, r.path)] = r
        program = ShoeProgram(p["model"], float(p["size_eu"]), p["side"], p["method"], p["shoe_key"], paths,
                              dict(p["modules"]), p["report"], dict(p.get("durations_s") or {}),
                              {(int(i), str(path)): str(name) for i, path, name in p.get("names") or []})
        return StoredProgram(str(doc["key"]), program, str(doc["calibration"]), float(doc["made_unix"]))
    except (msgspec.DecodeError, msgspec.ValidationError, KeyError, TypeError, ValueError) as e:
        raise ValueError(f"not a stored program: {e}") from None


class ProgramStore:
    """`<folder>/<key>.msgpack`, one a program; `get` and `put` are safe from several processes."""

    SUFFIX = ".msgpack"

    def __init__(self, folder: str | Path) -> None:
        self.folder = Path(folder)

    def path(self, key: str) -> Path:
        if not _KEY.match(key):
            raise ValueError(f"a program key is 16 to 128 lowercase hex digits, not {key!r}")
        return self.folder / f"{key}{self.SUFFIX}"

    def get(self, key: str, modules: bool = False) -> StoredProgram | None:
        """The program stored under `key`, else None (also for a file that cannot be read).

        `modules`: the program's modules only (`modules_only`), read without its paths and report.
        """
        path = self.path(key)
        try:
            data = path.read_bytes()
        except FileNotFoundError:
            return None
        except OSError as e:
            log.warning("program store: %s: %s", path, e)
            return None
        try:
            stored = decode_program(data, modules)
        except ValueError as e:
            log.warning("program store: %s: %s; the program is made again", path, e)
            return None
        if stored.key != key:
            log.warning("program store: %s holds the program of %s", path, stored.key)
            return None
        return stored

    def put(self, key: str, program: ShoeProgram, calibration: str) -> Path:
        """Store `program` under `key`, atomically; returns the file."""
        path = self.path(key)
        self.folder.mkdir(parents=True, exist_ok=True)
        data = encode_program(program, key, calibration, time.time())
        fd, tmp = tempfile.mkstemp(prefix=f".{key[:16]}.", suffix=".tmp", dir=self.folder)
        try:
            os.fchmod(fd, 0o644)  # as a plain file (mkstemp makes it 0600)
            with os.fdopen(fd, "wb") as f:
                f.write(data)
                f.flush()
                os.fsync(f.fileno())
            os.replace(tmp, path)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
        try:
            dfd = os.open(self.folder, os.O_RDONLY)
            try:
                os.fsync(dfd)
            finally:
                os.close(dfd)
        except OSError:
            pass
        return path

    def keys(self) -> list[str]:
        if not self.folder.is_dir():
            return []
        return sorted(p.name[: -len(self.SUFFIX)] for p in self.folder.glob(f"*{self.SUFFIX}")
                      if _KEY.match(p.name[: -len(self.SUFFIX)]))
