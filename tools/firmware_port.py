"""The firmware's runtime interface (the contract on firmware/app.py), as tools use it.

A runtime (lockstep or real time) may: step a phase, end a tick, read the mode, be told of mode
transitions, request the safe stop, ask whether the safe state is reached, read the nodes the
firmware listens to and the executive's statistics. Nothing else of a `Firmware` is touched by
tools/. `runtime_interface(fw)` returns `fw` itself when it provides the interface, else the
smallest shim: `FirmwarePort` gives the whole interface from the public attributes of a firmware
built before it existed, `_WithSkip` only the call below; both go once every firmware has it.

`skip_ticks(n)` is the one call the contract lacks: the real-time runner's overrun policy skips
deadlines, and the executive must know so its tick grid stays on the real deadlines.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

from firmware.modes import Mode

TERMINAL = frozenset({Mode.FAULT, Mode.SAFE})


@dataclass(frozen=True)
class Transition:
    """One mode change: when (firmware clock, ns), from, to, why."""

    t_ns: int
    previous: Mode
    mode: Mode
    reason: str


def is_terminal(mode: Mode) -> bool:
    """FAULT or SAFE: the firmware commands BRAKE and never leaves them by itself."""
    return mode in TERMINAL


class FirmwarePort:
    """The runtime interface over a `Firmware` without it (public attributes only)."""

    def __init__(self, fw: Any) -> None:
        self._fw = fw
        self._callbacks: list[Callable[[Transition], None]] = []
        self._last = fw.mode
        self._wrote_in_safe = False

    def run_phase(self, phase: str) -> None:
        self._fw.run_phase(phase)
        self._notice()
        if phase == "write" and self._last is Mode.SAFE:
            self._wrote_in_safe = True  # a write phase in SAFE commands BRAKE on every leg

    def end_tick(self) -> None:
        self._fw.end_tick()

    @property
    def mode(self) -> Mode:
        return self._fw.mode

    def on_transition(self, cb: Callable[[Transition], None]) -> None:
        self._callbacks.append(cb)

    def request_safe_stop(self, reason: str) -> None:
        self._fw.request_stop(reason)

    @property
    def safe_state_reached(self) -> bool:
        return self._fw.mode is Mode.SAFE and self._wrote_in_safe

    @property
    def expected_nodes(self) -> Mapping[str, tuple[int, ...]]:
        fw = self._fw
        out = {name: tuple(rx.health) for name, rx in zip(fw.leg_names, fw.rx, strict=True)}
        if fw.body_rx is not None:
            out["body"] = tuple(fw.body_rx.health)
        return out

    def executive_stats(self) -> dict[str, Any]:
        return self._fw.executive.stats()

    def skip_ticks(self, n: int) -> None:
        self._fw.executive.skip(n)

    def _notice(self) -> None:
        mode = self._fw.mode
        if mode is self._last:
            return
        t = Transition(self._fw.clock.now_ns(), self._last, mode, self._fw.modes.reason)
        self._last = mode
        for cb in self._callbacks:
            cb(t)


class _WithSkip:
    """A firmware with the runtime interface but without `skip_ticks`: its executive is told."""

    def __init__(self, fw: Any) -> None:
        self._fw = fw

    def __getattr__(self, name: str) -> Any:
        return getattr(self._fw, name)

    def skip_ticks(self, n: int) -> None:
        self._fw.executive.skip(n)


INTERFACE = ("on_transition", "request_safe_stop", "safe_state_reached", "expected_nodes",
             "executive_stats")


def runtime_interface(fw: Any) -> Any:
    """`fw` if it has the runtime interface, else the smallest shim that gives it."""
    if not all(hasattr(fw, n) for n in INTERFACE):
        return FirmwarePort(fw)
    return fw if hasattr(fw, "skip_ticks") else _WithSkip(fw)


def executive_figures(stats: Mapping[str, Any]) -> dict[str, Any]:
    """The executive's overrun and cycle-time figures of a run (from `executive_stats()`)."""
    return {
        "overruns": {k: v["overruns"] for k, v in stats["tasks"].items()},
        "cycle_overruns": stats["cycle"]["overruns"],
        "firmware_cycle_mean_us": stats["cycle"]["mean_ns"] / 1e3,
        "firmware_cycle_p99_us": stats["cycle"]["p99_ns"] / 1e3,
    }
