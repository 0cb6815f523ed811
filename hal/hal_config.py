"""`hal/hal.toml`: bus, receive timeouts and E2E tolerances, read through `hal.config.Table`."""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

from hal.bus import SIM_INTERFACES
from hal.config import Table, apply_overrides, load_toml

DEFAULT_HAL_TOML = Path(__file__).with_name("hal.toml")
MAX_BITRATE_BPS = 10_000_000
"""Up to a CAN FD data phase: the paper-sim profile idealises the bus to it."""


@dataclass(frozen=True)
class HalConfig:
    """Typed HAL configuration (times in integer ns, SI elsewhere)."""

    interface: str  # the simulation's bus backend (hal/bus.py SIM_INTERFACES)
    bitrate_bps: int
    timeout_cycles: int
    imu_timeout_cycles: int
    late_age_cycles: int
    max_counter_delta: int
    heartbeat_period_ns: int
    heartbeat_timeout_ns: int
    missed_command_syncs: int
    rate_limits: tuple[tuple[str, float], ...] = ()  # (signal, largest plausible |d/dt| per s)
    source: str = "<defaults>"

    def rate_limit(self, signal: str) -> float | None:
        """The rate limit of `signal` (its unit per second), None if it has none."""
        for name, limit in self.rate_limits:
            if name == signal:
                return limit
        return None


def load_hal_config(path: str | Path | None = None, overrides: Iterable[str] = ()) -> HalConfig:
    """Read `hal.toml` (default hal/hal.toml) with `--set`-style `KEY=VALUE` overrides."""
    p = Path(path) if path is not None else DEFAULT_HAL_TOML
    source = str(p)
    doc = apply_overrides(load_toml(p), overrides, source)
    root = Table(doc, source)
    bus = root.table("bus")
    interface = bus.str("interface", choices=SIM_INTERFACES)
    bitrate = bus.int("bitrate_bps", "bit/s", min=10_000, max=MAX_BITRATE_BPS)
    bus.done()
    rx = root.table("rx")
    timeout = rx.int("timeout_cycles", "cycles", min=1, max=1000)
    imu_timeout = rx.int("imu_timeout_cycles", "cycles", min=1, max=1000)
    late = rx.int("late_age_cycles", "cycles", min=1, max=1000)
    delta = rx.int("max_counter_delta", "-", min=1, max=14)
    rx.done()
    hb = root.table("heartbeat")
    hb_ms = hb.int("period_ms", "ms", min=1, max=65535)
    hb_timeout_ms = hb.int("consumer_timeout_ms", "ms", min=1, max=65535)
    if hb_timeout_ms <= hb_ms:
        raise hb.error("consumer_timeout_ms", f"must exceed period_ms ({hb_ms} ms)")
    hb.done()
    plaus = root.table("plausibility")
    rates = tuple(
        (name, plaus.float(name, "unit/s", positive=True)) for name in plaus.names()
    )
    plaus.done()
    drive = root.table("drive")
    cmd_timeout = drive.int("missed_command_syncs", "cycles", min=1, max=1000)
    drive.done()
    root.done()
    return HalConfig(
        interface=interface,
        bitrate_bps=bitrate,
        timeout_cycles=timeout,
        imu_timeout_cycles=imu_timeout,
        late_age_cycles=late,
        max_counter_delta=delta,
        heartbeat_period_ns=hb_ms * 1_000_000,
        heartbeat_timeout_ns=hb_timeout_ms * 1_000_000,
        missed_command_syncs=cmd_timeout,
        rate_limits=rates,
        source=source,
    )
