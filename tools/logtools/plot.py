"""`wheelleg log plot FILE SIGNAL... [-o OUT.png]`: time plots of log signals, decimated per pixel.

A long run has far more samples than the plot has pixel columns, so each signal is reduced to its
min/max envelope per column (``envelope``): spikes survive, drawing stays O(pixels), and the cost
is dominated by decoding the requested topics only. Matplotlib's Agg canvas, no GUI, no pyplot
global state.
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from tools.errors import LogFileError
from tools.logtools.reader import open_log
from tools.logtools.series import LogSeries, load_series
from tools.logtools.signals import Signal, expand_signals, resolve_signal

WIDTH_IN, DPI = 16.0, 100
PLOT_COLUMNS = 1400  # pixel columns of the data area of a 1600-px-wide figure


def envelope(t: np.ndarray, y: np.ndarray, buckets: int) -> tuple[np.ndarray, np.ndarray]:
    """Min/max envelope of `y` (1-D, over sorted `t`) in `buckets` equal time buckets.

    Returns points (t_b, min_b), (t_b, max_b) interleaved, in bucket order; NaNs are ignored
    within a bucket. Inputs with no more than 2·buckets samples come back unchanged.
    """
    n = len(t)
    if n <= 2 * buckets or n == 0:
        return t, y
    span = float(t[-1] - t[0]) or 1.0
    idx = np.minimum(((t - t[0]) / span * buckets).astype(np.int64), buckets - 1)
    starts = np.flatnonzero(np.r_[True, np.diff(idx) != 0])
    lo = np.fmin.reduceat(y, starts)
    hi = np.fmax.reduceat(y, starts)
    tb = t[starts]
    return np.repeat(tb, 2), np.column_stack([lo, hi]).ravel()


def _columns(sig: Signal, values: np.ndarray) -> list[tuple[str, np.ndarray]]:
    if values.dtype.kind in "US":
        raise LogFileError(f"signal '{sig.text}' is text, not a number")
    v = values.astype(float) if values.dtype.kind in "biu" else values
    if v.ndim == 1:
        return [(sig.text, v)]
    flat = v.reshape(len(v), -1)
    return [(f"{sig.text}.{j}", flat[:, j]) for j in range(flat.shape[1])]


def plot_series(
    series: LogSeries,
    signals: Sequence[Signal],
    out: str | Path,
    *,
    origin_ns: int = 0,
    title: str = "",
) -> Path:
    """Draw each signal in its own panel (shared time axis, s from `origin_ns`) into `out`."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    out = Path(out)
    fig = Figure(figsize=(WIDTH_IN, 2.2 * len(signals) + 0.8), dpi=DPI)
    FigureCanvasAgg(fig)
    axes = fig.subplots(len(signals), 1, sharex=True, squeeze=False)[:, 0]
    for ax, sig in zip(axes, signals, strict=True):
        t = series.t_s(sig.topic, origin_ns)
        for label, y in _columns(sig, series.field(sig.topic, sig.path)):
            tx, yx = envelope(t, y, PLOT_COLUMNS)
            ax.plot(tx, yx, linewidth=0.8, label=label)
        ax.set_ylabel(sig.path, fontsize=8)
        ax.set_title(f"{sig.text}  {sig.description}".strip(), fontsize=8, loc="left")
        ax.grid(True, alpha=0.3)
        if len(ax.get_lines()) > 1:
            ax.legend(fontsize=7, loc="upper right")
    axes[-1].set_xlabel("log time [s]")
    if title:
        fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    try:
        fig.savefig(out)
    except OSError as e:
        raise LogFileError(f"{out}: cannot write the plot: {e.strerror or e}") from e
    return out


def plot_log(path: str | Path, signal_texts: Sequence[str], out: str | Path) -> tuple[Path, int]:
    """Resolve `signal_texts` in the log at `path`, plot them into `out`; (out, samples read)."""
    with open_log(path) as log:
        topics = log.topics()
        signals = [resolve_signal(s, topics, str(path))
                   for s in expand_signals(list(signal_texts), topics)]
        origin = log.time_range()[0] - log.sim_epoch_ns()  # series times are sim time
        scenario = log.run_metadata().get("scenario", "")
    series = load_series(path, [s.topic for s in signals])
    for s in signals:
        series.field(s.topic, s.path)  # a field that exists in the schema but not in the data
    title = f"{Path(path).name}" + (f" — scenario {scenario}" if scenario else "")
    out_path = plot_series(series, signals, out, origin_ns=origin, title=title)
    return out_path, sum(series.count(t) for t in {s.topic for s in signals})


HELP = "plot signals (topic.field[.index]) against log time into a PNG"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("file", metavar="FILE", help="MCAP log")
    p.add_argument("signals", nargs="+", metavar="SIGNAL",
                   help="topic.field[.index], e.g. /plant/truth.body_pose.2 (no index: all); "
                        "the topic may be a glob: /fw/leg*/control.f_target")
    p.add_argument("-o", "--output", metavar="OUT.png",
                   help="image to write (default: FILE with .png next to it)")


def run(args: argparse.Namespace) -> int:
    out = Path(args.output) if args.output else Path(args.file).with_suffix(".png")
    path, samples = plot_log(args.file, args.signals, out)
    print(f"{path}: {len(args.signals)} signals, {samples} messages")
    return 0
