"""`wheelleg sweep report RESULTS`: plots of a sweep's table and one Markdown page embedding them.

Per metric one PNG: a box plot with the points strewn over it for every grid axis (terrain
included), and the metric against every random axis (scatter); points whose run ended in a
terminal mode (FAULT, SAFE) are drawn in red. With exactly two grid axes, a heat map of the
metric's median per grid cell. `report.md` lists the counts, the pass criteria and fraction, the
per-metric summary with each worst point's command, every point that does not pass with why (its
stopped mission, each missed criterion and its value), the failed points, and the images.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from tools.errors import UsageError
from tools.sweep.criteria import (
    TERMINAL_MODES,
    Criterion,
    misses,
    parse_criterion,
    pass_fraction,
    passes,
)
from tools.sweep.settings import settings
from tools.sweep.summary import finite, summarize
from tools.sweep.table import read_table


@dataclass
class SweepReport:
    page: Path
    pngs: list[Path] = field(default_factory=list)
    criteria: list[str] = field(default_factory=list)
    n: int = 0
    passed: int = 0
    pass_fraction: float = float("nan")

    def ok(self, min_pass: float) -> bool:
        """True without criteria, else when the pass fraction reaches `min_pass`."""
        return not self.criteria or self.pass_fraction >= min_pass

    def as_json(self) -> dict[str, Any]:
        """The report as one JSON object (`--json`)."""
        return {
            "page": str(self.page),
            "pngs": [str(p) for p in self.pngs],
            "criteria": self.criteria,
            "pass_fraction": self.pass_fraction,
            "passed": self.passed,
            "points": self.n,
        }


def write_report(
    results: Path,
    out_dir: Path | None = None,
    *,
    criteria: Sequence[str] | None = None,
    metrics: Sequence[str] | None = None,
) -> SweepReport:
    """Draw the plots and write the page; criteria default to the ones stored with the table."""
    rows, meta = read_table(results)
    known = [*meta["metrics"], *meta["figures"]]
    texts = criteria if criteria is not None else meta["criteria"]
    crit = [parse_criterion(c, known) for c in texts]
    chosen = list(metrics) if metrics else list(meta["metrics"])
    for m in chosen:
        if m not in known:
            raise UsageError(f"--metric {m}: not in the results (metrics: {', '.join(known)})")
    ok = [r for r in rows if r["status"] == "ok"]
    chosen = [m for m in chosen if any(finite(r.get(m)) for r in ok)]
    out = out_dir or results.with_name(f"{results.stem}_report")
    out.mkdir(parents=True, exist_ok=True)
    rep = SweepReport(page=out / "report.md", criteria=[str(c) for c in crit], n=len(rows))
    for m in chosen:
        rep.pngs.append(_metric_png(ok, meta, m, out))
        if len(meta["grid"]) == 2:
            rep.pngs.append(_heat_png(ok, meta, m, out))
    if crit:
        rep.passed = sum(passes(r, crit) for r in rows)
        rep.pass_fraction = pass_fraction(rows, crit)
    rep.page.write_text(_page(rows, meta, chosen, crit, rep, out))
    return rep


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _safe(name: str) -> str:
    return "".join(c if c.isalnum() or c in "-_" else "_" for c in name)


def _categories(rows: list[dict[str, Any]], axis: str) -> list[Any]:
    return list(dict.fromkeys(r.get(axis) for r in rows))


def _bad(r: dict[str, Any]) -> bool:
    return r.get("final_mode") in TERMINAL_MODES


def _metric_png(rows: list[dict[str, Any]], meta: dict[str, Any], metric: str, out: Path) -> Path:
    plt = _plt()
    s = settings()
    axes = [("grid", a) for a in meta["grid"]] + [("random", a) for a in meta["random"]]
    if not axes:
        axes = [("grid", "replicate")]
    ncol = min(len(axes), s.max_columns)
    nrow = -(-len(axes) // ncol)
    fig, panels = plt.subplots(
        nrow, ncol, figsize=(3.6 * ncol + 0.6, 3.2 * nrow + 0.3), squeeze=False
    )
    for ax in panels.flat[len(axes):]:
        ax.set_visible(False)
    rng = np.random.default_rng(0)  # jitter only: the same picture every time
    for ax, (kind, name) in zip(panels.flat, axes, strict=False):
        pts = [r for r in rows if finite(r.get(metric))]
        y = np.array([float(r[metric]) for r in pts])
        bad = np.array([_bad(r) for r in pts], dtype=bool)
        if kind == "grid":
            cats = _categories(rows, name)
            idx = {c: i for i, c in enumerate(cats)}
            xi = np.array([idx[r.get(name)] for r in pts], dtype=float)
            groups = [y[xi == i] for i in range(len(cats))]
            ax.boxplot(
                [g if g.size else [np.nan] for g in groups], positions=range(len(cats)),
                widths=0.5, showfliers=False,
            )
            xj = xi + rng.uniform(-s.jitter, s.jitter, xi.size)
            ax.scatter(xj[~bad], y[~bad], s=10, alpha=0.6, color="C0")
            ax.scatter(xj[bad], y[bad], s=14, color="red", label="FAULT/SAFE")
            ax.set_xticks(range(len(cats)), [_label(c) for c in cats], rotation=20, fontsize=7)
        else:
            x = np.array([float(r[name]) for r in pts])
            ax.scatter(x[~bad], y[~bad], s=10, alpha=0.7, color="C0")
            ax.scatter(x[bad], y[bad], s=14, color="red", label="FAULT/SAFE")
            apply = meta.get("apply", {}).get(name, "value")
            if apply != "value":
                name = f"{name} ({'x nominal' if apply == 'scale' else '+ nominal'})"
        ax.set_xlabel(name, fontsize=8)
        ax.set_ylabel(metric, fontsize=8)
        ax.grid(alpha=0.3)
    fig.suptitle(f"{meta['name']}: {metric}", fontsize=9)
    fig.tight_layout()
    path = out / f"{_safe(metric)}.png"
    fig.savefig(path, dpi=s.dpi)
    plt.close(fig)
    return path


def _heat_png(rows: list[dict[str, Any]], meta: dict[str, Any], metric: str, out: Path) -> Path:
    plt = _plt()
    a, b = meta["grid"]
    ca, cb = _categories(rows, a), _categories(rows, b)
    grid = np.full((len(cb), len(ca)), np.nan)
    for i, vb in enumerate(cb):
        for j, va in enumerate(ca):
            y = [float(r[metric]) for r in rows if r.get(a) == va and r.get(b) == vb
                 and finite(r.get(metric))]
            if y:
                grid[i, j] = float(np.median(y))
    fig, ax = plt.subplots(figsize=(1.2 * len(ca) + 2.5, 0.8 * len(cb) + 2.0))
    im = ax.imshow(grid, cmap="viridis", aspect="auto", origin="lower")
    for i in range(len(cb)):
        for j in range(len(ca)):
            if np.isfinite(grid[i, j]):
                ax.text(j, i, f"{grid[i, j]:.3g}", ha="center", va="center", color="w", fontsize=7)
    ax.set_xticks(range(len(ca)), [_label(c) for c in ca], fontsize=7)
    ax.set_yticks(range(len(cb)), [_label(c) for c in cb], fontsize=7)
    ax.set_xlabel(a, fontsize=8)
    ax.set_ylabel(b, fontsize=8)
    fig.colorbar(im, ax=ax, label=f"median {metric}")
    fig.tight_layout()
    path = out / f"{_safe(metric)}_heatmap.png"
    fig.savefig(path, dpi=settings().dpi)
    plt.close(fig)
    return path


def _label(v: Any) -> str:
    s = f"{v:.4g}" if isinstance(v, float) else str(v)
    s = s.rsplit("/", 1)[-1]  # a terrain file by its name
    return s if len(s) <= 24 else "…" + s[-23:]


def _page(
    rows: list[dict[str, Any]],
    meta: dict[str, Any],
    metrics: list[str],
    crit: list[Criterion],
    rep: SweepReport,
    out: Path,
) -> str:
    ok = [r for r in rows if r["status"] == "ok"]
    modes: dict[str, int] = {}
    for r in ok:
        modes[str(r.get("final_mode"))] = modes.get(str(r.get("final_mode")), 0) + 1
    lines = [
        f"# Sweep `{meta['name']}`: {meta['scenario']}",
        "",
        f"Spec `{meta['spec']}`; {len(rows)} points, {len(ok)} finished, "
        f"{len(rows) - len(ok)} failed; final modes: "
        + (", ".join(f"{k} {v}" for k, v in sorted(modes.items())) or "-")
        + ".",
        f"Grid axes: {', '.join(meta['grid']) or '-'}; random axes: "
        f"{', '.join(meta['random']) or '-'}.",
        "",
    ]
    if crit:
        lines += [
            f"**Pass** ({' and '.join(map(str, crit))}): {rep.passed} of {rep.n} points = "
            f"{rep.pass_fraction:.1%} (a failed run or one ending in FAULT/SAFE does not pass).",
            "",
        ]
    sums = summarize(rows, metrics, crit)
    if sums:
        lines += [
            "| metric | n | median | p5 | p95 | worst | worst point alone |",
            "|---|---|---|---|---|---|---|",
        ]
        for s in sums:
            lines.append(
                f"| {s.metric} | {s.n} | {s.median:.4g} | {s.p5:.4g} | {s.p95:.4g} | "
                f"{s.worst:.4g} (point {s.worst_point}) | `{s.worst_command}` |"
            )
        lines.append("")
    lines += _not_passing(rows, meta, crit)
    failed = [r for r in rows if r["status"] != "ok"]
    if failed:
        lines += ["## Failed points", ""]
        lines += [f"- point {r['point']}: {r['error']} — `{r['command']}`" for r in failed]
        lines.append("")
    lines += ["## Plots", ""]
    for p in rep.pngs:
        lines += [f"![{p.stem}]({p.relative_to(out).as_posix()})", ""]
    return "\n".join(lines)


def _not_passing(rows: list[dict[str, Any]], meta: dict[str, Any], crit: list[Criterion]
                 ) -> list[str]:
    """The page's table of finished points that do not pass, with why."""
    bad = [(r, misses(r, crit)) for r in rows if r["status"] == "ok"] if crit else []
    bad = [(r, why) for r, why in bad if why]
    if not bad:
        return []
    skip = {"replicate", *meta.get("one_at_a_time", [])}  # one at a time: `factor` names it
    axes = [a for a in meta["axes"] if a not in skip]
    lines = ["## Points that do not pass", "", "| point | " + " | ".join(axes) + " | why |",
             "|---|" + "---|" * len(axes) + "---|"]
    for r, why in sorted(bad, key=lambda b: b[0]["point"]):
        cells = " | ".join(_label(r.get(a)) for a in axes)
        lines.append(f"| {r['point']} | {cells} | {'; '.join(why)} |")
    return [*lines, ""]
