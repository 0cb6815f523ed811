"""Parameters of the firmware application itself: task budgets and the supervisor's thresholds.

Budgets are fractions of the control period (so one table fits both the 3 ms `hardware` and the
0.5 ms `paper-sim` profiles) and are checked by the executive at boot (`validate_schedule`).
"""

from __future__ import annotations

from dataclasses import dataclass

from hal.config import Table


@dataclass(frozen=True)
class BudgetParams:
    """`[executive]`: per-task budgets as fractions of the period, and the utilisation bound."""

    fractions: dict[str, float]
    utilisation: float
    period_ns: int = 0

    @classmethod
    def from_table(cls, t: Table) -> BudgetParams:
        names = ("sync", "hal_rx", "attitude", "estimate", "supervise", "control", "hal_tx",
                 "safe_stop", "telemetry")
        fr = {n: t.float(f"{n}_budget", "period", positive=True, max=1.0) for n in names}
        util = t.float("utilisation", "-", positive=True, max=1.0)
        t.done()
        return cls(fr, util)

    def ns(self, task: str, period_ns: int) -> int:
        return max(1, round(self.fractions[task] * period_ns))


@dataclass(frozen=True)
class SupervisorParams:
    """`[supervisor]`: when the mode logic declares a fault, and the HAL telemetry rate."""

    wait_sensors_timeout_ns: int
    fk_fault_cycles: int
    fallback_fault_cycles: int
    hal_telemetry_every: int

    @classmethod
    def from_table(cls, t: Table) -> SupervisorParams:
        p = cls(
            wait_sensors_timeout_ns=round(
                t.float("wait_sensors_timeout_s", "s", positive=True) * 1e9
            ),
            fk_fault_cycles=t.int("fk_fault_cycles", "cycles", min=1),
            fallback_fault_cycles=t.int("fallback_fault_cycles", "cycles", min=1),
            hal_telemetry_every=t.int("hal_telemetry_every", "cycles", min=1),
        )
        t.done()
        return p
