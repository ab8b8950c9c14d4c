"""The simulated devices' retentive command journal, and their count of what they physically did.

A real robot controller or PLC that must not act twice on one command keeps, in retentive
memory, the ids of the commands it executed and their results. The simulated devices do the
same, in `<state>/sim-journal.db` (SQLite, one commit a change), so the journal survives a
crash of the cell service *and* of the simulated plant:

- `commands` (device, cmd_id): `running` from the moment a command starts, with the progress
  the device reports while it runs (the last path point reached), then `done` or `failed`
  with the result line. A repeated id is answered from here (`finished`), never run again; a
  `running` entry left by a plant that died is resumed from its progress.
- `physical`: what the devices did to shoes, counted by the devices themselves (ml of cream
  dosed, a pass of a path completed, a shoe put on the line or into a storage). Tests read
  it as the oracle for "every dose once, every pass once".

Without a state folder the journal lives in memory (one process, as before).
"""

from __future__ import annotations

import json
import sqlite3
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

__all__ = ["CommandJournal", "JournalEntry", "JOURNAL_FILE"]

JOURNAL_FILE = "sim-journal.db"

_SCHEMA = """
CREATE TABLE IF NOT EXISTS commands (
    device TEXT NOT NULL, cmd_id TEXT NOT NULL, verb TEXT NOT NULL, args TEXT NOT NULL,
    state TEXT NOT NULL, result TEXT, progress TEXT, started REAL NOT NULL, finished REAL,
    PRIMARY KEY (device, cmd_id));
CREATE TABLE IF NOT EXISTS physical (
    seq INTEGER PRIMARY KEY AUTOINCREMENT, device TEXT NOT NULL, kind TEXT NOT NULL, shoe_id TEXT,
    cmd_id TEXT, detail TEXT, amount REAL, t REAL NOT NULL);
"""


@dataclass(frozen=True)
class JournalEntry:
    device: str
    cmd_id: str
    verb: str
    args: dict[str, Any]
    state: str  # "running" | "done" | "failed"
    result: Any  # the applied dict (done) or the reason (failed)
    progress: dict[str, Any] | None


class CommandJournal:
    """`with CommandJournal(path) as j: ...`; `path=None` keeps it in memory."""

    def __init__(self, path: Path | None = None) -> None:
        self.path = Path(path) if path is not None else None
        if self.path is not None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
        self._db = sqlite3.connect(str(self.path) if self.path is not None else ":memory:", check_same_thread=False,
                                   isolation_level=None)
        self._lock = threading.Lock()
        with self._lock:
            if self.path is not None:
                self._db.execute("PRAGMA journal_mode=WAL")
                self._db.execute("PRAGMA synchronous=NORMAL")
            self._db.executescript(_SCHEMA)

    def __enter__(self) -> CommandJournal:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        with self._lock:
            self._db.close()

    # ------------------------------------------------------------------ commands
    def lookup(self, device: str, cmd_id: str) -> JournalEntry | None:
        with self._lock:
            row = self._db.execute("SELECT verb, args, state, result, progress FROM commands WHERE device=? AND "
                                   "cmd_id=?", (device, cmd_id)).fetchone()
        if row is None:
            return None
        verb, args, state, result, progress = row
        return JournalEntry(device, cmd_id, verb, json.loads(args), state,
                            json.loads(result) if result is not None else None,
                            json.loads(progress) if progress is not None else None)

    def finished(self, device: str, cmd_id: str) -> JournalEntry | None:
        """The entry of a command carried out (done or failed), else None (unknown, or left running)."""
        entry = self.lookup(device, cmd_id)
        return entry if entry is not None and entry.state in ("done", "failed") else None

    def begin(self, device: str, cmd_id: str, verb: str, args: dict[str, Any]) -> None:
        """The command starts (or starts again after the plant died: the progress is kept)."""
        with self._lock:
            self._db.execute(
                "INSERT INTO commands (device, cmd_id, verb, args, state, started) VALUES (?, ?, ?, ?, 'running', ?) "
                "ON CONFLICT (device, cmd_id) DO UPDATE SET state='running'",
                (device, cmd_id, verb, json.dumps(args, default=str), time.time()))

    def progress(self, device: str, cmd_id: str, progress: dict[str, Any]) -> None:
        with self._lock:
            self._db.execute("UPDATE commands SET progress=? WHERE device=? AND cmd_id=?",
                             (json.dumps(progress), device, cmd_id))

    def finish(self, device: str, cmd_id: str, ok: bool, result: Any) -> None:
        with self._lock:
            self._db.execute("UPDATE commands SET state=?, result=?, finished=? WHERE device=? AND cmd_id=?",
                             ("done" if ok else "failed", json.dumps(result, default=str), time.time(), device,
                              cmd_id))

    # ------------------------------------------------------------------ what was physically done
    def record(self, device: str, kind: str, shoe_id: str | None, cmd_id: str | None, detail: str | None = None,
               amount: float | None = None) -> None:
        with self._lock:
            self._db.execute("INSERT INTO physical (device, kind, shoe_id, cmd_id, detail, amount, t) "
                             "VALUES (?, ?, ?, ?, ?, ?, ?)", (device, kind, shoe_id, cmd_id, detail, amount,
                                                              time.time()))

    def recorded(self, kind: str, cmd_id: str | None = None) -> list[dict[str, Any]]:
        sql = "SELECT device, kind, shoe_id, cmd_id, detail, amount FROM physical WHERE kind=?"
        params: tuple[Any, ...] = (kind,)
        if cmd_id is not None:
            sql += " AND cmd_id=?"
            params += (cmd_id,)
        with self._lock:
            rows = self._db.execute(sql + " ORDER BY seq", params).fetchall()
        return [dict(zip(("device", "kind", "shoe_id", "cmd_id", "detail", "amount"), r, strict=True)) for r in rows]
