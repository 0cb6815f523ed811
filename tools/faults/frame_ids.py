"""Which node, message kind and codec a frame on a bus is, for the fault injector."""

from __future__ import annotations

from hal.codec import MessageCodec, Protocol
from tools.faults.fault_spec import FaultSpec

FrameInfo = tuple[int, str, MessageCodec]  # (node id, message kind, codec)


class FrameIds:
    """(bus, frame id) -> (node id, message kind, codec), for frames to (`rx`) and from (`tx`) the
    firmware; the leg buses share one table, the body bus has its own."""

    def __init__(self, protocol: Protocol) -> None:
        self._nodes = {n.node_id: n for n in (*protocol.cylinders, protocol.imu)}
        leg_rx, leg_tx, body_rx = {}, {}, {}
        for n in protocol.cylinders:
            for kind in ("TPDO", "HB", "EMCY"):
                c = protocol.node_message(n, kind)
                leg_rx[c.frame_id] = (n.node_id, kind, c)
            c = protocol.node_message(n, "RPDO")
            leg_tx[c.frame_id] = (n.node_id, "RPDO", c)
        for kind in ("GYRO", "ACCEL", "HB", "EMCY"):
            c = protocol.node_message(protocol.imu, kind)
            body_rx[c.frame_id] = (protocol.imu.node_id, kind, c)
        self._rx = {"leg": leg_rx, "body": body_rx}
        self._tx = {"leg": leg_tx, "body": {}}

    def rx(self, bus: str, fid: int) -> FrameInfo | None:
        return self._rx["body" if bus == "body" else "leg"].get(fid)

    def tx(self, bus: str, fid: int) -> FrameInfo | None:
        return self._tx["body" if bus == "body" else "leg"].get(fid)

    def node(self, node_id: int):
        return self._nodes[node_id]

    def leg_strut(self, s: FaultSpec) -> tuple[int, int]:
        return int(s.bus[3:]), self._nodes[s.node].strut
