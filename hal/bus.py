"""Opening CAN buses, through python-can only.

A lockstep simulation opens one channel per (run, bus), so that parallel runs in one process never
cross-talk, on one of the in-process backends `SIM_INTERFACES` (hal.toml `[bus] interface`):

- `lockstep` (`hal.lockstep_bus.LockstepBus`, the default): delivers a shallow copy per receiver,
  has a settable controller state (bus-off, error-passive) reported as error frames;
- `virtual` (python-can's own): deep-copies every frame per receiver through a `queue.Queue`;
  opened with `preserve_timestamps=True`.

Both keep the sim-time stamp the sender gave a frame (`msg.timestamp = t_ns / 1e9`; readers round
back to integer ns with `timestamp_ns`) and give the same message stream. A real bus (socketcan,
pcan, kvaser, slcan, socketcand, ...) is the same call with another interface and channel; its
timestamps are then the interface's clock, which the caller must map to its own.
"""

from __future__ import annotations

from typing import Any

import can

from hal.errors import BusError
from hal.lockstep_bus import INTERFACE as LOCKSTEP
from hal.lockstep_bus import LockstepBus

SIM_INTERFACES = (LOCKSTEP, "virtual")
"""In-process backends a lockstep simulation can run on."""


def known_interfaces() -> frozenset[str]:
    """python-can's backends, plus `lockstep` even where the installed metadata predates its
    `can.interface` entry point (an old editable install)."""
    return can.interfaces.VALID_INTERFACES | {LOCKSTEP}


def open_bus(
    name: str,
    interface: str,
    channel: Any,
    bitrate: int | None = None,
    **options: Any,
) -> can.BusABC:
    """Open bus `name` (leg0..leg3, body) on a python-can `interface` / `channel`.

    `bitrate` (bit/s) is passed to real interfaces; the in-process ones have no bit rate (the
    serialisation time is modelled by `hal.timeline.BusTimeline`). Any failure is one
    `BusError` line naming the bus, interface and channel.
    """
    where = f"bus {name} ({interface}:{channel})"
    if interface not in known_interfaces():
        known = ", ".join(sorted(known_interfaces()))
        raise BusError(f"{where}: unknown interface '{interface}' (python-can knows: {known})")
    kwargs: dict[str, Any] = dict(options)
    if interface == "virtual":
        kwargs.setdefault("preserve_timestamps", True)
        kwargs.setdefault("receive_own_messages", False)
    elif interface != LOCKSTEP and bitrate is not None:
        kwargs["bitrate"] = int(bitrate)
    try:
        if interface == LOCKSTEP and LOCKSTEP not in can.interfaces.VALID_INTERFACES:
            return LockstepBus(channel=channel, **kwargs)
        return can.Bus(interface=interface, channel=channel, **kwargs)
    except (can.CanError, OSError, ImportError, ValueError, TypeError) as e:
        first = str(e).splitlines()[0] if str(e) else type(e).__name__
        raise BusError(f"{where}: cannot open: {first}") from e


def sim_channel(run_id: str, bus_name: str) -> str:
    """The in-process channel name of `bus_name` in run `run_id` (unique per run and bus)."""
    return f"wheelleg/{run_id}/{bus_name}"




def open_sim_pair(
    run_id: str, bus_name: str, interface: str = LOCKSTEP
) -> tuple[can.BusABC, can.BusABC]:
    """Two endpoints of one in-process bus: (firmware side, plant side)."""
    if interface not in SIM_INTERFACES:
        raise BusError(f"bus {bus_name}: '{interface}' is not one of {', '.join(SIM_INTERFACES)}")
    ch = sim_channel(run_id, bus_name)
    return open_bus(bus_name, interface, ch), open_bus(bus_name, interface, ch)


def timestamp_ns(msg: can.Message) -> int:
    """A frame's time stamp back as integer ns (the sender set `msg.timestamp = t_ns / 1e9`)."""
    return round(msg.timestamp * 1e9)
