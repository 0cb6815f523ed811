"""The log options the run verbs share: ``--start-time``, ``--live [--live-port N]``."""

from __future__ import annotations

import argparse
from dataclasses import dataclass

from tools.errors import UsageError
from tools.logtools.timebase import DEFAULT_START, parse_start_time

DEFAULT_LIVE_PORT = 8765  # Foxglove's default WebSocket port


@dataclass(frozen=True)
class LogOptions:
    start_time_ns: int
    live: bool
    live_port: int


def add_log_arguments(p: argparse.ArgumentParser, *, start_time: bool = True) -> None:
    """Add the log options to a run verb's parser."""
    g = p.add_argument_group("log and live view")
    if start_time:
        g.add_argument("--start-time", default=DEFAULT_START, metavar="TIME",
                       help=f"log time of sim time 0: now, epoch ns or RFC 3339 "
                            f"(default {DEFAULT_START}: same seed, same log)")
    g.add_argument("--live", action="store_true",
                   help="also serve the channels on a Foxglove WebSocket server (127.0.0.1)")
    g.add_argument("--live-port", type=int, default=DEFAULT_LIVE_PORT, metavar="N",
                   help=f"port of the live server (default {DEFAULT_LIVE_PORT})")


def log_options(args: argparse.Namespace) -> LogOptions:
    """The parsed log options (one-line UsageError on a bad value)."""
    port = args.live_port
    if not 0 <= port <= 65535:
        raise UsageError(f"--live-port {port}: expected 0..65535 (0 = any free port)")
    text = getattr(args, "start_time", None)
    start = parse_start_time(text) if text is not None else 0
    return LogOptions(start, bool(args.live), port)
