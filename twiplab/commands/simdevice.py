"""``twiplab simdevice EXPERIMENT.yaml``: a simulated STM32 on a pty, a TCP port or a CAN bus."""

from __future__ import annotations

import argparse
import math
import os
import signal
import socket
import sys
from typing import Any

from twiplab.commands import add_set_option
from twiplab.config import load_experiment
from twiplab.device.server import DeviceServer, can_server, serial_server
from twiplab.errors import TwiplabError
from twiplab.transport import CanTransport, SocketTransport, open_pty

# the signals that end a served board cleanly (its transport closed, exit 0)
_STOP_SIGNALS = ("SIGTERM", "SIGHUP", "SIGQUIT", "SIGUSR1", "SIGUSR2")


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser("simdevice", help="serve a simulated STM32 (firmware behaviour around the plant)")
    p.add_argument("experiment", help="experiment YAML file (plant, device, device.sim)")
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
    p.add_argument("--clock", choices=["lockstep", "realtime"], help="override device.sim.clock")
    p.add_argument("--bind", default="127.0.0.1", help="address for --tcp (default 127.0.0.1)")
    p.add_argument("--duration", type=float, help="stop after this many seconds of wall time")
    add_set_option(p)
    return p


class _Stop(Exception):
    pass


def _check_args(args: argparse.Namespace) -> None:
    if args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0):
        raise TwiplabError(f"--duration {args.duration}: must be a finite number of seconds > 0")
    if args.tcp is not None and not 0 <= args.tcp <= 65535:
        raise TwiplabError(f"--tcp {args.tcp}: a TCP port is 0..65535 (0: any free port)")
    if args.can:
        _interface, _, channel = args.can.partition(":")
        if not channel:
            raise TwiplabError(f"--can {args.can}: expected INTERFACE:CHANNEL, e.g. socketcan:vcan0")


def run(args: argparse.Namespace) -> int:
    _check_args(args)
    exp = load_experiment(args.experiment, args.overrides)
    clock = args.clock or exp.device.sim.clock

    def on_signal(signum: int, frame: Any) -> None:
        raise _Stop()

    for name in _STOP_SIGNALS:
        signal.signal(getattr(signal, name), on_signal)
    server: DeviceServer | None = None
    slave: int | None = None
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
            server = can_server(exp, CanTransport(interface, channel, exp.transport.can.bitrate), clock)
            print(f"simdevice: serving on CAN {interface}:{channel} ({clock})", flush=True)
        elif args.tcp is not None:
            with socket.create_server((args.bind, args.tcp)) as listener:
                port = listener.getsockname()[1]
                print(f"simdevice: serving on socket://{args.bind}:{port} ({clock})", flush=True)
                conn, peer = listener.accept()
            server = serial_server(exp, SocketTransport(conn, f"tcp {peer[0]}:{peer[1]}"), clock)
        else:
            transport, path, slave = open_pty()
            print(f"simdevice: serving on {path} ({clock})", flush=True)
            server = serial_server(exp, transport, clock)
        server.run(args.duration)
    except (_Stop, KeyboardInterrupt):
        pass
    except OSError as exc:
        raise TwiplabError(f"simdevice: {exc.strerror or exc}") from None
    finally:
        for name in _STOP_SIGNALS:  # a second signal must not interrupt the shutdown
            signal.signal(getattr(signal, name), signal.SIG_IGN)
        if server is not None:
            server.link.close()  # a python-can bus is shut down properly
        if slave is not None:
            os.close(slave)
    if server is not None and server.error is not None:
        print(f"simdevice: {server.error}", file=sys.stderr)
    return 0
