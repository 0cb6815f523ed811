"""PNG figures matching the paper's Figs. 4-8 and 10-12, drawn from the reproduce run logs."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from tools.logtools.series import load_series
from tools.scenarios.speed_bumps import LEG_NAMES

TRUTH = "/plant/truth"
NEUTRAL_Z = -0.976


def _truth(path: str):
    s = load_series(path, [TRUTH, "/fw/leg0/control"])
    return s, s.t_s(TRUTH)


def _finish(ax, **labels) -> None:
    """Axis labels/title, legend and the light grid every figure uses."""
    ax.set(**labels)
    ax.legend()
    ax.grid(alpha=0.3)


def _save(fig, out: Path) -> Path:
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def _step_fig(logs, keys, labels, title, out) -> Path | None:
    have = [(k, lab) for k, lab in zip(keys, labels, strict=True) if k in logs]
    if not have:
        return None
    fig, ax = plt.subplots(figsize=(7, 4))
    for k, lab in have:
        s, t = _truth(logs[k])
        ax.plot(t, s.field(TRUTH, "legs.*.plate_pose")[:, 0, 0] * 1e3, label=lab)
    s, t = _truth(logs[have[0][0]])
    ax.plot(
        s.t_s("/fw/leg0/control"),
        s.field("/fw/leg0/control", "ref")[:, 0] * 1e3,
        "k--",
        lw=0.8,
        label="reference (shaped step)",
    )
    _finish(ax, xlabel="time [s]", ylabel="plate X [mm]", title=title)
    return _save(fig, out)


def _attitude(ax, s, t) -> None:
    pose = s.field(TRUTH, "body_pose")
    ax.plot(t, np.degrees(pose[:, 4]), label="pitch")
    ax.plot(t, np.degrees(pose[:, 3]), label="roll")


def _forces(ax, s, t) -> None:
    f = s.field(TRUTH, "support_n")
    for i, name in enumerate(LEG_NAMES):
        ax.plot(t, f[:, i], label=name, lw=0.8)


def _per_run(runs: dict[str, str], draw, ylabel: str, title: str, out: Path) -> Path:
    """One panel per speed-bump run (keys bumps_<impedance>), `draw(ax, series, t)` in each."""
    fig, axes = plt.subplots(len(runs), 1, figsize=(8, 3 * len(runs)), squeeze=False)
    for ax, (k, path) in zip(axes[:, 0], runs.items(), strict=True):
        s = load_series(path, [TRUTH])
        draw(ax, s, s.t_s(TRUTH))
        ax.set(ylabel=ylabel, title=f"{title}, impedance {k[6:]}")
        ax.legend(ncol=4)
        ax.grid(alpha=0.3)
    axes[-1, 0].set_xlabel("time [s]")
    return _save(fig, out)


def _fig4(logs, out_dir: Path) -> Path | None:
    return _step_fig(logs, ["step_np3", "step_np5", "step_np10"], ["Np=3", "Np=5", "Np=10"],
                     "Fig. 4: step response for different Np (Nc=2)", out_dir / "fig4_step_np.png")


def _fig5(logs, out_dir: Path) -> Path | None:
    return _step_fig(logs, ["step_nc1", "step_nc2", "step_nc4"], ["Nc=1", "Nc=2", "Nc=4"],
                     "Fig. 5: step response for different Nc (Np=5)", out_dir / "fig5_step_nc.png")


def _reference(ax, s) -> None:
    ax.plot(s.t_s("/fw/leg0/control"), s.field("/fw/leg0/control", "ref")[:, 4], "k--", lw=0.8,
            label="reference")


def _fig6(logs, out_dir: Path) -> Path | None:
    sines = [k for k in logs if k.startswith("sine_p")]
    if not sines:
        return None
    fig, ax = plt.subplots(figsize=(7, 4))
    for k in sorted(sines):
        s, t = _truth(logs[k])
        ax.plot(t, s.field(TRUTH, "legs.*.plate_pose")[:, 0, 4], label=f"P={k[6:]}")
    _reference(ax, s)
    _finish(ax, xlabel="time [s]", ylabel="pitch [rad]",
            title="Fig. 6: 2 Hz sine response for different G/s gains P")
    return _save(fig, out_dir / "fig6_sine_gs.png")


def _fig7(logs, out_dir: Path) -> Path | None:
    if "bezier_mpc" not in logs:
        return None
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 4))
    for k, lab in (("bezier_mpc", "MPC"), ("bezier_pi", "PI")):
        if k not in logs:
            continue
        s, t = _truth(logs[k])
        p = s.field(TRUTH, "legs.*.plate_pose")[:, 0, :]
        ref = s.field("/fw/leg0/control", "ref")
        a1.plot(p[:, 0] * 1e3, (p[:, 2] - NEUTRAL_Z) * 1e3, label=lab)
        n = min(len(ref), len(p))
        a2.plot(t[:n], np.linalg.norm(p[:n, :3] - ref[:n, :3], axis=1) * 1e3, label=lab)
    a1.plot(ref[:, 0] * 1e3, (ref[:, 2] - NEUTRAL_Z) * 1e3, "k--", lw=0.8, label="reference")
    a1.set(xlabel="X [mm]", ylabel="Z above neutral [mm]", title="Fig. 7a: Bezier swing")
    a2.set(xlabel="time [s]", ylabel="|position error| [mm]", title="Fig. 7b: MPC vs PI")
    for a in (a1, a2):
        a.legend()
        a.grid(alpha=0.3)
    return _save(fig, out_dir / "fig7_bezier.png")


def _fig8(logs, out_dir: Path) -> Path | None:
    if not any(k.startswith("att_") for k in logs):
        return None
    fig, axes = plt.subplots(3, 1, figsize=(8, 8))
    for ax, f in zip(axes, (1, 2, 4), strict=True):
        s = None
        for ctrl in ("mpc", "pi"):
            k = f"att_{ctrl}_{f}"
            if k in logs:
                s, t = _truth(logs[k])
                ax.plot(t, s.field(TRUTH, "legs.*.plate_pose")[:, 0, 4], label=ctrl.upper())
        if s is not None:
            _reference(ax, s)
        ax.set(ylabel="pitch [rad]", title=f"Fig. 8: {f} Hz")
        ax.legend(loc="upper right")
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("time [s]")
    return _save(fig, out_dir / "fig8_attitude.png")


def _fig10_11(logs, out_dir: Path) -> list[Path]:
    bumps = {k: logs[k] for k in ("bumps_constant", "bumps_adaptive", "bumps_off") if k in logs}
    if not bumps:
        return []
    return [
        _per_run(bumps, _attitude, "deg", "Fig. 10: trunk attitude",
                 out_dir / "fig10_attitude.png"),
        _per_run(bumps, _forces, "support force [N]", "Fig. 11: forces",
                 out_dir / "fig11_forces.png"),
    ]


def _fig12(logs, out_dir: Path) -> Path | None:
    if "bumps_adaptive" not in logs:
        return None
    s = load_series(logs["bumps_adaptive"], [TRUTH])
    t = s.t_s(TRUTH)
    z = s.field(TRUTH, "legs.*.plate_pose")[:, :, 2]
    fig, ax = plt.subplots(figsize=(8, 3.5))
    for i, name in ((0, "LF"), (1, "LH")):
        ax.plot(t, (z[0, i] - z[:, i]) * 100, label=name)
    _finish(ax, xlabel="time [s]", ylabel="Z elongation [cm]",
            title="Fig. 12: Z elongation of the controlled legs (adaptive)")
    return _save(fig, out_dir / "fig12_elongation.png")


def draw_figures(logs: dict[str, str], out_dir: Path) -> list[Path]:
    """The paper's Figs. 4-8 and 10-12 from the runs' logs (those whose runs are there)."""
    out = [f(logs, out_dir) for f in (_fig4, _fig5, _fig6, _fig7, _fig8)]
    out += [*_fig10_11(logs, out_dir), _fig12(logs, out_dir)]
    return [p for p in out if p is not None]
