"""`finishing-cell up`: run the cell service (CONTRACT.md section 5)."""

from __future__ import annotations

import argparse
import asyncio
import faulthandler
import logging
import signal
from pathlib import Path
from typing import TYPE_CHECKING

from plant_bridge.commands._common import add_config_arg, fail
from twin.errors import TwinError

if TYPE_CHECKING:
    from plant_bridge.service import ServiceOptions

__all__ = ["register"]

SHUTDOWN_DUMP_S = 15.0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("up", help="run the cell service (simulated plant by default)")
    mode = p.add_mutually_exclusive_group()
    mode.add_argument("--sim", dest="mode", action="store_const", const="sim", help="simulated plant (default)")
    mode.add_argument("--live", dest="mode", action="store_const", const="live", help="real plant endpoints")
    p.set_defaults(mode="sim")
    add_config_arg(p)
    p.add_argument("--state", type=Path, default=Path("cell-state"), metavar="DIR", help="durable state folder")
    p.add_argument("--time-scale", type=float, default=1.0, metavar="X", help="simulation clock speed-up")
    p.add_argument("--record", type=Path, default=None, metavar="FILE.mcap", help="record P/** to MCAP")
    p.add_argument("--ui", type=int, default=8080, metavar="PORT", help="operators' web page port (0: none)")
    p.add_argument("--ui-control", action="store_true",
                   help="let the page act on the cell (Hold/Unhold, acknowledge alarms); read-only without it")
    p.add_argument("--duration", type=float, default=None, metavar="S", help="stop after S wall seconds")
    p.add_argument("--listen", action="append", default=None, metavar="ENDPOINT",
                   help="Zenoh endpoint to listen on (default from config: tcp/127.0.0.1:7447)")
    p.add_argument("--connect", action="append", default=None, metavar="ENDPOINT", help="Zenoh endpoint to connect to")
    p.add_argument("--opcua-port", type=int, default=4840, metavar="PORT",
                   help="the cell's own OPC UA server for the plant's SCADA (0: none)")
    p.add_argument("--foxglove", type=int, default=0, metavar="PORT",
                   help="serve the live cell to Foxglove over its WebSocket protocol on PORT (default 0: none)")
    p.add_argument("--log-level", default="INFO")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from plant_bridge.service import ServiceOptions  # imports pybullet: only when the service runs

    logging.basicConfig(level=getattr(logging, str(args.log_level).upper(), logging.INFO),
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    if not args.time_scale > 0:
        return fail(f"--time-scale must be positive, got {args.time_scale}")
    if not 0 <= args.opcua_port <= 65535:
        return fail(f"--opcua-port must be 0 to 65535, got {args.opcua_port}")
    if not 0 <= args.foxglove <= 65535:
        return fail(f"--foxglove must be a port, 0 to 65535, got {args.foxglove}")
    if args.duration is not None and not args.duration > 0:
        return fail(f"--duration must be positive, got {args.duration}")
    opts = ServiceOptions(
        mode=args.mode, config_dir=args.config, state_dir=args.state, time_scale=args.time_scale,
        record=args.record, ui_port=args.ui or None, ui_control=args.ui_control, duration_s=args.duration,
        listen=tuple(args.listen) if args.listen else None, connect=tuple(args.connect) if args.connect else None,
        opcua_port=args.opcua_port or None,
        foxglove_port=args.foxglove or None,
    )
    try:
        return asyncio.run(_serve(opts))
    except TwinError as e:
        return fail(str(e))


async def _serve(opts: ServiceOptions) -> int:
    from plant_bridge.service import CellService

    service = CellService(opts)
    loop = asyncio.get_running_loop()
    # Not loop.add_signal_handler: it learns of a signal through the loop's self-pipe, which a burst of
    # samples handed over with call_soon_threadsafe can fill, and then the signal is lost. A plain
    # handler runs in the main thread whatever the pipe holds; call_soon_threadsafe queues the stop
    # even when its wake-up byte cannot be written.
    def on_signal(*_: object) -> None:
        # a shutdown that does not finish in 15 s leaves every thread's stack in the log (then goes on waiting)
        faulthandler.dump_traceback_later(SHUTDOWN_DUMP_S, exit=False)
        loop.call_soon_threadsafe(service.stop)

    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, on_signal)
    try:
        await service.run()
    finally:
        faulthandler.cancel_dump_traceback_later()
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, signal.SIG_DFL)
    return 0
