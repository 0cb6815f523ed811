"""`wheelleg log report FILE [--json] [-o DIR]`: the scenario's metrics, recomputed from the log.

The scenario name comes from the ``run`` metadata; its metric function (registered in
`tools.metrics`) gets a `LogSeries` of the topics it asked for. An unregistered scenario gets the
generic report: durations, message counts and rates per topic (from the summary), mode
transitions. The key signals go into ``DIR/<log stem>_report.png``. If the log carries the
``/run/summary`` the run printed, the report says whether the recomputed metrics agree with it.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path
from typing import Any

from tools import metrics
from tools.errors import LogFileError
from tools.logtools.cat import flatten
from tools.logtools.plot import plot_series
from tools.logtools.reader import LogReader, open_log
from tools.logtools.schema import array, object_schema, schema_of, string
from tools.logtools.series import load_series
from tools.logtools.signals import resolve_signal
from tools.output import print_json, to_jsonable

HELP = "recompute the scenario's metrics from the log, plot its key signals"
SUMMARY_TOPIC = "/run/summary"


def summary_message(metrics: dict[str, Any]) -> dict[str, Any]:
    """The `/run/summary` message of a run's metrics: a metric that is not defined for the run
    (``None``) is left out and named in ``undefined`` (dotted path), so every field has one type.
    """
    undefined: list[str] = []

    def keep(d: dict[str, Any], prefix: str) -> dict[str, Any]:
        out = {}
        for k, v in d.items():
            if v is None:
                undefined.append(prefix + str(k))
            else:
                out[str(k)] = keep(v, f"{prefix}{k}.") if isinstance(v, dict) else v
        return out

    msg = keep(to_jsonable(metrics), "")
    msg["undefined"] = undefined
    return msg


def summary_schema(summary: dict[str, Any]) -> dict[str, Any]:
    """The JSON Schema of one `summary_message`, every metric declared (viewers need that).

    The metric names are the scenario's, known once the run has ended, so the schema is derived
    from the message itself (`schema_of`); the recorder registers the channel then.
    """
    fields = {str(k): schema_of(v) for k, v in summary.items()}
    if "undefined" in fields:
        fields["undefined"] = array(string(), None, "metrics not defined for this run")
    return object_schema(fields, title="run summary: the metrics the run printed")


def generic_metrics(log: LogReader) -> dict[str, Any]:
    """Durations and counts, from the summary (plus the few /fw/mode messages)."""
    t0, t1 = log.time_range()
    duration = (t1 - t0) * 1e-9
    st = log.statistics
    counts = st.channel_message_counts if st is not None else {}
    per_topic = {
        ch.topic: {
            "messages": counts.get(cid, 0),
            "rate_hz": _rate(counts.get(cid, 0), duration),
        }
        for cid, ch in sorted(log.channels.items())
    }
    out: dict[str, Any] = {
        "duration_s": duration,
        "messages": st.message_count if st is not None else None,
        "can_frames": sum(v["messages"] for t, v in per_topic.items() if t.startswith("/can/")),
        "topics": per_topic,
    }
    if "/fw/mode" in log.topics():
        out["mode_transitions"] = [
            [(t - t0) * 1e-9, m.get("mode")] for _, t, m in log.decoded(["/fw/mode"])
        ]
    return out


def _recorded_summary(log: LogReader) -> dict[str, Any] | None:
    if SUMMARY_TOPIC not in log.topics():
        return None
    last = None
    for _, _, msg in log.decoded([SUMMARY_TOPIC]):
        last = msg
    return None if last is None else metrics_of_summary(last)


def metrics_of_summary(msg: dict[str, Any]) -> dict[str, Any]:
    """The metrics a `summary_message` was made from (undefined ones back as ``None``)."""
    out = {k: v for k, v in msg.items() if k != "undefined"}
    for path in msg.get("undefined", []):
        *parents, leaf = path.split(".")
        node = out
        for p in parents:
            node = node.setdefault(p, {})
        node[leaf] = None
    return out


def _disagreements(recomputed: dict[str, Any], recorded: dict[str, Any]) -> list[str]:
    a: dict[str, Any] = {}
    b: dict[str, Any] = {}
    flatten(to_jsonable(recomputed), "", a)
    flatten(recorded, "", b)
    out = []
    for k in sorted(a.keys() & b.keys()):
        x, y = a[k], b[k]
        same = x == y or (
            isinstance(x, float) and isinstance(y, float) and math.isclose(x, y, rel_tol=1e-12)
        )
        if not same:
            out.append(k)
    return out


def compute_report(path: str | Path) -> dict[str, Any]:
    """The report of the log at `path` (what `report --json` prints, without the PNG)."""
    with open_log(path) as log:
        meta = log.run_metadata()
        scenario = meta.get("scenario", "")
        reg = metrics.lookup(scenario) if scenario else None
        recorded = _recorded_summary(log)
        topics = log.topics()
        if reg is None:
            values = generic_metrics(log)
            wanted = [
                s for s in metrics.GENERIC_KEY_SIGNALS if any(s.startswith(t + ".") for t in topics)
            ]
        else:
            wanted = list(reg.key_signals)
        signals = [resolve_signal(s, topics, str(path)) for s in wanted]
        origin, _ = log.time_range()
    if reg is not None:
        series = load_series(path, reg.topics if reg.topics is not None else list(topics))
        values = reg.fn(series, dict(meta))
        if not isinstance(values, dict):
            kind = type(values).__name__
            raise LogFileError(f"metrics of '{scenario}' returned a {kind}, not a dict")
    report: dict[str, Any] = {
        "file": str(path),
        "scenario": scenario,
        "kind": "scenario" if reg is not None else "generic",
        "metrics": to_jsonable(values),
        "key_signals": [s.text for s in signals],
        "_signals": signals,
        "_origin": origin,
    }
    if recorded is not None:
        report["recorded_summary"] = recorded
        if reg is not None:
            report["disagreements"] = _disagreements(values, recorded)
    return report


def write_png(path: str | Path, report: dict[str, Any], out_dir: str | Path) -> Path | None:
    """Plot the report's key signals into `out_dir`; None when there are none."""
    signals = report["_signals"]
    if not signals:
        return None
    out_dir = Path(out_dir)
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise LogFileError(f"{out_dir}: cannot create: {e.strerror}") from e
    series = load_series(path, list(dict.fromkeys(s.topic for s in signals)))
    out = out_dir / f"{Path(path).stem}_report.png"
    title = f"{Path(path).name} — {report['scenario'] or 'unknown scenario'}"
    return plot_series(series, signals, out, origin_ns=report["_origin"], title=title)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("file", metavar="FILE", help="MCAP log")
    p.add_argument("-o", "--output-dir", metavar="DIR",
                   help="where the PNG goes (default: the log's folder)")
    p.add_argument("--no-plot", action="store_true", help="skip the PNG")
    p.add_argument("--json", action="store_true", help="print one JSON object as the last line")


def run(args: argparse.Namespace) -> int:
    report = compute_report(args.file)
    png = None
    if not args.no_plot:
        png = write_png(args.file, report, args.output_dir or Path(args.file).parent)
    kind = "registered metrics" if report["kind"] == "scenario" else "generic report"
    print(f"{args.file}: scenario '{report['scenario'] or '?'}' ({kind})")
    flat: dict[str, Any] = {}
    flatten(report["metrics"], "", flat)
    for k, v in flat.items():
        print(f"  {k}: {v:.6g}" if isinstance(v, float) else f"  {k}: {v}")
    if "disagreements" in report:
        bad = report["disagreements"]
        print("recorded /run/summary: " + ("agrees" if not bad else f"differs in {', '.join(bad)}"))
    print(f"plot: {png}" if png else "plot: none (no key signals in this log)")
    if args.json:
        out = {k: v for k, v in report.items() if not k.startswith("_")}
        out["png"] = str(png) if png else None
        print_json(out)
    return 0


def _rate(n: int, duration_s: float) -> float | None:
    """Messages per second over the log's span (n - 1 intervals for n messages)."""
    return (n - 1) / duration_s if duration_s > 0 and n > 1 else None
