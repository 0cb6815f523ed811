"""`wheelleg deploy`: run the firmware in real time on python-can buses (the robot, or plant-serve).

Buses come from `--bus NAME=SPEC` (repeatable) and/or `--can-config FILE` (python-can's ini format,
one section per bus name, `[default]` for shared keys); `--bus` wins over the file.

SPEC, per interface (docs/deploy.md):

    socketcand:HOST:PORT[/CHANNEL]     a socketcand server (plant-serve); CHANNEL defaults to NAME
    virtual:CHANNEL                    python-can's in-process virtual bus (tests only)
    INTERFACE:CHANNEL[:BITRATE]        any other python-can interface, e.g. socketcan:can0,
                                       pcan:PCAN_USBBUS1:1000000; BITRATE defaults to hal.toml's

Exit status: 0 mission complete and safe state confirmed; 128+N stopped by signal N (safe state
confirmed); 1 a fault, a bus error, or the safe state not confirmed; 2 bad configuration.
"""

from __future__ import annotations

import argparse
import configparser
import json
import socket
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can

from hal.config import Table
from hal.errors import BusError, ConfigError
from tools.errors import UsageError
from tools.foxglove.live import open_live
from tools.logtools.options import add_log_arguments, log_options
from tools.logtools.report import summary_message, summary_schema
from tools.output import print_json

NAME = "deploy"
HELP = "run the firmware in real time on CAN buses (robot, or `wheelleg plant-serve`)"

BUS_NAMES = ("leg0", "leg1", "leg2", "leg3", "body")
HOLD = "hold"
RT_CHUNK_BYTES = 64 << 10
"""MCAP chunk size of a real-time log: a chunk is compressed inside one slack window (64 KiB:
~0.6 ms with zstd here; the lockstep runs' 1 MiB chunks took ~10 ms, three missed cycles)."""
_CONFIG_KEYS = ("interface", "channel", "bitrate", "host", "port", "tcp_tune", "fd", "data_bitrate")


@dataclass(frozen=True)
class BusSpec:
    """Where one firmware bus is: python-can interface, channel, bitrate and extra options."""

    name: str
    interface: str
    channel: str
    bitrate: int | None = None
    options: dict[str, Any] = field(default_factory=dict)

    def describe(self) -> str:
        if self.interface == "socketcand":
            o = self.options
            return f"socketcand {o['host']}:{o['port']} channel {self.channel}"
        rate = f" at {self.bitrate} bit/s" if self.bitrate else ""
        return f"{self.interface} {self.channel}{rate}"


def _check_interface(where: str, interface: str) -> None:
    if interface not in can.interfaces.VALID_INTERFACES:
        known = ", ".join(sorted(can.interfaces.VALID_INTERFACES))
        raise UsageError(f"{where}: unknown python-can interface '{interface}' (known: {known})")


def parse_bus_spec(text: str) -> BusSpec:
    """`NAME=SPEC` (see the module docstring) -> `BusSpec`; one-line `UsageError` if malformed."""
    where = f"--bus {text}"
    name, sep, spec = text.partition("=")
    name = name.strip()
    if not sep or not spec:
        raise UsageError(f"{where}: expected NAME=INTERFACE:CHANNEL (e.g. leg0=socketcan:can0)")
    if name not in BUS_NAMES:
        raise UsageError(f"{where}: unknown bus '{name}' (buses: {', '.join(BUS_NAMES)})")
    interface, _, rest = spec.partition(":")
    _check_interface(where, interface)
    if not rest:
        raise UsageError(f"{where}: no channel after '{interface}:'")
    if interface == "socketcand":
        addr, _, channel = rest.partition("/")
        host, _, port = addr.rpartition(":")
        if not host or not port.isdigit() or not 0 < int(port) < 65536:
            raise UsageError(
                f"{where}: socketcand takes HOST:PORT[/CHANNEL] (e.g. 127.0.0.1:29536)")
        # tcp_tune: TCP_NODELAY + QUICKACK, or Nagle holds each small frame for an ack
        opts = {"host": host, "port": int(port), "tcp_tune": True}
        return BusSpec(name, interface, channel or name, None, opts)
    channel, bitrate = rest, None
    head, _, tail = rest.rpartition(":")
    if head and tail.isdigit():
        channel, bitrate = head, int(tail)
        if bitrate <= 0:
            raise UsageError(f"{where}: bitrate must be positive")
    return BusSpec(name, interface, channel, bitrate)


def _ini_value(v: str) -> Any:
    v = v.strip()
    if v.isdigit():
        return int(v)
    if v.lower() in ("true", "false"):
        return v.lower() == "true"
    return v


def load_can_config(path: Path) -> dict[str, BusSpec]:
    """Bus specs from a python-can ini file: one `[NAME]` section per bus, `[default]` shared."""
    cp = configparser.ConfigParser(interpolation=None, default_section="default")
    try:
        with open(path, encoding="utf-8") as fh:
            cp.read_file(fh)
    except FileNotFoundError:
        raise ConfigError(f"{path}: file not found") from None
    except (OSError, configparser.Error) as e:
        first = str(e).splitlines()[0]
        raise ConfigError(f"{path}: not a python-can configuration: {first}") from None
    out = {}
    for section in cp.sections():
        if section not in BUS_NAMES:
            raise ConfigError(f"{path}: section [{section}] is not a bus ({', '.join(BUS_NAMES)})")
        # channel stays text ("0" is a Kvaser channel name, not a number)
        t = Table({k: v if k == "channel" else _ini_value(v) for k, v in cp.items(section)},
                  str(path), section)
        interface = t.str("interface")
        _check_interface(f"{path}: '{section}.interface'", interface)
        opts: dict[str, Any] = {}
        if interface == "socketcand":
            opts["host"] = t.str("host")
            opts["port"] = t.int("port", min=1, max=65535)
            opts["tcp_tune"] = t.bool("tcp_tune", default=True)
            channel = str(t.str("channel", default=section))
            bitrate = None
        else:
            channel = t.str("channel")
            bitrate = t.int("bitrate", "bit/s", min=1) if t.has("bitrate") else None
            for k in ("fd",):
                if t.has(k):
                    opts[k] = t.bool(k)
            if t.has("data_bitrate"):
                opts["data_bitrate"] = t.int("data_bitrate", "bit/s", min=1)
        t.done()
        out[section] = BusSpec(section, interface, channel, bitrate, opts)
    return out


# -- mission -----------------------------------------------------------------------------------
def _route(overrides: Sequence[str]) -> dict[str, list[str]]:
    out: dict[str, list[str]] = {"firmware": [], "hal": [], "scenario": []}
    for text in overrides:
        head, _, rest = text.partition(".")
        if head in ("hal", "scenario") and rest:
            out[head].append(rest)
        elif head == "plant":
            raise UsageError(f"--set {text}: deploy has no plant (set it on plant-serve)")
        else:
            out["firmware"].append(text)
    return out


def build_mission(scenario: str, controller: str, overrides: Sequence[str]):
    """(setup, firmware params, hal config, protocol, options doc) for a deployable scenario.

    Built by tools.runner.prepare_scenario, exactly as `wheelleg run` builds it.
    """
    from firmware.app import LegMission
    from firmware.params import load_params
    from firmware.references import Hold
    from hal.codec import load_protocol
    from hal.hal_config import load_hal_config
    from tools.runner import prepare_scenario
    from tools.scenarios import SCENARIOS
    from tools.scenarios.base import Setup

    routed = _route(overrides)
    hal_cfg = load_hal_config(None, routed["hal"])
    protocol = load_protocol()
    if scenario == HOLD:
        if routed["scenario"]:
            raise UsageError("the hold mission has no scenario options")
        params = load_params(None, routed["firmware"])
        mission = LegMission(controller=controller, outer="off", reference=Hold())
        return Setup("rig", "hardware", 10.0, 0.01, (mission,)), params, hal_cfg, protocol, {}
    prep = prepare_scenario(scenario, controller, overrides)
    setup, params, doc = prep.setup, prep.params, prep.options_doc
    if setup.plant != "rig" or setup.profile != "hardware":
        raise UsageError(
            f"scenario '{scenario}' ({setup.plant}, {setup.profile} profile) is not deployable "
            f"yet: deploy runs single-leg hardware-profile (3 ms) missions: hold, "
            + ", ".join(n for n in sorted(SCENARIOS) if _deployable(SCENARIOS[n]))
        )
    return setup, params, prep.hal, prep.protocol, doc


def _deployable(scen) -> bool:
    from hal.config import load_toml
    from tools.scenarios.base import SCENARIOS_TOML

    doc = load_toml(SCENARIOS_TOML)[scen.name]
    return doc.get("profile") == "hardware" and scen.name.startswith("leg-")


# -- buses -------------------------------------------------------------------------------------
def _probe_socketcand(spec: BusSpec) -> None:
    # python-can's client retries a refused connection for 10 s, logging each attempt: ask first
    host, port = spec.options["host"], spec.options["port"]
    try:
        socket.create_connection((host, port), timeout=2.0).close()
    except OSError as e:
        why = e.strerror or type(e).__name__
        raise BusError(f"bus {spec.name} (socketcand {host}:{port}): cannot connect: {why} "
                       f"(is `wheelleg plant-serve` or socketcand running?)") from None


def open_buses(specs: dict[str, BusSpec], default_bitrate: int) -> dict[str, can.BusABC]:
    """Open every bus in `specs` (all or none: a failure closes the ones already open)."""
    from hal.bus import open_bus

    opened: dict[str, can.BusABC] = {}
    try:
        for name, s in specs.items():
            if s.interface == "socketcand":
                _probe_socketcand(s)
            rate = s.bitrate or default_bitrate
            if s.interface in ("socketcand", "virtual"):
                rate = None  # set by the server / not modelled
            opened[name] = open_bus(name, s.interface, s.channel, bitrate=rate, **s.options)
    except BaseException:
        for b in opened.values():
            b.shutdown()
        raise
    return opened


# -- the verb ----------------------------------------------------------------------------------
def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser(NAME, help=HELP, description=HELP)
    p.add_argument("--scenario", default=HOLD,
                   help="mission: hold (default), leg-bezier, leg-attitude")
    p.add_argument("--controller", choices=("mpc", "pi"), default="mpc", help="inner loop")
    p.add_argument("--bus", dest="buses", action="append", default=[], metavar="NAME=SPEC",
                   help="a bus: leg0=socketcan:can0, leg0=socketcand:127.0.0.1:29536, ...")
    p.add_argument("--can-config", type=Path, default=None, metavar="FILE",
                   help="python-can ini file, one section per bus name")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a firmware key, hal.KEY or scenario.KEY")
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="mission length in s from boot (default: the scenario's)")
    p.add_argument("--out", type=Path, default=None, metavar="FILE.mcap",
                   help="log file (default logs/deploy-SCENARIO.mcap)")
    p.add_argument("--dry-run", action="store_true",
                   help="validate, open and close the buses, send nothing")
    p.add_argument("--priority", type=int, default=50, help="SCHED_FIFO priority (default 50)")
    p.add_argument("--cpu", type=int, default=None, help="CPU to pin to (default: the highest)")
    p.add_argument("--no-rt", action="store_true", help="neither SCHED_FIFO nor CPU pinning")
    p.add_argument("--safe-cycles", type=int, default=5, metavar="N",
                   help="cycles of confirmed BRAKE commands before exiting (default 5)")
    p.add_argument("--json", action="store_true", help="print one JSON object as the last line")
    add_log_arguments(p, start_time=False)  # deploy logs are stamped with wall-clock time
    return p


def _bus_specs(args: argparse.Namespace, needed: tuple[str, ...]) -> dict[str, BusSpec]:
    specs = load_can_config(args.can_config) if args.can_config is not None else {}
    for text in args.buses:
        s = parse_bus_spec(text)
        specs[s.name] = s
    missing = [n for n in needed if n not in specs]
    if missing:
        raise UsageError(f"no bus given for {', '.join(missing)}: add --bus {missing[0]}=INTERFACE:"
                         f"CHANNEL or a [{missing[0]}] section in --can-config")
    return {n: specs[n] for n in needed}


def run(args: argparse.Namespace) -> int:
    from firmware.app import Firmware, FirmwareConfig
    from firmware.clock import MonotonicClock
    from tools.profiles import load_profile
    from tools.realtime import (
        DeferredLog,
        RealtimeRunner,
        RtBus,
        RtOptions,
        RtScheduling,
        default_cpu,
        leg_bus_ids,
    )

    if args.safe_cycles < 1:
        raise UsageError("--safe-cycles must be at least 1")
    setup, params, hal_cfg, protocol, doc = build_mission(args.scenario, args.controller,
                                                          args.overrides)
    profile = load_profile(setup.profile)
    duration_s = setup.duration_s if args.duration is None else args.duration
    if not duration_s > 0:
        raise UsageError(f"--duration must be positive (got {duration_s})")
    use_imu = setup.plant == "robot"  # the rig has no IMU; the whole robot does (as the runner)
    needed = tuple(f"leg{i}" for i in range(len(setup.missions)))
    needed += ("body",) if use_imu else ()
    specs = _bus_specs(args, needed)
    out = args.out if args.out is not None else Path("logs") / f"deploy-{args.scenario}.mcap"
    if not args.dry_run:
        _check_writable(out)
    say = _printer()
    _quiet_python_can()
    for name, s in specs.items():
        say(f"deploy: {name}: {s.describe()}")
    raw = open_buses(specs, hal_cfg.bitrate_bps)
    tpdo, rpdo = leg_bus_ids(protocol)
    recorder = None
    live = None
    log_opts = log_options(args)
    buses: dict[str, RtBus] = {}
    clock = MonotonicClock()
    epoch_offset = time.time_ns() - clock.now_ns()
    try:
        if not args.dry_run:
            live = open_live(log_opts.live_port if log_opts.live else None)
            recorder = _recorder(out, args, setup, profile, specs, doc, epoch_offset, protocol)
            if live is not None:  # fed from the recorder, written in the runner's slack
                live.attach(recorder)
        log = DeferredLog(recorder, epoch_offset)
        buses = {
            n: RtBus(n, b, clock, tpdo if n.startswith("leg") else (),
                     rpdo if n.startswith("leg") else None, log.frame)
            for n, b in raw.items()
        }
        cfg = FirmwareConfig(
            period_ns=profile.period_ns,
            actuation_delay_ns=profile.sensor_window_ns + profile.compute_latency_ns,
            missions=setup.missions, use_imu=use_imu,
            enable_at_ns=round(setup.enable_at_s * 1e9),
        )
        fw = Firmware(params, protocol, hal_cfg, buses, clock, log, cfg)
        if args.dry_run:
            sent = sum(b.tx for b in buses.values())
            say(f"deploy: dry run: configuration valid, {len(buses)} bus(es) opened and closed, "
                f"{sent} frames sent")
            if args.json:
                print_json({"dry_run": True, "buses": {n: s.describe() for n, s in specs.items()},
                            "frames_sent": sent})
            return 0
        # a vanished peer must read as the nodes that went silent (the HAL's timeout), so the
        # runner's own "receive keeps failing" stop waits two cycles longer than that
        opts = RtOptions(period_ns=profile.period_ns, sensor_window_ns=profile.sensor_window_ns,
                         duration_ns=round(duration_s * 1e9), safe_cycles=args.safe_cycles,
                         bus_error_cycles=hal_cfg.timeout_cycles + 2)
        runner = RealtimeRunner(fw, buses, clock, log, opts, say=say)
        cpu = None if args.no_rt else (args.cpu if args.cpu is not None else default_cpu())
        with RtScheduling(None if args.no_rt else args.priority, cpu) as rt:
            for note in rt.notes:
                say(f"deploy: {note}")
            say(f"deploy: {args.scenario} ({args.controller}) for {duration_s:g} s, period "
                f"{profile.period_ns / 1e6:g} ms, sensor window "
                f"{profile.sensor_window_ns / 1e6:g} ms")
            outcome = runner.run()
        log.drain()
        summary = _summary(outcome, rt.notes, buses, out)
        logged = summary_message(summary)
        recorder.declare("/run/summary", summary_schema(logged), ("*",))
        recorder.publish("/run/summary", clock.now_ns() + epoch_offset, logged)
    finally:
        if live is not None:
            live.close()
        if recorder is not None:
            recorder.close()
        for b in (*buses.values(), *raw.values()):
            b.shutdown()  # safe twice
    _report(outcome, summary, say)
    if args.json:
        print_json(summary)
    return outcome.exit_status


def _quiet_python_can() -> None:
    """python-can's own log lines (a socketcand receive error carries a whole traceback): first
    line only, each distinct one once; the run reports bus errors itself (RtBus counters)."""
    import logging

    seen: set[str] = set()

    class _OneLine(logging.Filter):
        def filter(self, record: logging.LogRecord) -> bool:
            text = record.getMessage().split("Traceback (most recent call last)")[0]
            first = text.splitlines()[0].strip()[:200] if text.strip() else ""
            if first in seen:
                return False
            seen.add(first)
            record.msg, record.args = first, None
            return True

    logger = logging.getLogger("can")
    if not any(isinstance(f, _OneLine) for f in logger.filters):
        handler = logging.StreamHandler(sys.stderr)
        handler.setFormatter(logging.Formatter("deploy: python-can: %(message)s"))
        handler.addFilter(_OneLine())
        logger.addHandler(handler)
        logger.propagate = False
        logger.setLevel(logging.WARNING)


def _printer():
    def say(line: str) -> None:
        print(line, flush=True)

    return say


def _check_writable(path: Path) -> None:
    if path.exists() and path.is_dir():
        raise UsageError(f"--out {path}: is a directory")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise UsageError(f"--out {path}: cannot create folder: {e.strerror}") from None


def _recorder(out, args, setup, profile, specs, doc, epoch_offset, protocol):
    from firmware.params import DEFAULT_PATH as FIRMWARE_PARAMS
    from hal.hal_config import DEFAULT_HAL_TOML
    from tools.recorder import Recorder, run_metadata
    from tools.scenarios.base import SCENARIOS_TOML

    meta = run_metadata(
        args.scenario, 0, list(args.overrides), "monotonic",
        extra={
            "run_kind": "deploy",
            "controller": args.controller,
            "profile": profile.name,
            "duration_s": repr(setup.duration_s if args.duration is None else args.duration),
            "scenario_options": json.dumps(json.loads(json.dumps(doc, default=str))),
            "scenario_context": json.dumps(setup.context),
            "buses": json.dumps({n: s.describe() for n, s in specs.items()}),
            "epoch_offset_ns": str(epoch_offset),
            "log_time": "firmware monotonic clock (ns since boot) + epoch_offset_ns",
        },
    )
    attachments = [
        ("scenarios.toml", SCENARIOS_TOML.read_bytes(), "application/toml"),
        ("firmware_params.toml", FIRMWARE_PARAMS.read_bytes(), "application/toml"),
        ("hal.toml", DEFAULT_HAL_TOML.read_bytes(), "application/toml"),
        ("wheelleg.dbc", protocol.dbc_text.encode(), "text/x-dbc"),
    ]
    return Recorder(out, metadata=meta, attachments=attachments, chunk_size=RT_CHUNK_BYTES)


def _summary(outcome, notes, buses, out) -> dict[str, Any]:
    return {
        "outcome": outcome.kind,
        "reason": outcome.reason,
        "exit_status": outcome.exit_status,
        "safe_state_confirmed": outcome.safe_confirmed,
        "scheduling": list(notes),
        "log": str(out),
        **outcome.figures,
    }


def _report(outcome, summary: dict[str, Any], say) -> None:
    f = summary
    legs = [n for n in f["buses"] if n.startswith("leg")]
    safe = (f"safe state (BRAKE) confirmed on {', '.join(legs)}" if outcome.safe_confirmed
            else "safe state NOT confirmed on " + ", ".join(
                f"{n} ({f['buses'][n]['first_error'] or 'BRAKE not sent'})" for n in legs))
    say(f"deploy: stopped ({outcome.kind}): {outcome.reason}; final mode {f['final_mode']}; "
        f"{safe}; {f['cycles']} cycles, lateness p50 {f['lateness_p50_us']:.1f} µs "
        f"p99 {f['lateness_p99_us']:.1f} µs max {f['lateness_max_us']:.0f} µs, overruns "
        f"{f['overruns']} (skipped {f['skipped_cycles']}), compute p50 "
        f"{f['compute_p50_us']:.0f} µs p99 {f['compute_p99_us']:.0f} µs; log {f['log']}")
    if outcome.exit_status != 0:
        print(f"wheelleg deploy: {outcome.kind}: {outcome.reason}", file=sys.stderr, flush=True)
