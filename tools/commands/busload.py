"""`wheelleg busload [--period S] [--bitrate B] [--json]`: worst-case load of every bus.

Exit 0 when every bus is within the 60 % design limit, 1 otherwise (the table says which buses
are over the limit and which a classic CAN bus cannot carry at all).
"""

from __future__ import annotations

import argparse
import math

from hal.busload import DESIGN_LIMIT_PCT, all_bus_loads
from hal.codec import load_protocol
from hal.hal_config import load_hal_config
from tools.errors import UsageError
from tools.output import print_json

NAME = "busload"
HELP = "worst-case CAN bus load per bus (bit stuffing included) at a control period and bit rate"


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser(NAME, help=HELP, description=HELP)
    p.add_argument(
        "--period",
        type=float,
        default=0.003,
        metavar="S",
        help="control period in seconds (default 0.003, the hardware profile)",
    )
    p.add_argument(
        "--bitrate",
        type=int,
        default=None,
        metavar="B",
        help="bit rate in bit/s (default: hal/hal.toml bus.bitrate_bps)",
    )
    p.add_argument("--legs", type=int, default=4, help="number of leg buses (default 4)")
    p.add_argument("--json", action="store_true", help="print one JSON object as the last line")
    return p


def run(args: argparse.Namespace) -> int:
    if not 0 < args.period < math.inf:
        raise UsageError(f"--period must be positive and finite (got {args.period})")
    bitrate = args.bitrate if args.bitrate is not None else load_hal_config().bitrate_bps
    if bitrate <= 0:
        raise UsageError(f"--bitrate must be positive (got {bitrate})")
    if not 1 <= args.legs <= 4:
        raise UsageError(f"--legs must be 1..4 (got {args.legs})")
    loads = all_bus_loads(load_protocol(), args.period, bitrate, args.legs)
    print(f"period {args.period * 1e3:g} ms, {bitrate / 1e6:g} Mbit/s, worst-case bit stuffing")
    shown = set()
    for b in loads:
        key = tuple(f.name for f in b.frames)
        if key in shown:
            continue
        shown.add(key)
        print(
            f"  frames on {b.bus}" + (" (same on every leg bus)" if b.bus.startswith("leg") else "")
        )
        for f in b.frames:
            print(
                f"    {f.name:12s} 0x{f.frame_id:03X} dlc {f.dlc}  {f.bits:3d} bits  "
                f"{f.per_s:9.1f} /s  {100 * f.bits_per_s / bitrate:6.2f} %"
            )
    print(f"  {'bus':6s} {'frames/s':>9s} {'bits/frame':>10s} {'load':>8s}  status")
    for b in loads:
        mean_bits = b.bits_per_s / b.frames_per_s if b.frames_per_s else 0.0
        print(
            f"  {b.bus:6s} {b.frames_per_s:9.1f} {mean_bits:10.1f} {b.load_pct:7.2f} %  {b.status}"
        )
    ok = all(b.load_pct <= DESIGN_LIMIT_PCT for b in loads)
    if not ok:
        bad = [b.bus for b in loads if b.load_pct > DESIGN_LIMIT_PCT]
        print(f"  over the {DESIGN_LIMIT_PCT:.0f} % limit: {', '.join(bad)}")
    if args.json:
        print_json(
            {
                "period_s": args.period,
                "bitrate": bitrate,
                "limit_pct": DESIGN_LIMIT_PCT,
                "ok": ok,
                "buses": [b.as_dict() for b in loads],
            }
        )
    return 0 if ok else 1
