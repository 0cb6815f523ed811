"""Does a self-sustained oscillation run after the first bump? `python -m tools.analysis.cycle_check
[--set KEY=VALUE ...]`: speed-bumps to `START_S + WINDOW_S`, the plates' lateral velocity std (m/s)
and its dominant frequency, the body's roll/pitch/yaw rate std (rad/s) over the window, as JSON.

The window starts after the front-left wheel has met bump 1 (~5.3 s at 0.5 m/s): the bump is the
kick that starts the cycle where the loop is stable only at small amplitude (docs/margins.md). The
run is `tools.analysis.excite.excite_run` with a negligible excitation (1 nN), i.e. the harness's
own run without the MCAP log.
"""

from __future__ import annotations

import argparse
import json

from tools.analysis.excite import Channel, excite_run
from tools.analysis.loop_margin import design_multisine
from tools.assembly import plan_run

START_S = 6.0
PERIOD_TICKS = 250  # two periods: 1.5 s at 3 ms
NEGLIGIBLE_N = 1e-9


def cycle_check(overrides: list[str], seed: int = 1) -> dict:
    plan0 = plan_run("speed-bumps", "mpc", overrides)
    period_s = plan0.profile.period_s
    plan = plan_run("speed-bumps", "mpc", overrides, START_S + (2 * PERIOD_TICKS + 1) * period_s)
    sig = design_multisine(1, PERIOD_TICKS, 1.0 / period_s, 5.0, 120.0, [NEGLIGIBLE_N], 5, 1)
    rec = excite_run(plan, seed, [Channel(0, 1)], sig, START_S, 2)
    return {"overrides": overrides, "plate_lateral_peak_hz": rec.lateral_peak_hz,
            "plate_lateral_std_mps": rec.plate_lateral_std_mps,
            "body_rate_std_radps": rec.body_rate_std_radps, "final_mode": rec.final_mode}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--seed", type=int, default=1)
    a = p.parse_args()
    print(json.dumps(cycle_check(a.overrides, a.seed)))


if __name__ == "__main__":
    main()
