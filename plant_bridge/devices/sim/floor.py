"""The shop floor's physical truth, shared by the simulated devices (not by the controller).

Which shoe is at the transfer, in which storage, in the gripper; what the robot presses
against which tool. Devices read it to publish their sensors; listeners hear every change.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

__all__ = ["Floor"]


@dataclass
class Floor:
    storage_count: int = 18
    transfer: str | None = None  # the incoming shoe waiting at the transfer
    gripper: str | None = None
    storages: dict[int, str | None] = field(default_factory=dict)
    contact: tuple[str, float] | None = None  # (tool, pressing depth mm) while the robot presses a shoe
    # [s, the clock's elapsed time] when the robot passes the last sample its contact depth stands for: a robot
    # that looks late (a loaded machine) holds the depth past it, the contact's work does not count past it
    contact_until: float | None = None
    finished: list[str] = field(default_factory=list)  # shoes put back on the line
    joints: list[float] | None = None  # where the robot stands (saved when it stops)
    retained: dict = field(default_factory=dict)  # the PLC's retentive data (energy counters)
    listeners: list[Callable[[str], None]] = field(default_factory=list)
    path: Path | None = None  # where the physical truth is kept across a restart of the service

    def __post_init__(self) -> None:
        if not self.storages:
            self.storages = {i: None for i in range(1, self.storage_count + 1)}

    def changed(self, what: str) -> None:
        self.save()
        for fn in list(self.listeners):
            fn(what)

    def save(self) -> None:
        """Keep the physical truth on disk: a crash of the service does not move a shoe."""
        if self.path is None:
            return
        tmp = self.path.with_suffix(".tmp")
        tmp.write_text(json.dumps({"transfer": self.transfer, "gripper": self.gripper, "joints": self.joints,
                                   "storages": {str(k): v for k, v in self.storages.items()},
                                   "finished": self.finished, "retained": self.retained}))
        os.replace(tmp, self.path)

    @classmethod
    def load(cls, path: Path, storage_count: int) -> Floor:
        floor = cls(storage_count=storage_count, path=path)
        if path.exists():
            d = json.loads(path.read_text())
            floor.transfer, floor.gripper, floor.joints = d.get("transfer"), d.get("gripper"), d.get("joints")
            floor.finished = list(d.get("finished", []))
            floor.retained = dict(d.get("retained", {}))
            for k, v in d.get("storages", {}).items():
                if int(k) in floor.storages:
                    floor.storages[int(k)] = v
        return floor
