"""SocketCAN error frames (linux/can/error.h): what a controller reports about its own state.

python-can delivers a Linux controller's error frames as `can.Message(is_error_frame=True)`
with the error class in `arbitration_id` and details in `data`; `hal.lockstep_bus` produces the
same frames in simulation, so one decoder (`controller_state`) serves lockstep and deploy.
"""

from __future__ import annotations

from collections.abc import Hashable

from can import BusState, Message

CAN_ERR_CRTL = 0x004  # controller problem; data[1] says which (CAN_ERR_CRTL_* below)
CAN_ERR_BUSOFF = 0x040
CAN_ERR_RESTARTED = 0x100  # controller restarted (back to error-active)
CAN_ERR_CRTL_RX_PASSIVE = 0x10
CAN_ERR_CRTL_TX_PASSIVE = 0x20
CAN_ERR_CRTL_ACTIVE = 0x40  # recovered to error-active
CAN_ERR_DLC = 8


def error_frame(state: BusState, timestamp: float, channel: Hashable) -> Message:
    """The error frame a SocketCAN controller reports on entering `state`."""
    data = bytearray(CAN_ERR_DLC)
    if state is BusState.ERROR:
        err = CAN_ERR_BUSOFF
    elif state is BusState.PASSIVE:
        err = CAN_ERR_CRTL
        data[1] = CAN_ERR_CRTL_RX_PASSIVE | CAN_ERR_CRTL_TX_PASSIVE
    else:
        err = CAN_ERR_CRTL | CAN_ERR_RESTARTED
        data[1] = CAN_ERR_CRTL_ACTIVE
    return Message(
        timestamp=timestamp,
        arbitration_id=err,
        is_extended_id=False,
        is_error_frame=True,
        dlc=CAN_ERR_DLC,
        data=data,
        channel=channel,
        is_rx=True,
    )


def controller_state(msg: Message) -> BusState | None:
    """The controller state an error frame announces, or None if it announces none (e.g. a
    protocol error or a lost arbitration, which are only counted)."""
    err = msg.arbitration_id
    if err & CAN_ERR_BUSOFF:
        return BusState.ERROR
    detail = msg.data[1] if len(msg.data) > 1 else 0
    if err & CAN_ERR_RESTARTED or (err & CAN_ERR_CRTL and detail & CAN_ERR_CRTL_ACTIVE):
        return BusState.ACTIVE
    if err & CAN_ERR_CRTL and detail & (CAN_ERR_CRTL_RX_PASSIVE | CAN_ERR_CRTL_TX_PASSIVE):
        return BusState.PASSIVE
    return None
