"""`wheelleg log compare A B`: metrics side by side, then the first difference of the two streams.

The streams are compared message by message in file order (the recorder's order, which a
deterministic run reproduces): topic, log_time, then the decoded message, field by field. Fields a
channel marks nondeterministic (``wheelleg.nondeterministic`` metadata, in either file) are
dropped before comparing, and a wholly nondeterministic topic (``*``) is left out of the stream.
Raw bytes are compared first, so identical runs cost one decompression per chunk and no decoding.
Exit status: 0 identical, 1 different (like cmp).
"""

from __future__ import annotations

import argparse
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from tools.logtools.cat import flatten
from tools.logtools.reader import ChannelInfo, LogReader, decode_message, open_log
from tools.logtools.report import SUMMARY_TOPIC, compute_report, metrics_of_summary
from tools.output import print_json, to_jsonable

HELP = "compare two logs: metrics side by side and the first differing message"


@dataclass(frozen=True)
class Difference:
    """Where two streams part: message number (0-based), topic, log time and field path."""

    index: int
    topic: str
    log_time_ns: int
    field: str
    a: Any
    b: Any


def field_difference(a: Any, b: Any, prefix: str = "") -> tuple[str, Any, Any] | None:
    """The first path (``pose.2``) where `a` and `b` differ, with both values; None if equal."""
    if isinstance(a, dict) and isinstance(b, dict):
        for k in list(a) + [k for k in b if k not in a]:
            path = f"{prefix}.{k}" if prefix else str(k)
            if k not in a or k not in b:
                return path, a.get(k, "<missing>"), b.get(k, "<missing>")
            d = field_difference(a[k], b[k], path)
            if d:
                return d
        return None
    if isinstance(a, list) and isinstance(b, list):
        for i, (x, y) in enumerate(zip(a, b, strict=False)):
            d = field_difference(x, y, f"{prefix}.{i}" if prefix else str(i))
            if d:
                return d
        if len(a) != len(b):
            return f"{prefix}.length" if prefix else "length", len(a), len(b)
        return None
    if a == b and type(a) is type(b):
        return None
    return prefix or "<message>", a, b


def _ignored(a: LogReader, b: LogReader) -> dict[str, frozenset[str]]:
    out: dict[str, frozenset[str]] = {}
    for log in (a, b):
        for ch in log.channels.values():
            out[ch.topic] = out.get(ch.topic, frozenset()) | ch.nondeterministic
    return out


def _stream(log: LogReader, skip: set[str]) -> Iterator[tuple[ChannelInfo, int, bytes]]:
    for ch, t, _, data in log.messages():
        if ch.topic not in skip:
            yield ch, t, data


def first_difference(path_a: str | Path, path_b: str | Path) -> tuple[Difference | None, int, dict]:
    """(first Difference or None, messages compared, {topic: ignored fields})."""
    with open_log(path_a) as la, open_log(path_b) as lb:
        ignored = {t: f for t, f in _ignored(la, lb).items() if f}
        skip = {t for t, f in ignored.items() if "*" in f}
        ia, ib = _stream(la, skip), _stream(lb, skip)
        end = (None, None, None)
        i = 0
        while True:
            cha, ta, da = next(ia, end)
            chb, tb, db = next(ib, end)
            if cha is None and chb is None:
                return None, i, ignored
            if cha is None or chb is None:
                ch, t = (chb, tb) if cha is None else (cha, ta)
                a = "<end of stream>" if cha is None else f"{cha.topic} message"
                b = "<end of stream>" if chb is None else f"{chb.topic} message"
                return Difference(i, ch.topic, t, "<stream length>", a, b), i, ignored
            if cha.topic != chb.topic:
                return Difference(i, cha.topic, ta, "<topic>", cha.topic, chb.topic), i, ignored
            if ta != tb:
                return Difference(i, cha.topic, ta, "<log_time_ns>", ta, tb), i, ignored
            if da != db:
                ma, mb = decode_message(cha, da), decode_message(chb, db)
                for f in ignored.get(cha.topic, ()):
                    ma.pop(f, None)
                    mb.pop(f, None)
                d = field_difference(ma, mb)
                if d is not None:
                    return Difference(i, cha.topic, ta, d[0], d[1], d[2]), i, ignored
            i += 1


def metrics_of(path: str | Path) -> tuple[str, dict[str, Any]]:
    """("recorded" | "recomputed", metrics): the log's /run/summary, else recomputed."""
    with open_log(path) as log:
        if SUMMARY_TOPIC in log.topics():
            last: dict[str, Any] = {}
            for _, _, msg in log.decoded([SUMMARY_TOPIC]):
                last = msg
            return "recorded", metrics_of_summary(last)
    return "recomputed", to_jsonable(compute_report(path)["metrics"])


def compare(path_a: str | Path, path_b: str | Path) -> dict[str, Any]:
    """Everything `compare` prints, as a dict."""
    src_a, ma = metrics_of(path_a)
    src_b, mb = metrics_of(path_b)
    fa: dict[str, Any] = {}
    fb: dict[str, Any] = {}
    flatten(ma, "", fa)
    flatten(mb, "", fb)
    rows = [[k, fa.get(k), fb.get(k), fa.get(k) != fb.get(k)] for k in dict.fromkeys([*fa, *fb])]
    diff, n, ignored = first_difference(path_a, path_b)
    return {
        "a": str(path_a),
        "b": str(path_b),
        "metrics_source": [src_a, src_b],
        "metrics": rows,
        "identical": diff is None,
        "compared_messages": n,
        "ignored": {t: sorted(f) for t, f in sorted(ignored.items())},
        "difference": None if diff is None else diff.__dict__,
    }


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("a", metavar="A", help="first MCAP log")
    p.add_argument("b", metavar="B", help="second MCAP log")
    p.add_argument("--json", action="store_true", help="print one JSON object as the last line")


def _fmt(v: Any) -> str:
    return f"{v:.6g}" if isinstance(v, float) else str(v)


def run(args: argparse.Namespace) -> int:
    res = compare(args.a, args.b)
    print(f"metrics ({res['metrics_source'][0]} | {res['metrics_source'][1]}):")
    width = max((len(r[0]) for r in res["metrics"]), default=6)
    for key, va, vb, differs in res["metrics"]:
        print(f"  {key:<{width}}  {_fmt(va):>14}  {_fmt(vb):>14}{'  *' if differs else ''}")
    ign = ", ".join(f"{t}.{f}" for t, fs in res["ignored"].items() for f in fs) or "nothing"
    d = res["difference"]
    if d is None:
        print(f"streams: identical ({res['compared_messages']} messages; ignored: {ign})")
    else:
        print(
            f"streams: first difference at message {d['index']}: {d['topic']} "
            f"at log_time {d['log_time_ns']} ns, field {d['field']}: "
            f"A={_fmt(d['a'])} B={_fmt(d['b'])} (ignored: {ign})"
        )
    if args.json:
        print_json(res)
    return 0 if d is None else 1
