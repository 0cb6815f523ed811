"""Every channel a wheelleg log can hold, with the schema its producer declares: one contract.

Nothing here defines a schema: each comes from its producer (the firmware's topics, executive
and mode machine; the plant truth in `tools.truth`; the CAN frame in `tools.recorder`; the robot
scene in `tools.foxglove`; the real-time jitter in `tools.realtime_log`). Log tools, the synthetic
test stream, docs/topics.md and the viewer-rules test read them from here, so a producer's change
reaches every consumer at once.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from firmware.topics import channel_schemas
from tools.foxglove.derived import derived_channels
from tools.recorder import CAN_FRAME_SCHEMA
from tools.truth import TRUTH_TOPIC, truth_schema


@dataclass(frozen=True)
class ChannelSpec:
    """A JSON channel's schema and the top-level fields that depend on wall time."""

    schema: dict[str, Any]
    nondeterministic: tuple[str, ...] = ()


def firmware_channels(n_legs: int, use_imu: bool) -> dict[str, ChannelSpec]:
    """Every `/fw/*` topic the firmware declares, as it declares them at boot."""
    return {t: ChannelSpec(s, tuple(nd)) for t, (s, nd) in channel_schemas(n_legs, use_imu).items()}


def sim_channels(n_legs: int, use_imu: bool) -> dict[str, ChannelSpec]:
    """The JSON channels of a simulation log (CAN buses included; `/run/summary` is per run)."""
    buses = [f"leg{i}" for i in range(n_legs)] + (["body"] if use_imu else [])
    out = {f"/can/{b}": ChannelSpec(CAN_FRAME_SCHEMA) for b in buses}
    out.update(firmware_channels(n_legs, use_imu))
    out[TRUTH_TOPIC] = ChannelSpec(truth_schema(n_legs))
    out.update({t: ChannelSpec(s) for t, s in derived_channels(use_imu).items()})
    return out


def deploy_channels() -> dict[str, ChannelSpec]:
    """Channels only a `wheelleg deploy` log holds."""
    from tools.cycle_record import CYCLE_TOPIC, cycle_schema
    from tools.realtime_log import JITTER_TOPIC, jitter_schema

    return {JITTER_TOPIC: ChannelSpec(jitter_schema(), ("*",)),
            CYCLE_TOPIC: ChannelSpec(cycle_schema(), ("*",))}
