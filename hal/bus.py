"""Opening CAN buses, through python-can only.

The simulation opens python-can `virtual` buses: one channel per (run, bus), so that parallel runs
in one process never cross-talk, with `preserve_timestamps=True` so that a frame keeps the
sim-time stamp its sender gave it (`msg.timestamp = t_ns / 1e9`; readers round back to integer
ns with `timestamp_ns`). The harness drives them single-threaded in lockstep. A real bus
(socketcan, pcan, kvaser, slcan, socketcand, ...) is the same call with another interface and
channel; its timestamps are then the interface's clock, which the caller must map to its own.
"""

from __future__ import annotations

from typing import Any

import can

from hal.errors import BusError


def open_bus(
    name: str,
    interface: str,
    channel: str,
    bitrate: int | None = None,
    **options: Any,
) -> can.BusABC:
    """Open bus `name` (leg0..leg3, body) on a python-can `interface` / `channel`.

    `bitrate` (bit/s) is passed to real interfaces; the virtual one has no bit rate (the
    serialisation time is modelled by `hal.timeline.BusTimeline`). Any failure is one
    `BusError` line naming the bus, interface and channel.
    """
    where = f"bus {name} ({interface}:{channel})"
    if interface not in can.interfaces.VALID_INTERFACES:
        known = ", ".join(sorted(can.interfaces.VALID_INTERFACES))
        raise BusError(f"{where}: unknown interface '{interface}' (python-can knows: {known})")
    kwargs: dict[str, Any] = dict(options)
    if interface == "virtual":
        kwargs.setdefault("preserve_timestamps", True)
        kwargs.setdefault("receive_own_messages", False)
    elif bitrate is not None:
        kwargs["bitrate"] = int(bitrate)
    try:
        return can.Bus(interface=interface, channel=channel, **kwargs)
    except (can.CanError, OSError, ImportError, ValueError, TypeError) as e:
        first = str(e).splitlines()[0] if str(e) else type(e).__name__
        raise BusError(f"{where}: cannot open: {first}") from e


def virtual_channel(run_id: str, bus_name: str) -> str:
    """The virtual channel name of `bus_name` in run `run_id` (unique per run and bus)."""
    return f"wheelleg/{run_id}/{bus_name}"


def open_virtual_pair(run_id: str, bus_name: str) -> tuple[can.BusABC, can.BusABC]:
    """Two endpoints of one virtual bus: (firmware side, plant side)."""
    ch = virtual_channel(run_id, bus_name)
    return open_bus(bus_name, "virtual", ch), open_bus(bus_name, "virtual", ch)


def timestamp_ns(msg: can.Message) -> int:
    """A frame's time stamp back as integer ns (the sender set `msg.timestamp = t_ns / 1e9`)."""
    return round(msg.timestamp * 1e9)
