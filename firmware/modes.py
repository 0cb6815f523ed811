"""The firmware's mode state machine: BOOT → WAIT_SENSORS → STANDBY → ACTIVE → FAULT / SAFE.

Modes (what the actuators do in each is the write-phase task's job; it reads `ModeMachine.mode`):

- BOOT: parameters loaded, schedule validated, buses opened; actuators not commanded.
- WAIT_SENSORS: SYNC is running; waiting until every sensor reading is valid (or a timeout).
- STANDBY: all sensors valid, estimates running, actuators held in the safe state (no control).
- ACTIVE: control loops close; strut force commands are sent.
- FAULT: a fault was detected; actuators are commanded to the safe state at once. The reason is
  published. Left only for SAFE, once the safe state is confirmed.
- SAFE: actuators confirmed in the safe state (commanded stop, or after FAULT).

Allowed transitions (`TRANSITIONS`; anything else is refused and counted, never raised, because
`request` is called on the hot path):

====================  ===========================================================================
from                  to
====================  ===========================================================================
BOOT                  WAIT_SENSORS (boot done)
WAIT_SENSORS          STANDBY (all sensors valid), SAFE (commanded stop)
STANDBY               ACTIVE (operator / scenario enable), SAFE (commanded stop)
ACTIVE                STANDBY (operator disable: stop controlling, keep estimating),
                      SAFE (commanded stop)
FAULT                 SAFE (safe state confirmed)
SAFE                  WAIT_SENSORS (operator re-arm, chosen: a restart without a reboot)
any mode but FAULT    FAULT (fault detected, e.g. a sensor timeout in WAIT_SENSORS)
====================  ===========================================================================

Choices beyond the issue (documented in docs/executive.md): WAIT_SENSORS → SAFE, ACTIVE → STANDBY
and SAFE → WAIT_SENSORS are allowed; FAULT → FAULT is not a transition (a second fault while in
FAULT is counted in `repeated` and its reason kept in `last_refused`, nothing is published).
A request for the current mode is likewise counted in `repeated`, not as illegal.

Every transition is published on "/fw/mode" as {mode, previous, reason}, stamped with the clock's
`now_ns()`; the entry into BOOT at construction is published with previous = "NONE" (a string,
so that viewers which cannot parse nullable fields plot the channel). Callbacks registered with
`on_transition` receive a `Transition` at every mode change, in the phase it happens.
"""

from __future__ import annotations

import enum
from collections.abc import Callable, Mapping
from dataclasses import dataclass

from firmware.clock import Clock
from firmware.errors import FirmwareError
from firmware.telemetry import Telemetry, obj, string

TOPIC = "/fw/mode"


class ModeError(FirmwareError, TypeError):
    """`request` was given something that is not a `Mode` (a programming error)."""


class Mode(enum.Enum):
    """The firmware's operating modes (values are the names used in telemetry)."""

    BOOT = "BOOT"
    WAIT_SENSORS = "WAIT_SENSORS"
    STANDBY = "STANDBY"
    ACTIVE = "ACTIVE"
    FAULT = "FAULT"
    SAFE = "SAFE"

    @property
    def is_terminal(self) -> bool:
        """FAULT or SAFE: the actuators are (being) put in the safe state; no control."""
        return self is Mode.FAULT or self is Mode.SAFE


NO_MODE = "NONE"
"""`previous` of the boot entry on "/fw/mode" (there was no mode before BOOT)."""


@dataclass(frozen=True)
class Transition:
    """One mode change: at firmware time t_ns (ns), from `previous` to `mode`, and why."""

    t_ns: int
    previous: Mode
    mode: Mode
    reason: str


def _table() -> dict[Mode, frozenset[Mode]]:
    m = Mode
    base = {
        m.BOOT: {m.WAIT_SENSORS, m.SAFE},  # an operator stop before boot completes
        m.WAIT_SENSORS: {m.STANDBY, m.SAFE},
        m.STANDBY: {m.ACTIVE, m.SAFE},
        m.ACTIVE: {m.STANDBY, m.SAFE},
        m.FAULT: {m.SAFE},
        m.SAFE: {m.WAIT_SENSORS},
    }
    # any -> FAULT: a fault can be detected in every mode (FAULT -> FAULT is not a transition)
    return {k: frozenset(v | ({m.FAULT} if k is not m.FAULT else set())) for k, v in base.items()}


TRANSITIONS: Mapping[Mode, frozenset[Mode]] = _table()
"""Allowed transitions: TRANSITIONS[from] is the set of modes `from` may go to."""


def mode_schema() -> dict:
    """JSON Schema of the "/fw/mode" telemetry message."""
    names = [m.value for m in Mode]
    return obj(
        "a mode transition",
        mode=string("the mode entered", enum=names),
        previous=string(f"the mode left ({NO_MODE} at boot)", enum=[NO_MODE, *names]),
        reason=string("why the transition was requested"),
    )


class ModeMachine:
    """Holds the current mode and applies requested transitions according to `TRANSITIONS`.

    Parameters
    ----------
    clock : stamps transitions (`since_ns`, telemetry) with `now_ns()`
    telemetry : where "/fw/mode" goes (declared here)
    on_enter : optional callback(mode, previous, reason) run after each transition, e.g. to
        command the actuators' safe state the moment FAULT is entered
    """

    def __init__(
        self,
        clock: Clock,
        telemetry: Telemetry,
        *,
        on_enter: Callable[[Mode, Mode, str], object] | None = None,
    ) -> None:
        self._clock = clock
        self._telemetry = telemetry
        self._on_enter = on_enter
        self._mode = Mode.BOOT
        self._since_ns = clock.now_ns()
        self.reason = "boot"
        self.transitions = 0
        self.refused = 0
        self.repeated = 0
        self.last_refused: tuple[Mode, Mode, str] | None = None
        self._listeners: list[Callable[[Transition], object]] = []
        self._msg: dict[str, str] = {"mode": "BOOT", "previous": NO_MODE, "reason": "boot"}
        telemetry.declare(TOPIC, mode_schema())
        telemetry.publish(TOPIC, self._since_ns, self._msg)

    @property
    def mode(self) -> Mode:
        """The current mode."""
        return self._mode

    def on_transition(self, cb: Callable[[Transition], object]) -> None:
        """Call `cb(Transition)` after every mode change from now on (registration at boot)."""
        self._listeners.append(cb)

    @property
    def since_ns(self) -> int:
        """Clock time at which the current mode was entered, ns."""
        return self._since_ns

    def time_in_mode_ns(self) -> int:
        """How long the machine has been in the current mode, ns (e.g. for the sensor timeout)."""
        return self._clock.now_ns() - self._since_ns

    def allowed(self, mode: Mode) -> bool:
        """Whether a request for `mode` would be accepted now."""
        return mode in TRANSITIONS[self._mode]

    def request(self, mode: Mode, reason: str) -> bool:
        """Ask for a transition to `mode`; return whether it happened.

        An illegal transition is refused, counted in `refused` and kept in `last_refused`; a request
        for the current mode is counted in `repeated`. Neither raises (hot path).
        """
        if not isinstance(mode, Mode):
            raise ModeError(f"request() takes a Mode, got {mode!r}")
        previous = self._mode
        if mode is previous:
            self.repeated += 1
            self.last_refused = (previous, mode, reason)
            return False
        if mode not in TRANSITIONS[previous]:
            self.refused += 1
            self.last_refused = (previous, mode, reason)
            return False
        now = self._clock.now_ns()
        self._mode = mode
        self._since_ns = now
        self.reason = reason
        self.transitions += 1
        # a new message per transition (rare): a tick may change mode twice, and a sink may
        # hold the first until the tick ends (firmware/telemetry.py)
        self._msg = {"mode": mode.value, "previous": previous.value, "reason": reason}
        self._telemetry.publish(TOPIC, now, self._msg)
        if self._on_enter is not None:
            self._on_enter(mode, previous, reason)
        if self._listeners:
            tr = Transition(now, previous, mode, reason)
            for cb in self._listeners:
                cb(tr)
        return True

    def fault(self, reason: str) -> bool:
        """Go to FAULT (the executive's `on_fault` hook); return whether it happened."""
        return self.request(Mode.FAULT, reason)
