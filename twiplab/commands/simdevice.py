"""``twiplab simdevice EXPERIMENT.yaml``: a simulated STM32 on a pty, a TCP port or a CAN bus."""

from __future__ import annotations

import argparse
import os
import signal
import socket
import sys
from typing import Any

from twiplab.commands import add_set_option
from twiplab.config import load_experiment
from twiplab.device.server import SocketTransport, can_server, open_pty, serial_server
from twiplab.errors import TwiplabError
from twiplab.transport import CanTransport


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser("simdevice", help="serve a simulated STM32 (firmware behaviour around the plant)")
    p.add_argument("experiment", help="experiment YAML file (plant, device, faults)")
    where = p.add_mutually_exclusive_group()
    where.add_argument("--pty", action="store_true", help="serve on a new pty and print its path (default)")
    where.add_argument("--tcp", type=int, metavar="PORT", help="serve on 127.0.0.1:PORT (0: any free port)")
    where.add_argument(
        "--can", metavar="INTERFACE:CHANNEL", help="serve on a python-can bus, e.g. socketcan:vcan0"
    )
    p.add_argument(
        "--hil",
        action="store_true",
        help="serve only the plant to a firmware in the loop (HIL link on --tcp PORT, default: a free port)",
    )
    p.add_argument("--clock", choices=["lockstep", "realtime"], help="override device.clock")
    p.add_argument("--bind", default="127.0.0.1", help="address for --tcp (default 127.0.0.1)")
    p.add_argument("--duration", type=float, help="stop after this many seconds of wall time")
    add_set_option(p)
    return p


class _Stop(Exception):
    pass


def run(args: argparse.Namespace) -> int:
    exp = load_experiment(args.experiment, args.overrides)
    clock = args.clock or exp.device.clock

    def on_signal(signum: int, frame: Any) -> None:
        raise _Stop()

    signal.signal(signal.SIGTERM, on_signal)
    try:
        if args.hil:
            from twiplab.device.hil import serve_hil

            listener = socket.create_server((args.bind, args.tcp or 0))
            port = listener.getsockname()[1]
            print(f"simdevice: HIL plant on socket://{args.bind}:{port}", flush=True)
            conn, peer = listener.accept()
            listener.close()
            serve_hil(exp, conn, f"hil {peer[0]}:{peer[1]}")
            return 0
        if args.can:
            interface, _, channel = args.can.partition(":")
            if not channel:
                raise TwiplabError(f"--can {args.can}: expected INTERFACE:CHANNEL, e.g. socketcan:vcan0")
            server = can_server(exp, CanTransport(interface, channel, exp.transport.can.bitrate), clock)
            print(f"simdevice: serving on CAN {interface}:{channel} ({clock})", flush=True)
            server.run(args.duration)
        elif args.tcp is not None:
            listener = socket.create_server((args.bind, args.tcp))
            port = listener.getsockname()[1]
            print(f"simdevice: serving on socket://{args.bind}:{port} ({clock})", flush=True)
            conn, peer = listener.accept()
            server = serial_server(exp, SocketTransport(conn, f"tcp {peer[0]}:{peer[1]}"), clock)
            server.run(args.duration)
        else:
            transport, path, slave = open_pty()
            print(f"simdevice: serving on {path} ({clock})", flush=True)
            server = serial_server(exp, transport, clock)
            try:
                server.run(args.duration)
            finally:
                os.close(slave)
    except (_Stop, KeyboardInterrupt):
        return 0
    except OSError as exc:
        raise TwiplabError(f"simdevice: {exc}") from None
    if server.error is not None:
        print(f"simdevice: {server.error}", file=sys.stderr)
    return 0
