"""The operators' view of the cell: the live web page, operator commands, Foxglove scenes.

- `OperatorView`: what `finishing-cell up` starts (the `cell` command device, and with
  `--ui PORT` the web page on the service's loop).
- `ViewHub`, `UiServer`: the page's data and its HTTP/WebSocket server (also used by replay).
- `CellScene`: the cell as a 3D scene (page and Foxglove); `plant_bridge.ui.foxglove` its 3D
  channels in Foxglove's schemas, `foxglove_channels` every channel derived for Foxglove (3D, log,
  signals), `foxglove_live` the live server of `up --foxglove PORT`.
"""

from plant_bridge.ui.alarms import Alarm, AlarmLog, UnknownAlarm
from plant_bridge.ui.feeds import BusFeed, Feed, ServiceFeed
from plant_bridge.ui.hub import HubOptions, ViewHub
from plant_bridge.ui.operator import OPERATOR_COMMANDS, OPERATOR_DEVICE, CellOperator
from plant_bridge.ui.scene import CellScene
from plant_bridge.ui.server import UiServer
from plant_bridge.ui.view import OperatorView

__all__ = [
    "Alarm",
    "AlarmLog",
    "UnknownAlarm",
    "BusFeed",
    "Feed",
    "ServiceFeed",
    "HubOptions",
    "ViewHub",
    "CellOperator",
    "OPERATOR_COMMANDS",
    "OPERATOR_DEVICE",
    "CellScene",
    "UiServer",
    "OperatorView",
]
